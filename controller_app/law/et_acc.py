"""ET-ACC (Section 4, Algorithm 1) and its direct-adaptive variant ET-DAC.

One step object, explicit state, time passed in. Equation numbers refer to
the paper; the readings of the garbled equations are in docs/controller.md.

Order inside one sample t_k (Algorithm 1):
  1. integrate the learning/adaptive states over [t_{k−1}, t_k] with the
     right-hand sides evaluated at t_{k−1} (explicit Euler), then project;
  2. kinematic errors (6), virtual controls (8), (40);
  3. ω_u (35) → trigger (16) → T;  ω_r (64) with the T now applied → trigger (48) → δ;
  4. evaluate the right-hand sides of (20), (22), (28), (37), (51), (53),
     (59), (66) for the next sample.

The sample is one *kernel* (:func:`et_acc_kernel`, :mod:`hil.common.jit`):
scalar math over a flat state, a flat parameter vector and a flat output
(the internals), written once; it runs compiled by numba when numba is
installed (``HIL_NO_JIT=1``: never) and as the same Python source otherwise
— that is the reference, and a test checks both give the same outputs
sample for sample. :class:`EtAccController` is the thin Python shell around
it (parameters packed once, inputs in, :class:`ControlOutput` out, errors
raised). A variant replaces the kernel's hooks (:func:`_steering_command`,
:func:`_heading_law_sigma`, :func:`_extra_internals`) with
:func:`hil.common.jit.specialise`, as ET-ACC-smooth does (et_acc_smooth.py);
docs/controller.md, "The compiled law", says how a new law plugs in.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from controller_app.law.kinematics import kinematic_errors, kinematic_values, kinematics_kernel
from controller_app.law.params import (
    NN_BASE_SCALES,
    NN_SCALE_DELTA_RAD,
    NN_SCALE_TRACTION_N,
    AdaptiveParams,
    KinematicParams,
    RbfParams,
    SigmaSchedule,
    TriggerParams,
    VehicleKnowledge,
    sigma_schedule,
)
from controller_app.law.rbf import RbfNetwork, rbf_features
from controller_app.law.triggers import TriggerState, trigger_kernel
from controller_app.law.types import ControlOutput, Measurement, Reference
from hil.common.jit import compiled, kernel

if TYPE_CHECKING:
    from collections.abc import Callable

    from controller_app.law.types import Vector

SAMPLE_S = 0.01  # the paper's "minimum running period" [s]
MAX_STEP_S = 0.1  # a longer gap between two samples is integrated as this [s]
STEER_BIAS_READINGS = ("inside", "lyapunov", "scaled", "none")
TRIGGER_MODES = ("event", "periodic")  # (48)-(49) at trigger instants | every sample


@dataclass(frozen=True)
class EtAccParams:
    vehicle: VehicleKnowledge = field(default_factory=VehicleKnowledge)
    kinematics: KinematicParams = field(default_factory=KinematicParams)
    adaptive: AdaptiveParams = field(default_factory=AdaptiveParams)
    triggers: TriggerParams = field(default_factory=TriggerParams)
    rbf: RbfParams = field(default_factory=RbfParams)
    sigma: SigmaSchedule = field(default_factory=SigmaSchedule)
    # True: composite learning (SPEM (20)/(51), prediction errors (19)/(50),
    # ε̂ laws (28)/(59), integrable σ(t)); False: ET-DAC (direct adaptive
    # σ-modification with the constant σ(0), no prediction errors).
    composite: bool = True
    trigger_mode: str = "event"  # "event" | "periodic"

    def __post_init__(self) -> None:
        check_trigger_mode(self.trigger_mode)


def check_trigger_mode(mode: object) -> None:
    """ValueError (one line) unless ``mode`` is one of :data:`TRIGGER_MODES`."""
    if mode not in TRIGGER_MODES:
        raise ValueError(f"trigger_mode must be 'event' or 'periodic', got {mode!r}")


@kernel
def smooth_abs_gain(gain_sq: float, value: float, sigma: float) -> float:
    """g² e / sqrt(g² e² + σ²), the Lemma 3 form: ≈ |g| sign(e), |·| < |g|."""
    return gain_sq * value / math.sqrt(gain_sq * value * value + sigma * sigma)


@kernel
def clip(value: float, upper: float) -> float:
    """Projection of a non-negative estimate onto [0, upper]."""
    return 0.0 if value < 0.0 else (upper if value > upper else value)


@kernel
def rate_filter_weight(t_s: float, t_prev: float, has_prev: bool, time_constant_s: float,
                       max_step_s: float) -> tuple[bool, float]:
    """(filtered?, w = 1 − e^(−dt/τ)) of the ψ̇_d low-pass (KinematicParams.rate_filter_s)."""
    if time_constant_s > 0.0 and has_prev:
        dt = min(max(t_s - t_prev, 0.0), max_step_s)
        return True, 1.0 - math.exp(-dt / time_constant_s)
    return False, 1.0


def validate_inputs(t_s: float, measurement: Measurement, reference: Reference) -> None:
    """A non-finite input is rejected before any state changes (ValueError)."""
    isfinite = math.isfinite
    if not (isfinite(t_s) and all(map(isfinite, measurement))
            and all(map(isfinite, reference))):
        raise _non_finite_input(t_s, measurement, reference)


def _non_finite_input(t_s: float, measurement, reference) -> ValueError:
    return ValueError(f"non-finite controller input at t={t_s!r}: {measurement!r} {reference!r}")


class KinematicsFilter:
    """(6)-(8), (40) with ψ̇_d optionally low-pass filtered (KinematicParams.rate_filter_s)."""

    def __init__(self, params: KinematicParams) -> None:
        self.params = params
        self.reset()

    def reset(self) -> None:
        self.rate = 0.0
        self.t_prev: float | None = None

    def __call__(self, t_s: float, m: Measurement, ref: Reference):
        filtered, weight = rate_filter_weight(
            t_s, 0.0 if self.t_prev is None else self.t_prev, self.t_prev is not None,
            self.params.rate_filter_s, MAX_STEP_S)
        k = kinematic_errors(m, ref, self.params, self.rate if filtered else None, weight)
        self.rate = k.desired_heading_rate_radps
        self.t_prev = t_s
        return k


# ------------------------------------------------------------------ layout
# The kernel's flat vectors. Positions are module constants (numba freezes
# them into the machine code; the cache digest covers this file).
# Parameters p:
(P_MASS, P_IZ, P_A, P_CF,  # VehicleKnowledge: m [kg], I_z [kg·m²], a [m], C_f [N/rad]
 P_RATE_FILTER_S, P_MAX_STEP_S,
 P_K_U, P_K_R, P_GAMMA_U, P_GAMMA_R, P_GAMMA_ZU, P_GAMMA_ZR, P_SPEM_U, P_SPEM_R, P_KAPPA_U,
 P_CHI_R, P_LAMBDA_U, P_LAMBDA_R, P_CF_FLOOR, P_BETA_MAX, P_XI_MAX, P_EPS_MAX, P_W_MAX,
 P_READING,  # index of AdaptiveParams.steer_bias_reading in STEER_BIAS_READINGS
 P_A_U, P_B_U, P_A_R, P_B_R, P_SIGMA0, P_DECAY,
 P_COMPOSITE, P_PERIODIC,  # 1.0 / 0.0
 P_NEURONS, P_INV_W2_U, P_INV_W2_R, P_SCALE_DELTA, P_SCALE_T,
 P_SQUARE,  # 2.0: (C_f+T)² b_r² as pow(·, 2), as the Python reference always computed it
 ) = range(38)
P_KIN = 38  # the 9 values of kinematics.KINEMATIC_FIELDS
P_SCALES = P_KIN + 9  # the 12 NN_BASE_SCALES
P_VARIANT = P_SCALES + 12  # 8 slots a variant may use
P_RBF = P_VARIANT + 8  # RbfNetwork.constants of net_u, then of net_r (2N each)
# State s:
(S_HAS_RHS, S_T_PREV, S_U_E_HAT, S_R_E_HAT, S_EPS_U, S_EPS_R, S_BETA_U, S_XI_R,
 S_W_U_SQ, S_W_R_SQ, S_T_HELD, S_T_SENT, S_D_HELD, S_D_SENT, S_KIN_RATE, S_KIN_T_PREV,
 S_KIN_HAS_PREV,
 # the right-hand sides stored at the previous sample (with φ_u, φ_r below)
 S_COEF_U, S_COEF_R, S_SIGMA, S_D_U_HAT, S_D_R_HAT, S_D_EPS_U, S_D_EPS_R, S_D_BETA, S_D_XI,
 ) = range(26)
S_VARIANT = 26  # 8 slots a variant may use
S_VECTORS = S_VARIANT + 8  # Ŵ_u, Ŵ_r, φ_u, φ_r: N each
# Output o: the internals, in this order
INTERNAL_NAMES = (
    "distance_error_m", "heading_error_rad", "desired_heading_rad",
    "desired_heading_rate_radps", "alpha_u_mps", "alpha_r_radps", "speed_error_mps",
    "yaw_rate_error_radps", "traction_law_n", "steering_law_rad",
    "nn_weight_norm_u", "nn_weight_norm_r", "nn_approx_fu", "nn_approx_fr",
    "prediction_error_u", "prediction_error_r", "eps_hat_u", "eps_hat_r", "beta_hat_u",
    "xi_hat_r", "sigma", "steer_feedback_rad", "steer_nn_term_rad", "steer_xi_term_rad",
    "steer_bias_rad")
O_STEERING_LAW = INTERNAL_NAMES.index("steering_law_rad")
O_VARIANT = len(INTERNAL_NAMES)  # 8 slots a variant may use
O_SIZE = O_VARIANT + 8
# status of a sample (the shell raises)
OK, BAD_INPUT, BAD_TRACTION_LAW, BAD_STEERING_LAW = range(4)


# ------------------------------------------------------------------ hooks
@kernel
def _heading_law_sigma(sigma, p):
    """The σ of the Lemma-3 terms inside (64): σ_r(t) of (71) itself."""
    return sigma


@kernel
def _steering_command(t_s, s, p, omega_r, gain_r, yaw_rate_error):
    """(finite?, held δ, frame sent?) after this sample: the trigger (48) on
    ω_r (64); a non-finite ω_r comes back as the held value with finite? False.
    A variant that changes what crosses the bus and when replaces this."""
    if not math.isfinite(omega_r):
        return False, omega_r, False
    held, sent = trigger_kernel(s[S_D_HELD], s[S_D_SENT] != 0.0, omega_r, p[P_A_R], p[P_B_R],
                                p[P_PERIODIC] != 0.0)
    return True, held, sent


@kernel
def _extra_internals(s, p, o):
    """Diagnostics a variant adds to (or changes in) the output; returns 0."""
    return 0


# ------------------------------------------------------------------ one sample
@kernel
def et_acc_kernel(t, x, y, psi, u, v, r, x_d, y_d, vx_d, vy_d, ax_d, ay_d, s, p, o):
    """One sample of ET-ACC / ET-DAC at t [s] with the measurement (x, y, ψ,
    u, v, r) and the reference (x_d, y_d, ẋ_d, ẏ_d, ẍ_d, ÿ_d): updates ``s``,
    writes the internals into ``o``; returns (status, T, δ, T sent?, δ sent?)
    (status OK, or BAD_* with the offending value in T or δ)."""
    isfinite = math.isfinite
    if not (isfinite(t) and isfinite(x) and isfinite(y) and isfinite(psi) and isfinite(u)
            and isfinite(v) and isfinite(r) and isfinite(x_d) and isfinite(y_d)
            and isfinite(vx_d) and isfinite(vy_d) and isfinite(ax_d) and isfinite(ay_d)):
        return BAD_INPUT, 0.0, 0.0, False, False  # before any state changes
    n = int(p[P_NEURONS])
    w_u_at = S_VECTORS
    w_r_at = S_VECTORS + n
    phi_u_at = S_VECTORS + 2 * n
    phi_r_at = S_VECTORS + 3 * n
    mass = p[P_MASS]
    iz = p[P_IZ]
    a_cg = p[P_A]
    a_u = p[P_A_U]
    a_r = p[P_A_R]
    b_r = p[P_B_R]
    composite = p[P_COMPOSITE] != 0.0
    has_rhs = s[S_HAS_RHS] != 0.0

    # 1. explicit Euler over [t_{k−1}, t_k] with the right-hand sides of t_{k−1}, then projection
    if has_rhs:
        dt = min(max(t - s[S_T_PREV], 0.0), p[P_MAX_STEP_S])
        sigma_prev = s[S_SIGMA]
        w_max = p[P_W_MAX]
        # Ŵ̇ = Γ[(e + γ_z z) φ − σ Ŵ]  (22), (53): Ŵ ← Ŵ(1 − dtΓσ) + dtΓ(e + γ_z z) φ
        keep_u = 1.0 - dt * p[P_GAMMA_U] * sigma_prev
        gain_u = dt * p[P_GAMMA_U] * s[S_COEF_U]
        keep_r = 1.0 - dt * p[P_GAMMA_R] * sigma_prev
        gain_r_nn = dt * p[P_GAMMA_R] * s[S_COEF_R]
        norm_u = 0.0
        norm_r = 0.0
        for j in range(n):
            wu = s[w_u_at + j] * keep_u + gain_u * s[phi_u_at + j]
            wr = s[w_r_at + j] * keep_r + gain_r_nn * s[phi_r_at + j]
            s[w_u_at + j] = wu
            s[w_r_at + j] = wr
            norm_u += wu * wu
            norm_r += wr * wr
        if norm_u > w_max * w_max:  # projection onto ‖Ŵ‖ ≤ max
            scale = w_max / math.sqrt(norm_u)
            for j in range(n):
                s[w_u_at + j] = s[w_u_at + j] * scale
            norm_u = w_max * w_max
        if norm_r > w_max * w_max:
            scale = w_max / math.sqrt(norm_r)
            for j in range(n):
                s[w_r_at + j] = s[w_r_at + j] * scale
            norm_r = w_max * w_max
        s[S_W_U_SQ] = norm_u
        s[S_W_R_SQ] = norm_r
        s[S_U_E_HAT] += dt * s[S_D_U_HAT]
        s[S_R_E_HAT] += dt * s[S_D_R_HAT]
        s[S_EPS_U] = clip(s[S_EPS_U] + dt * s[S_D_EPS_U], p[P_EPS_MAX])
        s[S_EPS_R] = clip(s[S_EPS_R] + dt * s[S_D_EPS_R], p[P_EPS_MAX])
        s[S_BETA_U] = clip(s[S_BETA_U] + dt * s[S_D_BETA], p[P_BETA_MAX])
        s[S_XI_R] = clip(s[S_XI_R] + dt * s[S_D_XI], p[P_XI_MAX])
    # σ_u = σ_r of (71); constant σ(0) for ET-DAC
    sigma = sigma_schedule(t, p[P_SIGMA0], p[P_DECAY]) if composite else p[P_SIGMA0]
    sig_sq = sigma * sigma

    # 2. (6)-(8), (40), ψ̇_d optionally low-pass filtered
    filtered, weight = rate_filter_weight(t, s[S_KIN_T_PREV], s[S_KIN_HAS_PREV] != 0.0,
                                          p[P_RATE_FILTER_S], p[P_MAX_STEP_S])
    (x_e, y_e, l_e, psi_d, psi_e, psi_ea, psi_d_dot, alpha_u, alpha_r, u_e,
     r_e) = kinematics_kernel(x, y, psi, u, v, r, x_d, y_d, vx_d, vy_d, ax_d, ay_d,
                              p[P_KIN], p[P_KIN + 1], p[P_KIN + 2], p[P_KIN + 3], p[P_KIN + 4],
                              p[P_KIN + 5], p[P_KIN + 6], p[P_KIN + 7], p[P_KIN + 8],
                              filtered, s[S_KIN_RATE], weight)
    s[S_KIN_RATE] = psi_d_dot
    s[S_KIN_T_PREV] = t
    s[S_KIN_HAS_PREV] = 1.0
    if not has_rhs:  # û_e(0) = u_e(0), r̂_e(0) = r_e(0)
        s[S_U_E_HAT] = u_e
        s[S_R_E_HAT] = r_e

    # RBF inputs squashed to (−1, 1); S1/S2 sums of the common part (rbf.py)
    base = (x_e, y_e, psi_ea, math.cos(psi), math.sin(psi), vx_d, vy_d, ax_d, ay_d, u, v, r)
    s1 = 0.0
    s2 = 0.0
    for i in range(12):
        b = math.tanh(base[i] / p[P_SCALES + i])
        s1 += b
        s2 += b * b
    dims = 13
    d_old = math.tanh(s[S_D_HELD] / p[P_SCALE_DELTA])
    rbf_features(s, phi_u_at, p, P_RBF, n, p[P_INV_W2_U], s1 + d_old, s2 + d_old * d_old,
                 dims)  # φ_u(s_u), kept for the next sample's (22)
    nn_u = 0.0  # Ŵ_uᵀ φ_u
    for j in range(n):
        nn_u += s[w_u_at + j] * s[phi_u_at + j]

    # 3. (35): ω_u = −m(1+a_u)[k_u u_e + β̂_u u_e/√(u_e²+σ²) + (Ŵᵀφ)² u_e/√((Ŵᵀφ u_e)²+σ²)]
    beta_term = s[S_BETA_U] * u_e / math.sqrt(u_e * u_e + sig_sq)
    nn_term_u = smooth_abs_gain(nn_u * nn_u, u_e, sigma)
    omega_u = -mass * (1.0 + a_u) * (p[P_K_U] * u_e + beta_term + nn_term_u)
    if not isfinite(omega_u):
        return BAD_TRACTION_LAW, omega_u, 0.0, False, False
    traction, sent_t = trigger_kernel(s[S_T_HELD], s[S_T_SENT] != 0.0, omega_u, a_u, p[P_B_U],
                                      p[P_PERIODIC] != 0.0)
    s[S_T_HELD] = traction
    if sent_t:
        s[S_T_SENT] = 1.0

    # (64), with the T now applied
    cf = p[P_CF]
    cf_t = max(cf + traction, p[P_CF_FLOOR] * cf)  # |C_f + T| ≠ 0
    # T as the extra input of φ̄_r, squashed to (−1, 1) like the others
    traction_input = math.tanh(traction / p[P_SCALE_T])
    s1_r = s1 + traction_input
    s2_r = s2 + traction_input * traction_input
    # φ̄_r(s̄_r) of Lemma 2, into φ_r's slots (overwritten below by φ_r)
    rbf_features(s, phi_r_at, p, P_RBF + 2 * n, n, p[P_INV_W2_R], s1_r, s2_r, dims)
    phi_bar_sq = 0.0
    for j in range(n):
        phi_bar_sq += s[phi_r_at + j] * s[phi_r_at + j]
    nn_bound_sq = s[S_W_R_SQ] * phi_bar_sq  # ŴᵀŴ φ̄ᵀφ̄
    sigma_r = _heading_law_sigma(sigma, p)  # boundary layer of the Lemma-3 terms of (64)
    nn_term_r = smooth_abs_gain(nn_bound_sq, r_e, sigma_r)
    xi_term = s[S_XI_R] * r_e / math.sqrt(r_e * r_e + sigma_r * sigma_r)
    gain_r = iz * (1.0 + a_r) / (a_cg * cf_t)
    reading = int(p[P_READING])
    if reading == 0:  # "inside"
        bias = gain_r * smooth_abs_gain((cf_t * b_r) ** p[P_SQUARE], r_e, sigma_r) / cf_t
    elif reading == 1:  # "lyapunov"
        bias = smooth_abs_gain((cf_t * b_r) ** p[P_SQUARE], r_e, sigma_r) / cf_t
    elif reading == 2:  # "scaled"
        kb = a_cg * cf_t * b_r / (iz * (1.0 - a_r))
        bias = gain_r * smooth_abs_gain(kb * kb, r_e, sigma_r)
    else:
        bias = 0.0
    omega_r = -gain_r * (p[P_K_R] * r_e + nn_term_r + xi_term) - bias
    finite, steering, sent_d = _steering_command(t, s, p, omega_r, gain_r, r_e)
    if not finite:
        return BAD_STEERING_LAW, 0.0, steering, False, False
    s[S_D_HELD] = steering
    if sent_d:
        s[S_D_SENT] = 1.0

    # 4. right-hand sides of the learning and adaptive laws, for the next sample
    d_new = math.tanh(steering / p[P_SCALE_DELTA])
    rbf_features(s, phi_r_at, p, P_RBF + 2 * n, n, p[P_INV_W2_R], s1_r + d_new,
                 s2_r + d_new * d_new, dims + 1)  # φ_r(s_r)
    nn_r = 0.0  # Ŵ_rᵀ φ_r(s_r)
    for j in range(n):
        nn_r += s[w_r_at + j] * s[phi_r_at + j]
    if composite:
        z_u = u_e - s[S_U_E_HAT]  # (19)
        z_r = r_e - s[S_R_E_HAT]  # (50)
        root_zu = math.sqrt(z_u * z_u + sig_sq)
        root_zr = math.sqrt(z_r * z_r + sig_sq)
        # (20), (51): serial-parallel estimation models
        d_u_hat = (traction / mass + nn_u + l_e * math.cos(psi_e)
                   + p[P_SPEM_U] * z_u + z_u * s[S_EPS_U] / root_zu)
        d_r_hat = (a_cg * cf_t * steering / iz + nn_r - psi_ea + p[P_SPEM_R] * z_r
                   + z_r * s[S_EPS_R] / root_zr)
        d_eps_u = p[P_KAPPA_U] * (z_u * z_u / root_zu - sigma * s[S_EPS_U])  # (28)
        d_eps_r = p[P_CHI_R] * (z_r * z_r / root_zr - sigma * s[S_EPS_R])  # (59)
        coef_u = u_e + p[P_GAMMA_ZU] * z_u  # (22)
        coef_r = r_e + p[P_GAMMA_ZR] * z_r  # (53)
    else:  # ET-DAC: Ŵ̇ = Γ(e φ − σ Ŵ), no prediction error
        z_u = 0.0
        z_r = 0.0
        d_u_hat = 0.0
        d_r_hat = 0.0
        d_eps_u = 0.0
        d_eps_r = 0.0
        coef_u = u_e
        coef_r = r_e
    d_beta = p[P_LAMBDA_U] * (u_e * u_e / math.sqrt(u_e * u_e + sig_sq)
                              - sigma * s[S_BETA_U])  # (37)
    d_xi = p[P_LAMBDA_R] * (r_e * r_e / math.sqrt(r_e * r_e + sig_sq)
                            - sigma * s[S_XI_R])  # (66)
    s[S_COEF_U] = coef_u
    s[S_COEF_R] = coef_r
    s[S_SIGMA] = sigma
    s[S_D_U_HAT] = d_u_hat
    s[S_D_R_HAT] = d_r_hat
    s[S_D_EPS_U] = d_eps_u
    s[S_D_EPS_R] = d_eps_r
    s[S_D_BETA] = d_beta
    s[S_D_XI] = d_xi
    s[S_HAS_RHS] = 1.0
    s[S_T_PREV] = t

    o[0] = l_e
    o[1] = psi_e
    o[2] = psi_d
    o[3] = psi_d_dot
    o[4] = alpha_u
    o[5] = alpha_r
    o[6] = u_e
    o[7] = r_e
    o[8] = omega_u
    o[9] = omega_r
    o[10] = math.sqrt(s[S_W_U_SQ])
    o[11] = math.sqrt(s[S_W_R_SQ])
    o[12] = nn_u
    o[13] = nn_r
    o[14] = z_u
    o[15] = z_r
    o[16] = s[S_EPS_U]
    o[17] = s[S_EPS_R]
    o[18] = s[S_BETA_U]
    o[19] = s[S_XI_R]
    o[20] = sigma
    o[21] = -gain_r * p[P_K_R] * r_e
    o[22] = -gain_r * nn_term_r
    o[23] = -gain_r * xi_term
    o[24] = -bias
    _extra_internals(s, p, o)
    return OK, traction, steering, sent_t, sent_d


def kernel_signature(numba):
    """numba's signature of a law kernel: t and the 12 inputs as float64, then
    the state, parameter and output vectors (contiguous float64)."""
    vector = numba.float64[::1]
    return (numba.float64,) * 13 + (vector, vector, vector)


class EtAccController:
    """ET-ACC (composite=True) / ET-DAC (composite=False): the Python shell
    around :func:`et_acc_kernel`. ``record_internals`` (default True): False
    leaves ``ControlOutput.internals`` empty (sweeps read none of them)."""

    KERNEL = staticmethod(et_acc_kernel)
    INTERNAL_NAMES: tuple[str, ...] = INTERNAL_NAMES

    def __init__(self, params: EtAccParams, *, jit: bool = True) -> None:
        if params.adaptive.steer_bias_reading not in STEER_BIAS_READINGS:
            raise ValueError(f"steer_bias_reading must be one of {STEER_BIAS_READINGS}")
        self.params = params
        self.net_u = RbfNetwork(params.rbf)
        self.net_r = RbfNetwork(params.rbf if params.rbf.width_r is None
                                else dataclasses.replace(params.rbf, width=params.rbf.width_r))
        self.record_internals = True
        self._names = self.INTERNAL_NAMES
        twin = compiled(self.KERNEL, kernel_signature) if jit else None
        self.compiled = twin is not None
        self._kernel = twin if twin is not None else self.KERNEL
        values = self._pack_params()
        # float64 arrays compiled, plain lists on the Python path
        self._p: Vector
        self._new_vector: Callable[[int], Vector]
        if self.compiled:
            import numpy as np

            self._p = np.array(values, dtype=np.float64)
            self._new_vector = lambda size: np.zeros(size, dtype=np.float64)
        else:  # plain lists: Python floats index and compute fastest
            self._p = values
            self._new_vector = lambda size: [0.0] * size
        self._state_size = S_VECTORS + 4 * params.rbf.neurons
        self.reset()

    def _pack_params(self) -> list[float]:
        p = self.params
        veh, ad, trg = p.vehicle, p.adaptive, p.triggers
        values = [0.0] * P_RBF
        for index, value in (
                (P_MASS, veh.mass_kg), (P_IZ, veh.yaw_inertia_kgm2), (P_A, veh.cg_to_front_m),
                (P_CF, veh.cornering_front_npr), (P_RATE_FILTER_S, p.kinematics.rate_filter_s),
                (P_MAX_STEP_S, MAX_STEP_S), (P_K_U, ad.k_u), (P_K_R, ad.k_r),
                (P_GAMMA_U, ad.gamma_u), (P_GAMMA_R, ad.gamma_r), (P_GAMMA_ZU, ad.gamma_zu),
                (P_GAMMA_ZR, ad.gamma_zr), (P_SPEM_U, ad.spem_gain_u),
                (P_SPEM_R, ad.spem_gain_r), (P_KAPPA_U, ad.kappa_u), (P_CHI_R, ad.chi_r),
                (P_LAMBDA_U, ad.lambda_u), (P_LAMBDA_R, ad.lambda_r),
                (P_CF_FLOOR, ad.cf_plus_t_floor_frac), (P_BETA_MAX, ad.beta_u_max),
                (P_XI_MAX, ad.xi_r_max), (P_EPS_MAX, ad.eps_max),
                (P_W_MAX, ad.weight_norm_max),
                (P_READING, STEER_BIAS_READINGS.index(ad.steer_bias_reading)),
                (P_A_U, trg.a_u), (P_B_U, trg.b_u), (P_A_R, trg.a_r), (P_B_R, trg.b_r),
                (P_SIGMA0, p.sigma.sigma0), (P_DECAY, p.sigma.decay_per_s),
                (P_COMPOSITE, p.composite), (P_PERIODIC, p.trigger_mode == "periodic"),
                (P_NEURONS, p.rbf.neurons), (P_INV_W2_U, self.net_u.inv_width_sq),
                (P_INV_W2_R, self.net_r.inv_width_sq), (P_SCALE_DELTA, NN_SCALE_DELTA_RAD),
                (P_SCALE_T, NN_SCALE_TRACTION_N), (P_SQUARE, 2.0)):
            values[index] = float(value)
        values[P_KIN:P_KIN + 9] = kinematic_values(p.kinematics)
        values[P_SCALES:P_SCALES + 12] = [float(x) for x in NN_BASE_SCALES]
        values[P_VARIANT:P_VARIANT + 8] = self._variant_params()
        return values + list(self.net_u.constants) + list(self.net_r.constants)

    def _variant_params(self) -> list[float]:
        """The 8 parameter slots of a variant (P_VARIANT …)."""
        return [0.0] * 8

    def reset(self) -> None:
        self._s = self._new_vector(self._state_size)
        self._o = self._new_vector(O_SIZE)

    # ------------------------------------------------------------ one sample
    def step(self, t_s: float, measurement: Measurement, reference: Reference) -> ControlOutput:
        status, traction, steering, sent_t, sent_d = self._kernel(
            t_s, *measurement, *reference, self._s, self._p, self._o)
        if status:
            raise self._error(status, traction, steering, t_s, measurement, reference)
        if self.record_internals:
            o = self._o
            values = o if isinstance(o, list) else o.tolist()  # list: the Python path
            return ControlOutput(traction, steering, sent_t, sent_d, dict(zip(self._names, values)))
        return ControlOutput(traction, steering, sent_t, sent_d, {})

    @staticmethod
    def _error(status: int, traction: float, steering: float, t_s, measurement,
               reference) -> ValueError:
        if status == BAD_INPUT:
            return _non_finite_input(t_s, measurement, reference)
        value = traction if status == BAD_TRACTION_LAW else steering
        return ValueError(f"non-finite continuous control law value {value!r}")

    # ------------------------------------------------------------ the state, read-only
    def sigma_at(self, t_s: float) -> float:
        """σ_u = σ_r of (71); constant σ(0) for ET-DAC."""
        s = self.params.sigma
        return s.at(t_s) if self.params.composite else s.sigma0

    _hook_heading_law_sigma = staticmethod(_heading_law_sigma)  # the module's kernel hook

    def _heading_law_sigma(self, sigma: float) -> float:
        """The kernel's hook: the σ of the Lemma-3 terms inside (64)."""
        return float(self._hook_heading_law_sigma(sigma, self._p))

    def _vector(self, which: int) -> list[float]:
        n = self.params.rbf.neurons
        start = S_VECTORS + which * n
        return [float(x) for x in self._s[start:start + n]]

    w_u = property(lambda self: self._vector(0), doc="Ŵ_u of (22)")
    w_r = property(lambda self: self._vector(1), doc="Ŵ_r of (53)")
    u_e_hat = property(lambda self: float(self._s[S_U_E_HAT]), doc="û_e of (20)")
    r_e_hat = property(lambda self: float(self._s[S_R_E_HAT]), doc="r̂_e of (51)")
    eps_hat_u = property(lambda self: float(self._s[S_EPS_U]), doc="ε̂_u of (28)")
    eps_hat_r = property(lambda self: float(self._s[S_EPS_R]), doc="ε̂_rN of (59)")
    beta_hat_u = property(lambda self: float(self._s[S_BETA_U]), doc="β̂_u of (37)")
    xi_hat_r = property(lambda self: float(self._s[S_XI_R]), doc="ξ̂_r of (66)")
    traction = property(lambda self: TriggerState(float(self._s[S_T_HELD]),
                                                  bool(self._s[S_T_SENT])), doc="T channel")
    steering = property(lambda self: TriggerState(float(self._s[S_D_HELD]),
                                                  bool(self._s[S_D_SENT])), doc="δ channel")
