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

from controller_app.law.et_acc import (
    INTERNAL_NAMES,
    O_STEERING_LAW,
    O_VARIANT,
    P_A_R,
    P_B_R,
    P_MAX_STEP_S,
    P_PERIODIC,
    P_VARIANT,
    S_D_HELD,
    S_D_SENT,
    S_VARIANT,
    EtAccController,
    EtAccParams,
    et_acc_kernel,
)
from controller_app.law.params import KinematicParams, TriggerParams
from controller_app.law.triggers import TriggerState, step_limited_kernel, step_limited_trigger_step
from hil.common.jit import kernel, specialise

__all__ = ["EtAccSmoothController", "EtAccSmoothParams", "SmoothSteeringParams",
           "TriggerState", "default_smooth_params", "step_limited_trigger_step"]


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


# the variant's slots of the kernel's vectors (et_acc.py, "layout")
(P_YAW_DEMAND_RATE, P_YAW_DEMAND_MAX, P_STEP_MAX, P_STEP_LIMIT_FROM,
 P_SIGMA_FLOOR) = range(P_VARIANT, P_VARIANT + 5)
(S_YAW_DEMAND, S_YAW_RATE_ERROR_PREV, S_HAS_PREV, S_T_STEER_PREV, S_TRIM, S_LAW_TOTAL,
 S_ADAPTIVE_LAW) = range(S_VARIANT, S_VARIANT + 7)
SMOOTH_INTERNAL_NAMES = (*INTERNAL_NAMES, "steer_adaptive_law_rad", "steer_trim_rad",
                         "yaw_demand_hat")


@kernel
def _smooth_heading_law_sigma(sigma, p):
    """σ of the Lemma-3 terms of (64), floored at σ_min."""
    floor = p[P_SIGMA_FLOOR]
    return sigma if sigma >= floor else floor


@kernel
def _smooth_steering_command(t_s, s, p, omega_r, gain_r, yaw_rate_error):
    """θ̂_r, the trim, the step-limited trigger (module docstring); the
    kernel hook of et_acc._steering_command."""
    # θ̂_r over [t_{k−1}, t_k] with r_e(t_{k−1}) (explicit Euler, as Algorithm 1), projected
    if s[S_HAS_PREV] != 0.0:
        dt = min(max(t_s - s[S_T_STEER_PREV], 0.0), p[P_MAX_STEP_S])
        theta = s[S_YAW_DEMAND] + dt * p[P_YAW_DEMAND_RATE] * s[S_YAW_RATE_ERROR_PREV]
        bound = p[P_YAW_DEMAND_MAX]
        s[S_YAW_DEMAND] = bound if theta > bound else (-bound if theta < -bound else theta)
    s[S_YAW_RATE_ERROR_PREV] = yaw_rate_error
    s[S_T_STEER_PREV] = t_s
    s[S_HAS_PREV] = 1.0
    a_r = p[P_A_R]
    # gain_r = I_z(1 + a)/(a_cg (C_f + T)); the estimate is cancelled exactly: I_z θ̂/(a_cg(C_f+T))
    trim = -gain_r / (1.0 + a_r) * s[S_YAW_DEMAND]
    law_total = omega_r + trim
    s[S_TRIM] = trim
    s[S_ADAPTIVE_LAW] = omega_r
    s[S_LAW_TOTAL] = law_total
    if not math.isfinite(law_total):
        return False, law_total, False
    step_max = math.inf if t_s < p[P_STEP_LIMIT_FROM] else p[P_STEP_MAX]
    # periodic baseline: the same command, transmitted every sample
    periodic = p[P_PERIODIC] != 0.0
    relative = 0.0 if periodic else a_r
    absolute = 0.0 if periodic else p[P_B_R]
    held, sent = step_limited_kernel(s[S_D_HELD], s[S_D_SENT] != 0.0, law_total, relative,
                                     absolute, step_max)
    return True, held, sent


@kernel
def _smooth_extra_internals(s, p, o):
    o[O_STEERING_LAW] = s[S_LAW_TOTAL]  # ω = ω_r + trim: what the trigger compares
    o[O_VARIANT] = s[S_ADAPTIVE_LAW]  # ω_r of (64)
    o[O_VARIANT + 1] = s[S_TRIM]
    o[O_VARIANT + 2] = s[S_YAW_DEMAND]
    return 0


et_acc_smooth_kernel = specialise(
    et_acc_kernel, "et-acc-smooth", _steering_command=_smooth_steering_command,
    _heading_law_sigma=_smooth_heading_law_sigma, _extra_internals=_smooth_extra_internals)


class EtAccSmoothController(EtAccController):
    """ET-ACC with the smooth steering command (module docstring): ET-ACC's
    kernel with the variant's hooks."""

    KERNEL = staticmethod(et_acc_smooth_kernel)
    INTERNAL_NAMES = SMOOTH_INTERNAL_NAMES
    _hook_heading_law_sigma = staticmethod(_smooth_heading_law_sigma)
    params: EtAccSmoothParams

    def __init__(self, params: EtAccSmoothParams, *, jit: bool = True) -> None:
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
        super().__init__(params, jit=jit)

    def _variant_params(self) -> list[float]:
        sp = self.params.smooth
        values = [0.0] * 8
        values[P_YAW_DEMAND_RATE - P_VARIANT] = sp.yaw_demand_rate
        values[P_YAW_DEMAND_MAX - P_VARIANT] = sp.yaw_demand_max
        values[P_STEP_MAX - P_VARIANT] = sp.steer_step_max_rad
        values[P_STEP_LIMIT_FROM - P_VARIANT] = sp.step_limit_from_s
        values[P_SIGMA_FLOOR - P_VARIANT] = sp.law_sigma_floor
        return [float(v) for v in values]

    yaw_demand_hat = property(lambda self: float(self._s[S_YAW_DEMAND]), doc="θ̂_r [rad/s²]")
