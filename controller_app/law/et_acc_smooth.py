"""ET-ACC-smooth: ET-ACC with a steering command a real steering actuator accepts.

The adaptive and neural parts of ET-ACC (SPEM (20)/(51), NN laws (22)/(53),
ε̂ (28)/(59), β̂_u (37), ξ̂_r (66), the speed law (35) and its trigger (16))
are those of :class:`~controller_app.law.et_acc.EtAccController`, unchanged.
What changes is the heading channel's command and what crosses the bus
(derivation, stability argument and measurements: docs/controller.md,
"ET-ACC-smooth"):

* a **yaw-demand estimate** θ̂_r (a bias neuron of the heading network used
  for cancellation): θ̂̇_r = γ_θ r_e with projection |θ̂_r| ≤ θ_max, and
  ω = ω_r − I_z θ̂_r / (a (C_f + T)). This is integral action on
  r_e = ψ̇_e + k_ψ ψ_e: the held δ carries the steady yaw demand δ* of the
  path, so the law needs no steady heading error to produce it;
* the heading channel's **line of sight starts p behind the CG**
  (``pursuit_origin_back_m``; the metric ψ_e of (72) stays the CG's): the
  lateral velocity v − p r seen from there carries less of the immediate
  δ → v feed-through (v ≈ b r), and 1/(L_e + p) conditions ψ_d;
* the trigger (48) with the variant's thresholds (a_s, b_s) (small), (64)'s
  b_r compensation built with them, and each frame moving the held value by
  at most Δ (:func:`~controller_app.law.triggers.step_limited_trigger_step`);
  one value per frame, zero-order hold at the actuator (DBC unchanged);
* the boundary layer of the Lemma-3 terms of (64) is floored at σ_min
  (σ(t) of (71) → 0 turns them into relays that a quiet command cannot follow);
* the bounded speed demand L_s of (8) (``distance_sat_m``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from controller_app.law.et_acc import MAX_STEP_S, EtAccController, EtAccParams
from controller_app.law.kinematics import KinematicErrors
from controller_app.law.params import KinematicParams, TriggerParams
from controller_app.law.triggers import TriggerState, step_limited_trigger_step


@dataclass(frozen=True)
class SmoothSteeringParams:
    """The heading-channel additions of ET-ACC-smooth (docs/controller.md)."""

    # θ̂̇_r = γ_θ r_e: rate of the yaw-demand estimate (integral action) [1/s]
    yaw_demand_rate: float = 10.0  # γ_θ
    # projection |θ̂_r| ≤ θ_max [rad/s²]; I_z θ_max/(a C_f) ≈ 0.2 rad of δ
    yaw_demand_max: float = 12.0  # θ_max
    # at most this change of the held δ per frame (one frame per 0.01 s sample
    # at most), from ``step_limit_from_s`` on [rad]; 0.8 rad/s of road wheel
    steer_step_max_rad: float = 0.008  # Δ
    # the step limit applies from this instant (the start from rest before it,
    # as the smoothness index excludes it; 0 = always) [s]
    step_limit_from_s: float = 10.0
    # floor of the boundary layer σ of the Lemma-3 terms inside (64) [-]
    law_sigma_floor: float = 0.15  # σ_min


def default_smooth_params() -> EtAccSmoothParams:
    """ET-ACC's parameters with the variant's defaults (docs/controller.md)."""
    return EtAccSmoothParams(
        triggers=TriggerParams(a_r=0.0, b_r=0.003),  # (a_s, b_s) [-], [rad]
        kinematics=KinematicParams(pursuit_origin_back_m=0.8, distance_sat_m=2.0))


@dataclass(frozen=True)
class EtAccSmoothParams(EtAccParams):
    smooth: SmoothSteeringParams = field(default_factory=SmoothSteeringParams)


class EtAccSmoothController(EtAccController):
    """ET-ACC with the smooth steering command (module docstring)."""

    def __init__(self, params: EtAccSmoothParams) -> None:
        if not isinstance(params, EtAccSmoothParams):
            raise TypeError("EtAccSmoothController needs EtAccSmoothParams")
        if not params.composite:
            raise ValueError("et-acc-smooth keeps ET-ACC's composite learning (composite=True)")
        sp = params.smooth
        for name in ("yaw_demand_rate", "yaw_demand_max", "law_sigma_floor", "step_limit_from_s"):
            value = getattr(sp, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        if not sp.steer_step_max_rad > 0.0:
            raise ValueError(f"steer_step_max_rad must be > 0, got {sp.steer_step_max_rad!r}")
        super().__init__(params)

    def reset(self) -> None:
        super().reset()
        self.yaw_demand_hat = 0.0  # θ̂_r [rad/s²]
        self._yaw_rate_error_prev: float | None = None  # r_e at t_{k−1} (explicit Euler)
        self._t_steer_prev: float | None = None
        self._trim = 0.0  # −I_z θ̂_r/(a(C_f+T)) [rad]
        self._law_total = 0.0  # ω = ω_r + trim [rad]
        self._adaptive_law = 0.0  # ω_r of (64) [rad]

    def _heading_law_sigma(self, sigma: float) -> float:
        floor = self.params.smooth.law_sigma_floor
        return sigma if sigma >= floor else floor

    def _steering_command(self, t_s: float, k: KinematicErrors, omega_r: float,
                          gain_r: float) -> tuple[float, bool]:
        p = self.params
        sp, trg = p.smooth, p.triggers
        # θ̂_r over [t_{k−1}, t_k] with r_e(t_{k−1}) (explicit Euler, as Algorithm 1), projected
        if self._t_steer_prev is not None and self._yaw_rate_error_prev is not None:
            dt = min(max(t_s - self._t_steer_prev, 0.0), MAX_STEP_S)
            theta = self.yaw_demand_hat + dt * sp.yaw_demand_rate * self._yaw_rate_error_prev
            bound = sp.yaw_demand_max
            self.yaw_demand_hat = bound if theta > bound else (-bound if theta < -bound else theta)
        self._yaw_rate_error_prev = k.yaw_rate_error_radps
        self._t_steer_prev = t_s
        # gain_r = I_z(1 + a)/(a_cg (C_f + T)); the estimate is cancelled exactly: I_z θ̂/(a_cg(C_f+T))
        self._trim = -gain_r / (1.0 + trg.a_r) * self.yaw_demand_hat
        self._adaptive_law = omega_r
        self._law_total = omega_r + self._trim
        step_max = math.inf if t_s < sp.step_limit_from_s else sp.steer_step_max_rad
        # periodic baseline: the same command, transmitted every sample
        relative, absolute = (trg.a_r, trg.b_r) if p.trigger_mode == "event" else (0.0, 0.0)
        self.steering, sent = step_limited_trigger_step(
            self.steering, self._law_total, relative, absolute, step_max)
        return self.steering.held, sent

    def _extra_internals(self) -> dict[str, float]:
        return {
            "steering_law_rad": self._law_total,  # ω = ω_r + trim: what the trigger compares
            "steer_adaptive_law_rad": self._adaptive_law,  # ω_r of (64)
            "steer_trim_rad": self._trim,
            "yaw_demand_hat": self.yaw_demand_hat,
        }

