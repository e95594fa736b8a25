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
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, NamedTuple

from controller_app.law.envelope import ActuatorEnvelope
from controller_app.law.et_acc_car import (MAX_STEP_S, SAMPLE_S, TRIGGER_MODES, held_step,
                                           steer_limit_at, steer_rate_at, car_law_constants,
                                           EtAccCarParams)
from controller_app.law.governor import GovernorParams, ReferenceGovernor
from controller_app.law.pathframe import PathPoint, path_point
from controller_app.law.types import ControlOutput, Measurement, Reference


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
            raise ValueError(f"trigger_mode must be 'event' or 'periodic', got {self.trigger_mode!r}")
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


(S_T_PREV, S_A_HELD, S_D_HELD, S_INTEGRAL, S_STARTED, S_HEADING_HINT, S_CURV_HINT) = range(7)
STATE_SIZE = 7
DIAG_NAMES = ("along_track_m", "cross_track_m", "path_heading_error_rad", "front_cross_track_m",
              "speed_demand_mps", "path_speed_mps", "accel_law_mps2", "steering_law_rad",
              "steering_limit_rad", "ref_x_m", "ref_y_m", "ref_heading_rad",
              "ref_curvature_per_m", "ref_speed_mps", "speed_integral_mps2")
DIAG_SIZE = len(DIAG_NAMES)


def _errors(x: float, y: float, psi: float, px: float, py: float, heading: float, k: float
            ) -> tuple[float, float, float]:
    """(e_s, e_y, e_ψ) in the path frame (pathframe.path_errors as floats)."""
    ch, sh = math.cos(heading), math.sin(heading)
    dx, dy = x - px, y - py
    d_t = ch * dx + sh * dy
    d_n = -sh * dx + ch * dy
    q = 1.0 - k * d_n
    kt = k * d_t
    e_y = (2.0 * d_n - k * (d_t * d_t + d_n * d_n)) / (1.0 + math.sqrt(kt * kt + q * q))
    e_s = d_t if k == 0.0 else math.atan2(kt, q) / k
    e_psi = (psi - (heading + k * e_s) + math.pi) % (2.0 * math.pi) - math.pi
    return e_s, e_y, e_psi


def stanley_core(st: list, dg: list, c: StanleyConstants, t: float, x: float, y: float,
                 psi: float, u_meas: float, v: float, r: float, px: float, py: float,
                 p_heading: float, p_curv: float, p_speed: float, p_accel: float
                 ) -> tuple[float, float]:
    """One sample: (T, δ), both transmitted."""
    b = c.base
    dt = 0.0
    if st[S_STARTED] > 0.5:
        dt = t - st[S_T_PREV]
        dt = 0.0 if dt < 0.0 else (MAX_STEP_S if dt > MAX_STEP_S else dt)
    st[S_T_PREV] = t
    st[S_STARTED] = 1.0
    u = u_meas if u_meas > 0.0 else 0.0
    k = p_curv
    # CG errors (speed loop) and the front axle's (steering)
    e_s, e_y, e_psi = _errors(x, y, psi, px, py, p_heading, k)
    fx, fy = x + c.cg_to_front * math.cos(psi), y + c.cg_to_front * math.sin(psi)
    _, e_fa, e_psi_fa = _errors(fx, fy, psi, px, py, p_heading, k)
    e_fa += c.front_offset * k  # against the front axle's own path
    stretch = 1.0 - k * e_y
    stretch = 0.2 if stretch < 0.2 else stretch
    s_dot = (u * math.cos(e_psi) - v * math.sin(e_psi)) / stretch
    # lateral
    steer_unsat = (-e_psi_fa - math.atan(c.k * e_fa / (c.k_soft + u)) + k * u * u * c.front_slip
                   + c.k_yaw * (k * s_dot - r))
    limit = steer_limit_at(b, u)
    lo, hi = -limit, limit
    if b.curv_err < math.inf and u > b.curv_err_speed:
        measured = r / u
        lo_w = math.atan(b.wheelbase * (measured - b.curv_err))
        hi_w = math.atan(b.wheelbase * (measured + b.curv_err))
        lo = lo_w if lo_w > lo else lo
        hi = hi_w if hi_w < hi else hi
        if lo > hi:
            lo = hi = 0.5 * (lo + hi)
    steer_law = hi if steer_unsat > hi else (lo if steer_unsat < lo else steer_unsat)
    step = steer_rate_at(b, u) * SAMPLE_S
    d_held = held_step(st[S_D_HELD], steer_law, step, step)
    st[S_D_HELD] = d_held
    # longitudinal: PI on the path's speed profile (the reference's speed, in time)
    speed_ref = p_speed
    speed_error = speed_ref - s_dot
    accel_unsat = p_accel + c.k_p * speed_error + st[S_INTEGRAL]
    accel_law = b.accel_hi if accel_unsat > b.accel_hi else (
        b.accel_lo if accel_unsat < b.accel_lo else accel_unsat)
    a_held = held_step(st[S_A_HELD], accel_law, b.accel_step_up, b.accel_step_down)
    st[S_A_HELD] = a_held
    # conditional integration (anti-windup): not while saturated in its direction
    if dt > 0.0:
        grow = c.k_i * speed_error * dt
        saturated = ((grow > 0.0 and (accel_unsat > b.accel_hi or accel_law > a_held + 1e-12))
                     or (grow < 0.0 and (accel_unsat < b.accel_lo or accel_law < a_held - 1e-12)))
        if not saturated:
            integral = st[S_INTEGRAL] + grow
            st[S_INTEGRAL] = c.i_max if integral > c.i_max else (
                -c.i_max if integral < -c.i_max else integral)
    (dg[0], dg[1], dg[2], dg[3], dg[4], dg[5], dg[6], dg[7], dg[8], dg[9], dg[10], dg[11],
     dg[12], dg[13], dg[14]) = (e_s, e_y, e_psi, e_fa, speed_ref, s_dot, accel_law, steer_law,
                                limit, px, py, p_heading, p_curv, p_speed, st[S_INTEGRAL])
    return b.mass * a_held, d_held


class StanleyController:
    """Stanley + PI speed loop (module docstring); transmits every sample."""

    def __init__(self, params: StanleyParams) -> None:
        if not isinstance(params, StanleyParams):
            raise TypeError("StanleyController needs StanleyParams")
        self.params = params
        self.constants = stanley_constants(params)
        self.governor: ReferenceGovernor | None = None
        self.report_internals = True
        self.reset()

    def reset(self) -> None:
        self.state = [0.0] * STATE_SIZE
        self.diag = [math.nan] * DIAG_SIZE

    def prepare_reference(self, reference: Callable[[float], Reference], duration_s: float,
                          initial_state: tuple[float, ...] = (0.0,) * 6) -> None:
        """As :meth:`controller_app.law.et_acc_car.EtAccCarController.prepare_reference`."""
        self.state[S_HEADING_HINT] = float(initial_state[2])
        if self.params.use_governor:
            self.governor = ReferenceGovernor(reference, duration_s, self.params.envelope,
                                              initial_speed_mps=float(initial_state[3]),
                                              initial_heading_rad=float(initial_state[2]),
                                              params=self.params.governor)

    def _point(self, t_s: float, reference: Reference) -> PathPoint:
        if self.governor is not None:
            return self.governor.point(t_s)
        st = self.state
        pt = path_point(reference, st[S_HEADING_HINT], st[S_CURV_HINT])
        st[S_HEADING_HINT], st[S_CURV_HINT] = pt.heading_rad, pt.curvature_per_m
        return pt

    def step(self, t_s: float, measurement: Measurement, reference: Reference) -> ControlOutput:
        m = measurement
        if not (math.isfinite(t_s) and all(map(math.isfinite, m))
                and all(map(math.isfinite, reference))):
            raise ValueError(f"non-finite controller input at t={t_s!r}: {m!r} {reference!r}")
        pt = self._point(t_s, reference)
        traction, steering = stanley_core(
            self.state, self.diag, self.constants, t_s, m.x_m, m.y_m, m.psi_rad, m.u_mps,
            m.v_mps, m.r_radps, pt.x_m, pt.y_m, pt.heading_rad, pt.curvature_per_m,
            pt.speed_mps, pt.accel_mps2)
        internals = self.internals() if self.report_internals else {}
        return ControlOutput(traction, steering, True, True, internals)

    def internals(self) -> dict[str, float]:
        out = dict(zip(DIAG_NAMES, self.diag))
        out["distance_error_m"] = math.hypot(self.diag[0], self.diag[1])
        out["heading_error_rad"] = self.diag[2]
        return out

    def reference_rows(self) -> list[tuple[float, ...]] | None:
        return None if self.governor is None else self.governor.rows()


__all__ = ["StanleyController", "StanleyGains", "StanleyParams", "stanley_constants",
           "stanley_core"]
