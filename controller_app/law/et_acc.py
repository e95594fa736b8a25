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
Scalar ``math`` throughout (11-neuron vectors as Python lists): one step is
a few tens of microseconds.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

from controller_app.law.kinematics import KinematicErrors, kinematic_errors, kinematic_internals
from controller_app.law.params import (
    NN_BASE_SCALES, NN_SCALE_DELTA_RAD, NN_SCALE_TRACTION_N, AdaptiveParams,
    KinematicParams, RbfParams, SigmaSchedule, TriggerParams, VehicleKnowledge)
from controller_app.law.rbf import RbfNetwork, dot
from controller_app.law.triggers import PeriodicTrigger, TriggerState, trigger_step
from controller_app.law.types import ControlOutput, Measurement, Reference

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


def smooth_abs_gain(gain_sq: float, value: float, sigma: float) -> float:
    """g² e / sqrt(g² e² + σ²), the Lemma 3 form: ≈ |g| sign(e), |·| < |g|."""
    return gain_sq * value / math.sqrt(gain_sq * value * value + sigma * sigma)


def clip(value: float, upper: float) -> float:
    """Projection of a non-negative estimate onto [0, upper]."""
    return 0.0 if value < 0.0 else (upper if value > upper else value)


def project_norm(w: list[float], max_norm: float) -> tuple[list[float], float]:
    """Projection of a weight vector onto the ball ‖w‖ ≤ max_norm; returns
    (w, ‖w‖²)."""
    norm_sq = dot(w, w)
    if norm_sq > max_norm * max_norm:
        k = max_norm / math.sqrt(norm_sq)
        return [x * k for x in w], max_norm * max_norm
    return w, norm_sq


def validate_inputs(t_s: float, measurement: Measurement, reference: Reference) -> None:
    """A non-finite input is rejected before any state changes (ValueError)."""
    isfinite = math.isfinite
    if not (isfinite(t_s) and all(map(isfinite, measurement))
            and all(map(isfinite, reference))):
        raise ValueError(f"non-finite controller input at t={t_s!r}: "
                         f"{measurement!r} {reference!r}")


class KinematicsFilter:
    """(6)-(8), (40) with ψ̇_d optionally low-pass filtered (KinematicParams.rate_filter_s)."""

    def __init__(self, params: KinematicParams) -> None:
        self.params = params
        self.reset()

    def reset(self) -> None:
        self.rate = 0.0
        self.t_prev: float | None = None

    def __call__(self, t_s: float, m: Measurement, ref: Reference) -> KinematicErrors:
        p = self.params
        if p.rate_filter_s > 0.0 and self.t_prev is not None:
            dt = min(max(t_s - self.t_prev, 0.0), MAX_STEP_S)
            k = kinematic_errors(m, ref, p, self.rate, 1.0 - math.exp(-dt / p.rate_filter_s))
        else:
            k = kinematic_errors(m, ref, p)
        self.rate = k.desired_heading_rate_radps
        self.t_prev = t_s
        return k


class EtAccController:
    """ET-ACC (composite=True) / ET-DAC (composite=False)."""

    def __init__(self, params: EtAccParams) -> None:
        if params.adaptive.steer_bias_reading not in STEER_BIAS_READINGS:
            raise ValueError(f"steer_bias_reading must be one of {STEER_BIAS_READINGS}")
        self.params = params
        self.net_u = RbfNetwork(params.rbf)
        self.net_r = RbfNetwork(params.rbf if params.rbf.width_r is None
                                else dataclasses.replace(params.rbf, width=params.rbf.width_r))
        self._kinematics = KinematicsFilter(params.kinematics)
        self._trigger = trigger_step if params.trigger_mode == "event" else PeriodicTrigger.step
        self.reset()

    def reset(self) -> None:
        n = self.params.rbf.neurons
        self.w_u = [0.0] * n  # Ŵ_u of (22)
        self.w_r = [0.0] * n  # Ŵ_r of (53)
        self._w_u_sq = self._w_r_sq = 0.0  # ‖Ŵ_u‖², ‖Ŵ_r‖²
        self.u_e_hat = 0.0  # û_e of (20)
        self.r_e_hat = 0.0  # r̂_e of (51)
        self.eps_hat_u = 0.0  # ε̂_u of (28)
        self.eps_hat_r = 0.0  # ε̂_rN of (59)
        self.beta_hat_u = 0.0  # β̂_u of (37)
        self.xi_hat_r = 0.0  # ξ̂_r of (66)
        self.traction = TriggerState(0.0, False)
        self.steering = TriggerState(0.0, False)
        self._kinematics.reset()
        self._t_prev: float | None = None
        self._rhs: tuple | None = None  # right-hand sides stored at the previous sample

    # ------------------------------------------------------------ helpers
    def sigma_at(self, t_s: float) -> float:
        """σ_u = σ_r of (71); constant σ(0) for ET-DAC."""
        s = self.params.sigma
        return s.at(t_s) if self.params.composite else s.sigma0

    def _integrate(self, t_s: float) -> None:
        """Explicit Euler over [t_{k−1}, t_k], then projection (AdaptiveParams)."""
        if self._rhs is None:
            return
        dt = min(max(t_s - self._t_prev, 0.0), MAX_STEP_S)
        ad = self.params.adaptive
        (coef_u, phi_u, coef_r, phi_r, sigma,
         d_u_hat, d_r_hat, d_eps_u, d_eps_r, d_beta, d_xi) = self._rhs
        # Ŵ̇ = Γ[(e + γ_z z) φ − σ Ŵ]  (22), (53): Ŵ ← Ŵ(1 − dtΓσ) + dtΓ(e + γ_z z) φ
        keep_u, gain_u = 1.0 - dt * ad.gamma_u * sigma, dt * ad.gamma_u * coef_u
        keep_r, gain_r = 1.0 - dt * ad.gamma_r * sigma, dt * ad.gamma_r * coef_r
        self.w_u, self._w_u_sq = project_norm(
            [w * keep_u + gain_u * f for w, f in zip(self.w_u, phi_u)], ad.weight_norm_max)
        self.w_r, self._w_r_sq = project_norm(
            [w * keep_r + gain_r * f for w, f in zip(self.w_r, phi_r)], ad.weight_norm_max)
        self.u_e_hat += dt * d_u_hat
        self.r_e_hat += dt * d_r_hat
        self.eps_hat_u = clip(self.eps_hat_u + dt * d_eps_u, ad.eps_max)
        self.eps_hat_r = clip(self.eps_hat_r + dt * d_eps_r, ad.eps_max)
        self.beta_hat_u = clip(self.beta_hat_u + dt * d_beta, ad.beta_u_max)
        self.xi_hat_r = clip(self.xi_hat_r + dt * d_xi, ad.xi_r_max)

    def _steering_command(self, t_s: float, k: KinematicErrors, omega_r: float,
                          gain_r: float) -> tuple[float, bool]:
        """What the steering command holds after this sample, and whether a
        frame goes out: the trigger (48) on ω_r (64). A variant that changes
        what crosses the bus and when overrides this (et_acc_smooth.py)."""
        trg = self.params.triggers
        self.steering, sent = self._trigger(self.steering, omega_r, trg.a_r, trg.b_r)
        return self.steering.held, sent

    def _heading_law_sigma(self, sigma: float) -> float:
        """The σ of the Lemma-3 terms inside (64): σ_r(t) of (71) itself."""
        return sigma

    def _extra_internals(self) -> dict[str, float]:
        """Diagnostics a variant adds to ``ControlOutput.internals``."""
        return {}

    # ------------------------------------------------------------ one sample
    def step(self, t_s: float, measurement: Measurement, reference: Reference) -> ControlOutput:
        validate_inputs(t_s, measurement, reference)
        p = self.params
        veh, ad, trg = p.vehicle, p.adaptive, p.triggers
        self._integrate(t_s)
        sigma = self.sigma_at(t_s)
        sig_sq = sigma * sigma
        k = self._kinematics(t_s, measurement, reference)
        u_e, r_e = k.speed_error_mps, k.yaw_rate_error_radps
        if self._rhs is None:  # û_e(0) = u_e(0), r̂_e(0) = r_e(0)
            self.u_e_hat, self.r_e_hat = u_e, r_e

        # RBF inputs, squashed; S1/S2 sums of the common part (rbf.py)
        m = measurement
        tanh = math.tanh
        base = RbfNetwork.squash(
            (k.x_error_m, k.y_error_m, k.steer_heading_error_rad, math.cos(m.psi_rad),
             math.sin(m.psi_rad), reference.vx_mps, reference.vy_mps, reference.ax_mps2,
             reference.ay_mps2, m.u_mps, m.v_mps, m.r_radps), NN_BASE_SCALES)
        s1 = sum(base)
        s2 = sum([b * b for b in base])
        dims = len(base) + 1
        d_old = tanh(self.steering.held / NN_SCALE_DELTA_RAD)
        phi_u = self.net_u.features_from_sums(s1 + d_old, s2 + d_old * d_old, dims)  # φ_u(s_u)
        nn_u = dot(self.w_u, phi_u)  # Ŵ_uᵀ φ_u

        # (35): ω_u = −m(1+a_u)[k_u u_e + β̂_u u_e/√(u_e²+σ²) + (Ŵᵀφ)² u_e/√((Ŵᵀφ u_e)²+σ²)]
        beta_term = self.beta_hat_u * u_e / math.sqrt(u_e * u_e + sig_sq)
        nn_term_u = smooth_abs_gain(nn_u * nn_u, u_e, sigma)
        omega_u = -veh.mass_kg * (1.0 + trg.a_u) * (ad.k_u * u_e + beta_term + nn_term_u)
        self.traction, sent_t = self._trigger(self.traction, omega_u, trg.a_u, trg.b_u)
        traction = self.traction.held

        # (64), with the T now applied
        cf = veh.cornering_front_npr
        cf_t = max(cf + traction, ad.cf_plus_t_floor_frac * cf)  # |C_f + T| ≠ 0
        # T as the extra input of φ̄_r, squashed to (−1, 1) like the others
        traction_input = tanh(traction / NN_SCALE_TRACTION_N)
        s1_r, s2_r = s1 + traction_input, s2 + traction_input * traction_input
        phi_r_bar = self.net_r.features_from_sums(s1_r, s2_r, dims)  # φ̄_r(s̄_r), Lemma 2
        nn_bound_sq = self._w_r_sq * dot(phi_r_bar, phi_r_bar)  # ŴᵀŴ φ̄ᵀφ̄
        sigma_r = self._heading_law_sigma(sigma)  # boundary layer of the Lemma-3 terms of (64)
        nn_term_r = smooth_abs_gain(nn_bound_sq, r_e, sigma_r)
        xi_term = self.xi_hat_r * r_e / math.sqrt(r_e * r_e + sigma_r * sigma_r)
        gain_r = veh.yaw_inertia_kgm2 * (1.0 + trg.a_r) / (veh.cg_to_front_m * cf_t)
        reading = ad.steer_bias_reading
        if reading == "inside":
            bias = gain_r * smooth_abs_gain((cf_t * trg.b_r) ** 2, r_e, sigma_r) / cf_t
        elif reading == "lyapunov":
            bias = smooth_abs_gain((cf_t * trg.b_r) ** 2, r_e, sigma_r) / cf_t
        elif reading == "scaled":
            kb = veh.cg_to_front_m * cf_t * trg.b_r / (veh.yaw_inertia_kgm2 * (1.0 - trg.a_r))
            bias = gain_r * smooth_abs_gain(kb * kb, r_e, sigma_r)
        else:
            bias = 0.0
        omega_r = -gain_r * (ad.k_r * r_e + nn_term_r + xi_term) - bias
        steering, sent_d = self._steering_command(t_s, k, omega_r, gain_r)

        # right-hand sides of the learning and adaptive laws, for the next sample
        d_new = tanh(steering / NN_SCALE_DELTA_RAD)
        phi_r = self.net_r.features_from_sums(s1_r + d_new, s2_r + d_new * d_new, dims + 1)
        nn_r = dot(self.w_r, phi_r)  # Ŵ_rᵀ φ_r(s_r)
        if p.composite:
            z_u = u_e - self.u_e_hat  # (19)
            z_r = r_e - self.r_e_hat  # (50)
            root_zu = math.sqrt(z_u * z_u + sig_sq)
            root_zr = math.sqrt(z_r * z_r + sig_sq)
            # (20), (51): serial-parallel estimation models
            d_u_hat = (traction / veh.mass_kg + nn_u
                       + k.distance_error_m * math.cos(k.heading_error_rad)
                       + ad.spem_gain_u * z_u + z_u * self.eps_hat_u / root_zu)
            d_r_hat = (veh.cg_to_front_m * cf_t * steering / veh.yaw_inertia_kgm2 + nn_r
                       - k.steer_heading_error_rad + ad.spem_gain_r * z_r
                       + z_r * self.eps_hat_r / root_zr)
            d_eps_u = ad.kappa_u * (z_u * z_u / root_zu - sigma * self.eps_hat_u)  # (28)
            d_eps_r = ad.chi_r * (z_r * z_r / root_zr - sigma * self.eps_hat_r)  # (59)
            coef_u = u_e + ad.gamma_zu * z_u  # (22)
            coef_r = r_e + ad.gamma_zr * z_r  # (53)
        else:  # ET-DAC: Ŵ̇ = Γ(e φ − σ Ŵ), no prediction error
            z_u = z_r = d_u_hat = d_r_hat = d_eps_u = d_eps_r = 0.0
            coef_u, coef_r = u_e, r_e
        d_beta = ad.lambda_u * (u_e * u_e / math.sqrt(u_e * u_e + sig_sq)
                                - sigma * self.beta_hat_u)  # (37)
        d_xi = ad.lambda_r * (r_e * r_e / math.sqrt(r_e * r_e + sig_sq)
                              - sigma * self.xi_hat_r)  # (66)
        self._rhs = (coef_u, phi_u, coef_r, phi_r, sigma,
                     d_u_hat, d_r_hat, d_eps_u, d_eps_r, d_beta, d_xi)
        self._t_prev = t_s

        internals = {
            **kinematic_internals(k, u_e, r_e, omega_u, omega_r),
            "nn_weight_norm_u": math.sqrt(self._w_u_sq),
            "nn_weight_norm_r": math.sqrt(self._w_r_sq),
            "nn_approx_fu": nn_u,
            "nn_approx_fr": nn_r,
            "prediction_error_u": z_u,
            "prediction_error_r": z_r,
            "eps_hat_u": self.eps_hat_u,
            "eps_hat_r": self.eps_hat_r,
            "beta_hat_u": self.beta_hat_u,
            "xi_hat_r": self.xi_hat_r,
            "sigma": sigma,
            "steer_feedback_rad": -gain_r * ad.k_r * r_e,
            "steer_nn_term_rad": -gain_r * nn_term_r,
            "steer_xi_term_rad": -gain_r * xi_term,
            "steer_bias_rad": -bias,
            **self._extra_internals(),
        }
        return ControlOutput(traction, steering, sent_t, sent_d, internals)
