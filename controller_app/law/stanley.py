"""Stanley: the periodic path-tracking baseline a car engineer would pick.

Pure math: no can, zenoh or clock imports; time passed in. The lateral law
of Stanley (Thrun et al. 2006; Hoffmann, Tomlin, Montemerlo, Thrun, ACC 2007)
with its steady-state feed-forward, and a PI loop on the path's speed
profile; **every sample** both commands are transmitted (the periodic link),
within the same :class:`~controller_app.law.envelope.ActuatorEnvelope` and on
the same governed reference as ``et-acc-car`` (only the law and the link
differ):

* front-axle cross-track e_fa and the heading against the path tangent there
  (path frame, :mod:`~controller_app.law.pathframe`), left +; the path is the
  CG's, and on a curve the front axle of a car whose CG is on it runs
  (L² − b²) κ/2 outside it (kinematic single track), so e_fa is taken against
  that offset path;
* δ = −e_ψ,fa − atan(k e_fa / (k_soft + u)) + δ_ss + k_yaw (κ ṡ − r), with
  δ_ss = κ u² m b/(L C_f) the front tyre's steady slip angle (the heading term
  gives the kinematic steering L κ and the rear slip itself; C_f from the
  envelope's slip factor) and k_yaw Hoffmann's yaw damping;
* a = σ̇ + k_p (σ − ṡ) + k_i ∫(σ − ṡ), σ the path's speed profile (the
  governed reference's speed) and ṡ the car's speed along the path: a speed
  loop, no position loop (the car keeps whatever distance it started or fell
  behind with: an along-track offset, not a path error); the integral is
  conditional (held while the request is saturated in its direction:
  anti-windup);
* both commands saturated to the envelope (× ``envelope_margin``) and moved
  by at most rate × 10 ms per sample, so the port passes them unchanged.

The sample is one kernel (:func:`stanley_kernel`, :mod:`hil.common.jit`),
compiled by numba from this source or run as it is (the reference,
``HIL_NO_JIT=1``); its shell is et_acc_car's :class:`CarLawShell`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

from controller_app.law.envelope import ActuatorEnvelope
from controller_app.law.et_acc_car import (
    BAD_INPUT,
    MAX_STEP_S,
    OK,
    P_ACCEL_HI,
    P_ACCEL_LO,
    P_ACCEL_STEP_DOWN,
    P_ACCEL_STEP_UP,
    P_MASS,
    P_SIZE,
    SAMPLE_S,
    TRIGGER_MODES,
    CarLawShell,
    EtAccCarParams,
    car_law_constants,
    curvature_window,
    held_step,
    inputs_finite,
    steer_limit_at,
    steer_rate_at,
)
from controller_app.law.governor import GovernorParams
from controller_app.law.pathframe import path_errors_values, path_point_values
from controller_app.law.types import ControlOutput, Measurement, Reference
from hil.common.jit import kernel


@dataclass(frozen=True)
class StanleyGains:
    cross_gain: float = 1.5  # k [1/s]
    softening_mps: float = 1.0  # k_soft [m/s]
    yaw_damping_s: float = 0.0  # k_yaw [s]
    speed_p_gain: float = 1.0  # k_p [1/s]
    speed_i_gain: float = 0.3  # k_i [1/s²]
    speed_integral_max_mps2: float = 1.0  # |k_i ∫| bound [m/s²]


@dataclass(frozen=True)
class StanleyParams:
    envelope: ActuatorEnvelope = field(default_factory=ActuatorEnvelope)
    stanley: StanleyGains = field(default_factory=StanleyGains)
    governor: GovernorParams = field(default_factory=GovernorParams)
    envelope_margin: float = 0.95  # share of the envelope the commands may use [-]
    use_governor: bool = True
    trigger_mode: str = "periodic"  # the baseline transmits every sample

    def __post_init__(self) -> None:
        if self.trigger_mode not in TRIGGER_MODES:
            raise ValueError("trigger_mode must be 'event' or 'periodic', "
                             f"got {self.trigger_mode!r}")
        if self.trigger_mode != "periodic":
            raise ValueError("stanley is the periodic baseline: trigger_mode must be 'periodic'")
        if not 0.0 < self.envelope_margin <= 1.0:
            raise ValueError(f"envelope_margin must be in (0, 1], got {self.envelope_margin!r}")


class StanleyConstants(NamedTuple):
    base: tuple  # et_acc_car.CarLawConstants of the same envelope (limits), periodic
    front_slip: float  # m b/(L C_f): δ_ss = this·κ u² [s²/m]
    cg_to_front: float  # a [m]
    front_offset: float  # (L² − b²)/2: the front axle's path is this·κ outside the CG's [m²]
    k: float
    k_soft: float
    k_yaw: float
    k_p: float
    k_i: float
    i_max: float


def stanley_constants(p: StanleyParams) -> StanleyConstants:
    base = car_law_constants(EtAccCarParams(envelope=p.envelope, envelope_margin=p.envelope_margin,
                                            trigger_mode="periodic"))
    e = p.envelope
    # m b/(L C_f) = m a/(L C_r) − L K (the single track's identities)
    front_slip = base.sideslip_dyn - e.wheelbase_m * e.slip_factor_s2pm2
    g = p.stanley
    front_offset = 0.5 * (e.wheelbase_m ** 2 - e.cg_to_rear_m ** 2)
    return StanleyConstants(base, front_slip, e.cg_to_front_m, front_offset, g.cross_gain,
                            g.softening_mps,
                            g.yaw_damping_s, g.speed_p_gain, g.speed_i_gain,
                            g.speed_integral_max_mps2)


# The kernel's flat vectors (et_acc_car.py's layout: the base constants first,
# so its envelope kernels read them where they are). Parameters p: the fields
# of CarLawConstants (et_acc_car's P_*), then those of StanleyConstants after
# ``base``:
(P_FRONT_SLIP, P_CG_TO_FRONT, P_FRONT_OFFSET, P_K, P_K_SOFT, P_K_YAW, P_K_P, P_K_I,
 P_I_MAX) = range(P_SIZE, P_SIZE + 9)
# state s
(S_T_PREV, S_A_HELD, S_D_HELD, S_INTEGRAL, S_STARTED, S_HEADING_HINT, S_CURV_HINT) = range(7)
STATE_SIZE = 7
# output o
DIAG_NAMES = ("along_track_m", "cross_track_m", "path_heading_error_rad", "front_cross_track_m",
              "speed_demand_mps", "path_speed_mps", "accel_law_mps2", "steering_law_rad",
              "steering_limit_rad", "ref_x_m", "ref_y_m", "ref_heading_rad",
              "ref_curvature_per_m", "ref_speed_mps", "speed_integral_mps2")
DIAG_SIZE = len(DIAG_NAMES)


@kernel
def stanley_core(st, dg, p, t: float, x: float, y: float, psi: float, u_meas: float, v: float,
                 r: float, px: float, py: float, p_heading: float, p_curv: float,
                 p_speed: float, p_accel: float) -> tuple[float, float]:
    """One sample: (T, δ), both transmitted."""
    dt = 0.0
    if st[S_STARTED] > 0.5:
        dt = t - st[S_T_PREV]
        dt = 0.0 if dt < 0.0 else (MAX_STEP_S if dt > MAX_STEP_S else dt)
    st[S_T_PREV] = t
    st[S_STARTED] = 1.0
    u = u_meas if u_meas > 0.0 else 0.0
    k = p_curv
    # CG errors (speed loop) and the front axle's (steering)
    e_s, e_y, e_psi = path_errors_values(x, y, psi, px, py, p_heading, k)
    fx, fy = x + p[P_CG_TO_FRONT] * math.cos(psi), y + p[P_CG_TO_FRONT] * math.sin(psi)
    _, e_fa, e_psi_fa = path_errors_values(fx, fy, psi, px, py, p_heading, k)
    e_fa += p[P_FRONT_OFFSET] * k  # against the front axle's own path
    stretch = 1.0 - k * e_y
    stretch = 0.2 if stretch < 0.2 else stretch
    s_dot = (u * math.cos(e_psi) - v * math.sin(e_psi)) / stretch
    # lateral
    steer_unsat = (-e_psi_fa - math.atan(p[P_K] * e_fa / (p[P_K_SOFT] + u))
                   + k * u * u * p[P_FRONT_SLIP] + p[P_K_YAW] * (k * s_dot - r))
    limit = steer_limit_at(p, u)
    lo, hi = curvature_window(p, u, r, -limit, limit)
    steer_law = hi if steer_unsat > hi else (lo if steer_unsat < lo else steer_unsat)
    step = steer_rate_at(p, u) * SAMPLE_S
    d_held = held_step(st[S_D_HELD], steer_law, step, step)
    st[S_D_HELD] = d_held
    # longitudinal: PI on the path's speed profile (the reference's speed, in time)
    speed_ref = p_speed
    speed_error = speed_ref - s_dot
    accel_unsat = p_accel + p[P_K_P] * speed_error + st[S_INTEGRAL]
    accel_hi, accel_lo = p[P_ACCEL_HI], p[P_ACCEL_LO]
    accel_law = accel_hi if accel_unsat > accel_hi else (
        accel_lo if accel_unsat < accel_lo else accel_unsat)
    a_held = held_step(st[S_A_HELD], accel_law, p[P_ACCEL_STEP_UP], p[P_ACCEL_STEP_DOWN])
    st[S_A_HELD] = a_held
    # conditional integration (anti-windup): not while saturated in its direction
    if dt > 0.0:
        grow = p[P_K_I] * speed_error * dt
        saturated = ((grow > 0.0 and (accel_unsat > accel_hi or accel_law > a_held + 1e-12))
                     or (grow < 0.0 and (accel_unsat < accel_lo or accel_law < a_held - 1e-12)))
        if not saturated:
            integral = st[S_INTEGRAL] + grow
            i_max = p[P_I_MAX]
            st[S_INTEGRAL] = i_max if integral > i_max else (
                -i_max if integral < -i_max else integral)
    (dg[0], dg[1], dg[2], dg[3], dg[4], dg[5], dg[6], dg[7], dg[8], dg[9], dg[10], dg[11],
     dg[12], dg[13], dg[14]) = (e_s, e_y, e_psi, e_fa, speed_ref, s_dot, accel_law, steer_law,
                                limit, px, py, p_heading, p_curv, p_speed, st[S_INTEGRAL])
    return p[P_MASS] * a_held, d_held


@kernel
def stanley_kernel(t, x, y, psi, u, v, r, rx, ry, rvx, rvy, rax, ray,
                   px, py, p_heading, p_curv, p_speed, p_accel, governed, s, p, o):
    """One sample of Stanley, the same inputs and status as
    :func:`~controller_app.law.et_acc_car.car_law_kernel`; both commands sent."""
    if not inputs_finite(t, x, y, psi, u, v, r, rx, ry, rvx, rvy, rax, ray):
        return BAD_INPUT, 0.0, 0.0, False, False
    if not governed:
        p_heading, p_curv, p_speed, p_accel = path_point_values(
            rvx, rvy, rax, ray, s[S_HEADING_HINT], s[S_CURV_HINT])
        px, py = rx, ry
        s[S_HEADING_HINT], s[S_CURV_HINT] = p_heading, p_curv
    traction, steering = stanley_core(s, o, p, t, x, y, psi, u, v, r, px, py, p_heading,
                                      p_curv, p_speed, p_accel)
    return OK, traction, steering, True, True


class StanleyController(CarLawShell):
    """Stanley + PI speed loop (module docstring); transmits every sample. The
    shell around :func:`stanley_kernel` (``jit=False``: its pure-Python run,
    the reference)."""

    KERNEL = staticmethod(stanley_kernel)
    STATE_SIZE = STATE_SIZE
    DIAG_SIZE = DIAG_SIZE
    HEADING_HINT = S_HEADING_HINT

    def __init__(self, params: StanleyParams, *, jit: bool = True) -> None:
        if not isinstance(params, StanleyParams):
            raise TypeError("StanleyController needs StanleyParams")
        constants = stanley_constants(params)
        super().__init__(params, constants, [*constants.base, *constants[1:]], jit)

    def step(self, t_s: float, measurement: Measurement, reference: Reference) -> ControlOutput:
        traction, steering, _, _ = self._sample(t_s, measurement, reference)
        internals = self.internals() if self.record_internals else {}
        return ControlOutput(traction, steering, True, True, internals)

    def internals(self, reference: Reference | None = None) -> dict[str, float]:
        diag = self._diag()
        out = dict(zip(DIAG_NAMES, diag))
        out["distance_error_m"] = math.hypot(diag[0], diag[1])
        out["heading_error_rad"] = diag[2]
        return out


__all__ = ["StanleyController", "StanleyGains", "StanleyParams", "stanley_constants",
           "stanley_core", "stanley_kernel"]
