"""ET-ACC (Section 4, Algorithm 1) and its direct-adaptive variant ET-DAC.

One step object, explicit state, time passed in. Equation numbers refer to
the paper; the readings of the garbled equations are in docs/controller.md.

Order inside one sample (Algorithm 1):
  1. integrate the learning/adaptive states over the last interval with the
     derivatives stored at the previous sample (explicit Euler),
  2. kinematic errors (6), virtual controls (8), (40),
  3. ω_u (35) → trigger (16) → T,   ω_r (64) with the new T → trigger (48) → δ,
  4. store the derivatives of (20), (22), (28), (37), (51), (53), (59), (66).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from controller_app.law.kinematics import kinematic_errors
from controller_app.law.params import (
    NN_INPUT_SCALE_DELTA, NN_INPUT_SCALES_R_BAR, NN_INPUT_SCALES_U, AdaptiveParams,
    KinematicParams, RbfParams, SigmaSchedule, TriggerParams, VehicleKnowledge)
from controller_app.law.rbf import RbfNetwork
from controller_app.law.triggers import PeriodicTrigger, TriggerState, trigger_step
from controller_app.law.types import ControlOutput, Measurement, Reference

SAMPLE_S = 0.01  # the paper's "minimum running period" [s]
MAX_STEP_S = 0.1  # a longer gap between samples is integrated as this [s]


@dataclass(frozen=True)
class EtAccParams:
    vehicle: VehicleKnowledge = field(default_factory=VehicleKnowledge)
    kinematics: KinematicParams = field(default_factory=KinematicParams)
    adaptive: AdaptiveParams = field(default_factory=AdaptiveParams)
    triggers: TriggerParams = field(default_factory=TriggerParams)
    rbf: RbfParams = field(default_factory=RbfParams)
    sigma: SigmaSchedule = field(default_factory=SigmaSchedule)
    # True: composite learning (SPEM (20)/(51), prediction errors (19)/(50),
    # ε̂ laws (28)/(59)); False: direct adaptive updates (ET-DAC).
    composite: bool = True
    trigger_mode: str = "event"  # "event" | "periodic"
    sample_s: float = SAMPLE_S


def smooth_abs_gain(gain_sq: float, value: float, sigma: float) -> float:
    """g² e / sqrt(g² e² + σ²) (Lemma 3 form): ≈ |g| sign(e), smooth, |·| ≤ |g|."""
    return gain_sq * value / math.sqrt(gain_sq * value * value + sigma * sigma)


def clip(value: float, upper: float) -> float:
    """Projection of a non-negative estimate onto [0, upper]."""
    return 0.0 if value < 0.0 else (upper if value > upper else value)


def project_norm(w: np.ndarray, max_norm: float) -> np.ndarray:
    """Projection of a weight vector onto the ball ‖w‖ ≤ max_norm."""
    norm = math.sqrt(float(w @ w))
    return w * (max_norm / norm) if norm > max_norm else w


class EtAccController:
    """ET-ACC (composite=True) / ET-DAC (composite=False)."""

    def __init__(self, params: EtAccParams) -> None:
        if params.trigger_mode not in ("event", "periodic"):
            raise ValueError(f"trigger_mode must be 'event' or 'periodic', got {params.trigger_mode!r}")
        self.params = params
        self.net_u = RbfNetwork(NN_INPUT_SCALES_U, params.rbf)
        self.net_r = RbfNetwork(NN_INPUT_SCALES_R_BAR, params.rbf)
        self._trigger = trigger_step if params.trigger_mode == "event" else PeriodicTrigger.step
        self.reset()

    def _kinematics(self, t_s: float, measurement: Measurement, reference: Reference):
        """(6)-(8), (40) with ψ̇_d optionally low-pass filtered (KinematicParams.rate_filter_s)."""
        kp = self.params.kinematics
        if kp.rate_filter_s > 0.0 and self._rate_t is not None:
            dt = min(max(t_s - self._rate_t, 0.0), MAX_STEP_S)
            k = kinematic_errors(measurement, reference, kp, self._rate_filtered,
                                 1.0 - math.exp(-dt / kp.rate_filter_s))
        else:
            k = kinematic_errors(measurement, reference, kp)
        self._rate_filtered = k.desired_heading_rate_radps
        self._rate_t = t_s
        return k

    def reset(self) -> None:
        self._rate_filtered = 0.0
        self._rate_t: float | None = None
        n = self.params.rbf.neurons
        self.w_u = np.zeros(n)  # Ŵ_u
        self.w_r = np.zeros(n)  # Ŵ_r
        self.u_e_hat = 0.0  # û_e of (20)
        self.r_e_hat = 0.0  # r̂_e of (51)
        self.eps_hat_u = 0.0  # ε̂_u of (28)
        self.eps_hat_r = 0.0  # ε̂_rN of (59)
        self.beta_hat_u = 0.0  # β̂_u of (37)
        self.xi_hat_r = 0.0  # ξ̂_r of (66)
        self.traction = TriggerState(0.0, False)
        self.steering = TriggerState(0.0, False)
        self._t_prev: float | None = None
        self._deriv: tuple | None = None  # derivatives stored at the previous sample

    # -- helpers ---------------------------------------------------------
    def _sigma(self, t_s: float) -> float:
        s = self.params.sigma
        return s.at(t_s) if self.params.composite else s.sigma0

    def _integrate(self, t_s: float) -> None:
        if self._deriv is None:
            return
        dt = min(max(t_s - self._t_prev, 0.0), MAX_STEP_S)
        (d_w_u, d_w_r, d_u_hat, d_r_hat, d_eps_u, d_eps_r, d_beta, d_xi) = self._deriv
        ad = self.params.adaptive
        self.w_u = project_norm(self.w_u + dt * d_w_u, ad.weight_norm_max)
        self.w_r = project_norm(self.w_r + dt * d_w_r, ad.weight_norm_max)
        self.u_e_hat += dt * d_u_hat
        self.r_e_hat += dt * d_r_hat
        self.eps_hat_u = clip(self.eps_hat_u + dt * d_eps_u, ad.eps_max)
        self.eps_hat_r = clip(self.eps_hat_r + dt * d_eps_r, ad.eps_max)
        self.beta_hat_u = clip(self.beta_hat_u + dt * d_beta, ad.beta_u_max)
        self.xi_hat_r = clip(self.xi_hat_r + dt * d_xi, ad.xi_r_max)

    # -- one sample --------------------------------------------------------
    def step(self, t_s: float, measurement: Measurement, reference: Reference) -> ControlOutput:
        if not (math.isfinite(t_s) and all(map(math.isfinite, measurement))
                and all(map(math.isfinite, reference))):
            raise ValueError(f"non-finite controller input at t={t_s!r}: "
                             f"{measurement!r} {reference!r}")
        p = self.params
        veh, ad, trg = p.vehicle, p.adaptive, p.triggers
        self._integrate(t_s)
        sigma = self._sigma(t_s)
        k = self._kinematics(t_s, measurement, reference)
        u_e, r_e = k.speed_error_mps, k.yaw_rate_error_radps
        first = self._deriv is None
        if first:  # û_e(0) = u_e(0), r̂_e(0) = r_e(0)
            self.u_e_hat, self.r_e_hat = u_e, r_e

        # RBF inputs (T kept out of s_u; δ out of s̄_r, Lemma 2)
        m = measurement
        base = (k.x_error_m, k.y_error_m, k.steer_heading_error_rad, math.cos(m.psi_rad),
                math.sin(m.psi_rad), reference.vx_mps, reference.vy_mps, reference.ax_mps2,
                reference.ay_mps2, m.u_mps, m.v_mps, m.r_radps)
        phi_u = self.net_u.features(np.array(base + (self.steering.held,)))
        nn_u = float(self.w_u @ phi_u)  # Ŵ_uᵀ φ_u(s_u)

        # (35): ω_u = −m(1+a_u)[k_u u_e + β̂_u u_e/√(u_e²+σ²) + (Ŵᵀφ)² u_e/√((Ŵᵀφ u_e)²+σ²)]
        beta_term = self.beta_hat_u * u_e / math.sqrt(u_e * u_e + sigma * sigma)
        nn_term_u = smooth_abs_gain(nn_u * nn_u, u_e, sigma)
        omega_u = -veh.mass_kg * (1.0 + trg.a_u) * (ad.k_u * u_e + beta_term + nn_term_u)
        self.traction, sent_t = self._trigger(self.traction, omega_u, trg.a_u, trg.b_u)
        traction = self.traction.held

        # (64) with the T now applied
        cf = veh.cornering_front_npr
        cf_t = max(cf + traction, ad.cf_plus_t_floor_frac * cf)  # |C_f + T| ≠ 0
        phi_r_bar = self.net_r.features(np.array(base + (traction,)))
        nn_bound_sq = float(self.w_r @ self.w_r) * float(phi_r_bar @ phi_r_bar)  # ŴᵀŴ φ̄ᵀφ̄
        nn_term_r = smooth_abs_gain(nn_bound_sq, r_e, sigma)
        xi_term = self.xi_hat_r * r_e / math.sqrt(r_e * r_e + sigma * sigma)
        gain_r = veh.yaw_inertia_kgm2 * (1.0 + trg.a_r) / (veh.cg_to_front_m * cf_t)
        if ad.steer_bias_reading == "lyapunov":
            # −(C_f+T) b_r² r_e / √((C_f+T)² b_r² r_e² + σ²)  [rad]
            bias = smooth_abs_gain((cf_t * trg.b_r) ** 2, r_e, sigma) / cf_t
        elif ad.steer_bias_reading == "scaled":
            # Lemma 3 on s = a(C_f+T) b_r r_e / (I_z(1−a_r)) (units of V̇)
            kb = veh.cg_to_front_m * cf_t * trg.b_r / (veh.yaw_inertia_kgm2 * (1.0 - trg.a_r))
            bias = gain_r * smooth_abs_gain(kb * kb, r_e, sigma)
        elif ad.steer_bias_reading == "inside":
            # the same Lemma-3 term read inside the bracket of (64), i.e.
            # multiplied by −I_z(1+a_r)/(a(C_f+T)) like the other terms
            bias = gain_r * smooth_abs_gain((cf_t * trg.b_r) ** 2, r_e, sigma) / cf_t
        elif ad.steer_bias_reading == "none":
            bias = 0.0
        else:
            raise ValueError(f"unknown steer_bias_reading {ad.steer_bias_reading!r}")
        omega_r = -gain_r * (ad.k_r * r_e + nn_term_r + xi_term) - bias
        self.steering, sent_d = self._trigger(self.steering, omega_r, trg.a_r, trg.b_r)
        steering = self.steering.held

        # learning and adaptive laws (derivatives, applied at the next sample)
        phi_r = self.net_r.extended(phi_r_bar, steering, NN_INPUT_SCALE_DELTA)  # φ_r(s_r)
        nn_r = float(self.w_r @ phi_r)
        cos_e = math.cos(k.heading_error_rad)
        sig_sq = sigma * sigma
        if p.composite:
            z_u = u_e - self.u_e_hat  # (19)
            z_r = r_e - self.r_e_hat  # (50)
            root_zu = math.sqrt(z_u * z_u + sig_sq)
            root_zr = math.sqrt(z_r * z_r + sig_sq)
            # (20) and (51): serial-parallel estimation models
            d_u_hat = (traction / veh.mass_kg + nn_u + k.distance_error_m * cos_e
                       + ad.spem_gain_u * z_u + z_u * self.eps_hat_u / root_zu)
            d_r_hat = (veh.cg_to_front_m * cf_t * steering / veh.yaw_inertia_kgm2 + nn_r
                       - k.steer_heading_error_rad + ad.spem_gain_r * z_r
                       + z_r * self.eps_hat_r / root_zr)
            d_eps_u = ad.kappa_u * (z_u * z_u / root_zu - sigma * self.eps_hat_u)  # (28)
            d_eps_r = ad.chi_r * (z_r * z_r / root_zr - sigma * self.eps_hat_r)  # (59)
            d_w_u = ad.gamma_u * ((u_e + ad.gamma_zu * z_u) * phi_u - sigma * self.w_u)  # (22)
            d_w_r = ad.gamma_r * ((r_e + ad.gamma_zr * z_r) * phi_r - sigma * self.w_r)  # (53)
        else:  # ET-DAC: direct adaptive σ-modification, no prediction error
            z_u = z_r = 0.0
            d_u_hat = d_r_hat = d_eps_u = d_eps_r = 0.0
            d_w_u = ad.gamma_u * (u_e * phi_u - sigma * self.w_u)
            d_w_r = ad.gamma_r * (r_e * phi_r - sigma * self.w_r)
        d_beta = ad.lambda_u * (u_e * u_e / math.sqrt(u_e * u_e + sig_sq)
                                - sigma * self.beta_hat_u)  # (37)
        d_xi = ad.lambda_r * (r_e * r_e / math.sqrt(r_e * r_e + sig_sq)
                              - sigma * self.xi_hat_r)  # (66)
        self._deriv = (d_w_u, d_w_r, d_u_hat, d_r_hat, d_eps_u, d_eps_r, d_beta, d_xi)
        self._t_prev = t_s

        internals = {
            "distance_error_m": k.distance_error_m,
            "heading_error_rad": k.heading_error_rad,
            "desired_heading_rad": k.desired_heading_rad,
            "desired_heading_rate_radps": k.desired_heading_rate_radps,
            "alpha_u_mps": k.alpha_u_mps,
            "alpha_r_radps": k.alpha_r_radps,
            "speed_error_mps": u_e,
            "yaw_rate_error_radps": r_e,
            "traction_law_n": omega_u,
            "steering_law_rad": omega_r,
            "nn_weight_norm_u": float(math.sqrt(self.w_u @ self.w_u)),
            "nn_weight_norm_r": float(math.sqrt(self.w_r @ self.w_r)),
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
        }
        return ControlOutput(traction, steering, sent_t, sent_d, internals)
