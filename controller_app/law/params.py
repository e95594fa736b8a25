"""Parameters of the control laws (frozen dataclasses, units in comments).

The paper gives the gains (71); everything else (NN learning rates, SPEM
gains, RBF input scaling, adaptive rates, regularisations) is ours and is
justified in docs/controller.md.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from hil.common.jit import kernel


@kernel
def sigma_schedule(t_s: float, sigma0: float, decay_per_s: float) -> float:
    """σ(t) = σ0·exp(−λ max(t, 0)) of (71) (a kernel, :mod:`hil.common.jit`)."""
    return sigma0 * math.exp(-decay_per_s * max(t_s, 0.0))


@dataclass(frozen=True)
class VehicleKnowledge:
    """What the controller knows of the vehicle (Table 1): only the terms
    that appear explicitly in the control laws (35) and (64)."""

    mass_kg: float = 1480.0  # m [kg]
    yaw_inertia_kgm2: float = 2350.0  # I_z [kg·m²]
    cg_to_front_m: float = 1.05  # a [m]
    cornering_front_npr: float = 135000.0  # C_f [N/rad]


@dataclass(frozen=True)
class KinematicParams:
    """Gains of the kinematic loop (8), (40) and its regularisations."""

    k_l: float = 3.0  # k_L of (8) [1/s]           (71)
    k_psi: float = 8.0  # k_ψ of (40) [1/s]         (71)
    # 1/cos ψ_e in (8) is regularised below this value c0 (ours, see
    # kinematics.inverse_cos): (8) is singular at |ψ_e| = π/2 (Assumption 2
    # excludes it; the round start and the jump of (73) violate it).
    cos_floor: float = 0.5  # c0 [-]
    # ψ̇_d = (x_e ẏ_e − y_e ẋ_e)/L_e² is evaluated as .../(L_e² + L_reg²)
    # (ours): the 1/L_e² factor makes δ chatter at a 10 ms sample as L_e → 0.
    l_reg_m: float = 0.1  # L_reg [m]
    # ψ̇_d entering (40) is low-pass filtered with this time constant (ours,
    # 0 = off): ψ̇_d depends on v, which δ moves within one sample through
    # the C_f δ/m term of v̇ — a fast δ → ψ̇_d → r_e → δ loop with gain ~1/L_e.
    rate_filter_s: float = 0.0  # τ [s]
    # Heading channel aims ℓ ahead of the target along its velocity (ours,
    # 0 = the paper's (6)): ∂ψ_d/∂(lateral offset) = 1/L_e makes the pursuit
    # geometry ill-conditioned when L_e is much smaller than u/k_ψ.
    lookahead_m: float = 0.0  # ℓ [m]
    # (40) uses k_ψ·ψ_s·tanh(ψ_e/ψ_s) in place of k_ψ ψ_e when ψ_s > 0 (ours,
    # 0 = the paper): with the target behind (|ψ_e| → π, outside Assumption 2)
    # k_ψ ψ_e = 25 rad/s asks for |δ| > 2 rad, where model (5) is meaningless.
    heading_sat_rad: float = 0.0  # ψ_s [rad]
    # (8) regulates L_e to d0 instead of 0: α_u = [k_L (L_e − d0) + …]/cos ψ_e
    # (ours, 0 = the paper; ablation only). The car settles d0 behind the
    # target, where ψ_d = atan2(y_e, x_e) is conditioned by 1/d0, not 1/L_e → ∞.
    follow_distance_m: float = 0.0  # d0 [m]
    # The heading channel's line of sight starts p behind the CG on the body
    # axis (ours, 0 = the paper's (6) from the CG; ablation only). p = b (rear
    # axle) removes the sideslip feed-through v ≈ b·r of δ into ψ̇_d that
    # drives the δ limit cycle (docs/controller.md), but the metric ψ_e of
    # (72) is measured from the CG.
    pursuit_origin_back_m: float = 0.0  # p [m]
    # (8) uses k_L·L_s·tanh((L_e − d0)/L_s) in place of k_L (L_e − d0) when
    # L_s > 0 (ours, 0 = the paper): a bounded speed demand; the 10 m jump of
    # (73) otherwise asks for k_L L_e = 30 m/s at once (ablation only).
    distance_sat_m: float = 0.0  # L_s [m]


@dataclass(frozen=True)
class SigmaSchedule:
    """σ(t) = σ0·exp(−λ t) of (71): integrable (Lemma 3). ET-DAC uses a
    constant σ (decay 0)."""

    sigma0: float = 0.5  # σ_u(0) = σ_r(0) [-]   (71)
    decay_per_s: float = 0.02  # [1/s]            (71)

    def at(self, t_s: float) -> float:
        return sigma_schedule(t_s, self.sigma0, self.decay_per_s)


@dataclass(frozen=True)
class TriggerParams:
    """Relative + absolute thresholds of (16) and (48)."""

    a_u: float = 0.5  # (16) relative [-]              (71)
    b_u: float = 0.05  # (16) absolute [N]             (71)
    a_r: float = 0.1  # (48) relative [-]              (71)
    b_r: float = 0.1  # (48) absolute [rad]            (71)


@dataclass(frozen=True)
class RbfParams:
    """RBF network shape (Section 6: 11 neurons). Inputs are squashed
    elementwise by tanh(s_i/scale_i) into (−1, 1) (ours); centres lie on the
    diagonal c_j = linspace(−c, c, 11)·1; width η (ours)."""

    neurons: int = 11
    centre_span: float = 1.0  # c [-]
    width: float = 1.2  # η_u [-] of the speed network, φ_j = exp(−‖s̃ − c_j‖² / η²)
    # η_r of the heading network; None = the same as ``width``
    width_r: float | None = 0.6  # [-]


@dataclass(frozen=True)
class AdaptiveParams:
    """Adaptive/learning rates and SPEM gains the paper does not give,
    except ς_u = ς_r = 0.5 (71)."""

    k_u: float = 0.5  # (35) [1/s]   (71)
    k_r: float = 5.0  # (64) [1/s]   (71) prints −5; +5 (docs/controller.md)
    gamma_u: float = 5.0  # Γ_u, NN rate (22)
    gamma_r: float = 1.0  # Γ_r, NN rate (53)
    gamma_zu: float = 5.0  # γ_zu, prediction-error weight (22)
    gamma_zr: float = 3.0  # γ_zr, prediction-error weight (53)
    spem_gain_u: float = 0.5  # ς_u of (20)  (71)
    spem_gain_r: float = 0.5  # ς_r of (51)  (71)
    kappa_u: float = 0.5  # κ_u, rate of ε̂_u (28)
    chi_r: float = 0.5  # χ_r, rate of ε̂_rN (59)
    lambda_u: float = 10.0  # λ_u, rate of β̂_u (37)
    lambda_r: float = 0.1  # λ_r, rate of ξ̂_r (66)
    # C_f + T in the denominator of (64) is floored at this fraction of C_f
    # (ours; Section 4.2 assumes |C_f + T| ≠ 0).
    cf_plus_t_floor_frac: float = 0.5  # [-]
    # Projection bounds (ours): the Euler-integrated estimates are clipped to
    # [0, max] (ε̂, β̂, ξ̂) and ‖Ŵ‖ ≤ max, the standard projection
    # modification; it keeps every command finite and bounded on any finite
    # input (a 10 m jump of (73) otherwise winds β̂_u up to > 100 m/s²).
    beta_u_max: float = 50.0  # β̂_u bound [m/s²]
    xi_r_max: float = 2.0  # ξ̂_r bound [rad/s²]
    eps_max: float = 2.0  # ε̂_u [m/s²], ε̂_rN [rad/s²] bound
    weight_norm_max: float = 20.0  # ‖Ŵ_u‖, ‖Ŵ_r‖ bound [-]
    # Reading of the garbled b_r compensation term of (64), the Lemma-3 bound
    # B = (C_f+T) b_r² r_e / sqrt((C_f+T)² b_r² r_e² + σ_r²) (docs/controller.md):
    # "inside":   B inside the bracket, multiplied by −I_z(1+a_r)/(a(C_f+T))
    # "lyapunov": −B added to ω_r outside the bracket (≈ ∓b_r: a ±0.1 rad relay)
    # "scaled":   Lemma 3 applied to s = a(C_f+T) b_r r_e/(I_z(1−a_r))
    # "none":     no compensation term (ablation only)
    steer_bias_reading: str = "inside"


# RBF input scales (ours): s̃_i = tanh(s_i/scale_i). The common part of
# s_u and s_r: [x_e, y_e, ψ_e, cos ψ, sin ψ, ẋ_d, ẏ_d, ẍ_d, ÿ_d, u, v, r]
# (translation-invariant: x_e, y_e in place of x, y, x_d, y_d; cos ψ, sin ψ
# in place of the unbounded, unwrapped ψ). s_u = base + [δ]; s̄_r = base + [T];
# s_r = s̄_r + [δ]. T is kept out of s_u (algebraic loop, as δ in s_r).
NN_BASE_SCALES = (2.0, 2.0, 0.5, 1.0, 1.0, 2.0, 2.0, 0.5, 0.5, 2.0, 0.2, 0.3)
NN_SCALE_DELTA_RAD = 0.1  # [rad]
NN_SCALE_TRACTION_N = 1000.0  # [N]
