"""ET-ACC-car: an event-triggered adaptive tracking law made for real cars.

Pure math: no can, zenoh or clock imports; time passed in. The paper's ideas
— commands sent only when a trigger rule on each command channel fires,
adaptive estimation of what the law does not know, with projection — on a
structure a car accepts (docs/vehicle.md, "ET-ACC-car"):

* **the car's actuator envelope** (:class:`~controller_app.law.envelope.ActuatorEnvelope`,
  from the car port or from the DBC on the plant emulator): the acceleration
  request within its range and its jerk, the road-wheel angle within its
  range, its (speed-dependent) rate, the lateral acceleration and jerk the car
  steers within, and a curvature-steered car's window around its measured
  curvature — all × ``envelope_share``; the law never asks for more;
* **errors in the path frame** (:mod:`~controller_app.law.pathframe`): along-track
  e_s, cross-track e_y and the heading against the path's tangent, so
  reaching or passing the reference point changes nothing (the paper's
  ψ_d = atan2(y_e, x_e) flips by π there);
* **a reference the car can follow**: the scenario re-timed by the
  :class:`~controller_app.law.governor.ReferenceGovernor` (same path) when the
  run gives the law its scenario (:meth:`EtAccCarController.prepare_reference`);
* **triggers in the car's units**: a channel transmits when the law's value
  has left the held one by more than a threshold made of the car's resolution
  and range (``*_threshold_lsb``, ``*_threshold_range``), never sooner than one
  car command frame after the previous transmission, and a transmission moves
  the held value by at most what the car follows in one frame (rate × frame):
  the port then passes every request unchanged.

The law, per 10 ms sample (scalar code over explicit state, :func:`car_law_core`):

1. path errors at the (governed) reference point P (θ, κ, σ, σ̇);
2. longitudinal: the car's speed along the path ṡ = (u cos e_ψ − v sin e_ψ)/(1 − κ e_y),
   a speed demand v* = σ − c·tanh(k_e e_s / c) (the along-track error closed
   at a bounded extra speed c), a* = σ̇ + k_v (v* − ṡ) + d̂, with d̂ = θ̂₀ + θ̂₂ u²
   the **adaptive estimate of the driving resistance** (rolling, drag,
   cornering): θ̂̇ = γ (v* − ṡ)·(1, u²), projected onto its bounds;
3. lateral, in the distance domain (the same path at any speed): the course
   error e_χ = e_ψ + β(κ, u) (β the car's steady sideslip), an approach angle
   χ* = −atan(e_y/ℓ_y), κ* = κ cos e_χ/(1 − κ e_y) + (χ* − e_χ)/ℓ_ψ + dχ*/ds + κ̂,
   δ* = L (1 − K u²) κ* (opendbc's steady-state steering), β the steady
   sideslip for the steering the car holds, with κ̂ the **adaptive curvature
   bias** (what the car's understeer, mass and tyres differ from the nominal
   by): per metre driven κ̂' = −e_y/(ℓ_y ℓ_ψ ℓ_I), projected;
4. saturation to the envelope; **anti-windup**: each adaptive estimate is
   held while its command is saturated or rate-limited in the direction the
   estimate would push it, and at standstill;
5. the triggers (event) or every sample (``trigger_mode="periodic"``, the
   step per sample then rate × 10 ms).

ℓ_y, ℓ_ψ grow with speed (ℓ = max(ℓ₀, t_ℓ·u)): the approach is a distance at
walking pace and a time (t_ℓ) at speed, so the car's steering lag and the
port's rate limits stay a small part of it.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Callable, NamedTuple

from controller_app.law.envelope import ActuatorEnvelope, steady_sideslip_per_curvature
from controller_app.law.governor import GovernorParams, ReferenceGovernor
from controller_app.law.pathframe import PathPoint, path_errors, path_point
from controller_app.law.types import ControlOutput, Measurement, Reference

SAMPLE_S = 0.01  # the law's sample period [s]
MAX_STEP_S = 0.1  # a longer gap between two samples is integrated as this [s]
TRIGGER_MODES = ("event", "periodic")


@dataclass(frozen=True)
class CarLongitudinalGains:
    along_gain: float = 0.8  # k_e, extra speed per metre of along-track error [1/s]
    catch_up_speed_mps: float = 1.5  # c, bound of that extra speed [m/s]
    speed_gain: float = 2.0  # k_v [1/s]


@dataclass(frozen=True)
class CarLateralGains:
    cross_length_m: float = 3.0  # ℓ_y0, approach length of the cross-track error [m]
    cross_time_s: float = 1.2  # t_y: ℓ_y = max(ℓ_y0, t_y u) [s]
    course_length_m: float = 2.0  # ℓ_ψ0, length over which the course error is closed [m]
    course_time_s: float = 0.6  # t_ψ: ℓ_ψ = max(ℓ_ψ0, t_ψ u) [s]


@dataclass(frozen=True)
class CarAdaptation:
    # θ̂₀(0): a passenger car's rolling resistance (f ≈ 0.015) as the prior [m/s²]
    resistance_prior_mps2: float = 0.15
    resistance_rate: float = 0.3  # γ₀ of θ̂₀ [1/s]
    resistance_min_mps2: float = -0.5  # projection of θ̂₀ [m/s²]
    resistance_max_mps2: float = 1.0
    drag_rate: float = 1e-5  # γ₂ of θ̂₂ (per u²) [s/m²]
    drag_max_per_m: float = 0.005  # projection 0 <= θ̂₂ <= this [1/m]
    # κ̂' = −e_y/(ℓ_y ℓ_ψ ℓ_I) per metre driven: ℓ_I = max(ℓ_I0, t_I u), the
    # integral's length, well beyond ℓ_y and ℓ_ψ (a slow third pole) [m], [s]
    curvature_bias_length_m: float = 20.0  # ℓ_I0
    curvature_bias_time_s: float = 6.0  # t_I
    curvature_bias_max_per_m: float = 0.01  # projection |κ̂| <= this [1/m]
    # the integration is weighted by 1/(1 + (e_y/band)²): a transient (the start, a
    # lane change) winds it little, a bias still reaches it [m]
    curvature_bias_band_m: float = 0.05
    adapt_min_speed_mps: float = 0.3  # estimates held below this speed [m/s]
    # ĝ: the car's curvature per the nominal steady-state curvature of its
    # steering, κ_car = ĝ δ / (L (1 − K u²)), from the measured yaw rate by a
    # normalised gradient: ĝ̇ = γ_g p (r − ĝ p)/(p² + p₀²), p = u δ/(L (1 − K u²))
    gain_rate: float = 0.5  # γ_g [1/s]
    gain_min: float = 0.5  # projection of ĝ [-]
    gain_max: float = 5.0
    gain_yaw_floor_radps: float = 0.02  # p₀ [rad/s]


@dataclass(frozen=True)
class CarTriggers:
    """Thresholds in the car's units: max(lsb × resolution, range_share × range)
    + relative × |held| (the paper's relative term of (16)/(48))."""

    accel_threshold_lsb: float = 1.5  # [-] × the request's LSB
    accel_threshold_range: float = 0.005  # [-] × (a_max − a_min)
    accel_relative: float = 0.0  # [-]
    steer_threshold_lsb: float = 2.0  # [-] × the steering signal's LSB (as δ)
    steer_threshold_range: float = 0.0015  # [-] × 2 δ_max
    steer_relative: float = 0.0  # [-]


@dataclass(frozen=True)
class EtAccCarParams:
    envelope: ActuatorEnvelope = field(default_factory=ActuatorEnvelope)
    longitudinal: CarLongitudinalGains = field(default_factory=CarLongitudinalGains)
    lateral: CarLateralGains = field(default_factory=CarLateralGains)
    adaptation: CarAdaptation = field(default_factory=CarAdaptation)
    triggers: CarTriggers = field(default_factory=CarTriggers)
    governor: GovernorParams = field(default_factory=GovernorParams)
    envelope_margin: float = 0.95  # share of the envelope the commands may use [-]
    use_governor: bool = True  # re-time the scenario when the run gives it
    trigger_mode: str = "event"  # "event" | "periodic"

    def __post_init__(self) -> None:
        if self.trigger_mode not in TRIGGER_MODES:
            raise ValueError(f"trigger_mode must be 'event' or 'periodic', got {self.trigger_mode!r}")
        if not 0.0 < self.envelope_margin <= 1.0:
            raise ValueError(f"envelope_margin must be in (0, 1], got {self.envelope_margin!r}")


class CarLawConstants(NamedTuple):
    """Everything the per-sample core reads, as plain floats."""

    mass: float
    wheelbase: float
    slip_factor: float
    sideslip_b: float  # b [m]
    sideslip_dyn: float  # m a/(L C_r) [s²/m]
    accel_lo: float
    accel_hi: float
    accel_step_up: float  # per transmission [m/s²]
    accel_step_down: float
    accel_gap: float  # least time between two transmissions [s]
    accel_thr: float
    accel_rel: float
    steer_max: float
    steer_rate: float
    rate_u_lo: float
    rate_lo: float
    rate_u_hi: float
    rate_hi: float
    lat_accel: float
    lat_jerk: float
    curvature_steered: float  # 1.0 / 0.0
    curv_err: float
    curv_err_speed: float
    steer_frame: float
    steer_gap: float
    steer_thr: float
    steer_rel: float
    k_e: float
    catch: float
    k_v: float
    ly0: float
    ty: float
    lpsi0: float
    tpsi: float
    g_res: float
    res_lo: float
    res_hi: float
    g_drag: float
    drag_hi: float
    li0: float
    ti: float
    kb_max: float
    kb_band: float
    res0: float
    g_gain: float
    gain_lo: float
    gain_hi: float
    gain_p0: float
    adapt_speed: float
    periodic: float  # 1.0: transmit every sample


def car_law_constants(p: EtAccCarParams) -> CarLawConstants:
    e, m = p.envelope, p.envelope_margin
    tr = p.triggers
    inf = math.inf
    accel_range = e.accel_max_mps2 - e.accel_min_mps2
    periodic = p.trigger_mode == "periodic"
    # a transmission at most every frame (+ one sample of the gateway's hold), moving
    # the held value by what the car follows in a frame; periodic: every sample, by
    # what it follows in a sample
    a_period = SAMPLE_S if periodic else e.accel_frame_s
    d_period = SAMPLE_S if periodic else e.steer_frame_s
    return CarLawConstants(
        mass=e.mass_kg, wheelbase=e.wheelbase_m, slip_factor=e.slip_factor_s2pm2,
        sideslip_b=e.cg_to_rear_m,
        sideslip_dyn=e.mass_kg * e.cg_to_front_m / (e.wheelbase_m * e.cornering_rear_npr),
        accel_lo=m * e.accel_min_mps2, accel_hi=m * e.accel_max_mps2,
        accel_step_up=m * e.jerk_up_max_mps3 * a_period if e.jerk_up_max_mps3 < inf else inf,
        accel_step_down=(m * e.jerk_down_max_mps3 * a_period if e.jerk_down_max_mps3 < inf
                         else inf),
        accel_gap=0.0 if periodic else e.accel_frame_s + SAMPLE_S - 1e-9,
        accel_thr=max(tr.accel_threshold_lsb * e.accel_resolution_mps2,
                      tr.accel_threshold_range * accel_range),
        accel_rel=tr.accel_relative,
        steer_max=m * e.steer_max_rad, steer_rate=m * e.steer_rate_max_radps,
        rate_u_lo=e.steer_rate_speed_low_mps, rate_lo=m * e.steer_rate_at_low_radps,
        rate_u_hi=e.steer_rate_speed_high_mps, rate_hi=m * e.steer_rate_at_high_radps,
        lat_accel=m * e.lat_accel_max_mps2, lat_jerk=m * e.lat_jerk_max_mps3,
        curvature_steered=1.0 if e.curvature_steered else 0.0,
        curv_err=m * e.curvature_error_max_per_m, curv_err_speed=e.curvature_error_speed_mps,
        steer_frame=d_period,
        steer_gap=0.0 if periodic else e.steer_frame_s + SAMPLE_S - 1e-9,
        steer_thr=max(tr.steer_threshold_lsb * e.steer_resolution_rad,
                      tr.steer_threshold_range * 2.0 * e.steer_max_rad),
        steer_rel=tr.steer_relative,
        k_e=p.longitudinal.along_gain, catch=p.longitudinal.catch_up_speed_mps,
        k_v=p.longitudinal.speed_gain,
        ly0=p.lateral.cross_length_m, ty=p.lateral.cross_time_s,
        lpsi0=p.lateral.course_length_m, tpsi=p.lateral.course_time_s,
        g_res=p.adaptation.resistance_rate, res_lo=p.adaptation.resistance_min_mps2,
        res_hi=p.adaptation.resistance_max_mps2, g_drag=p.adaptation.drag_rate,
        drag_hi=p.adaptation.drag_max_per_m, li0=p.adaptation.curvature_bias_length_m,
        ti=p.adaptation.curvature_bias_time_s, kb_max=p.adaptation.curvature_bias_max_per_m,
        kb_band=p.adaptation.curvature_bias_band_m, res0=p.adaptation.resistance_prior_mps2,
        g_gain=p.adaptation.gain_rate, gain_lo=p.adaptation.gain_min,
        gain_hi=p.adaptation.gain_max, gain_p0=p.adaptation.gain_yaw_floor_radps,
        adapt_speed=p.adaptation.adapt_min_speed_mps, periodic=1.0 if periodic else 0.0)


# ------------------------------------------------------------ the scalar core
# explicit state: a list of floats, indices below
(S_T_PREV, S_A_HELD, S_A_SENT, S_A_T, S_D_HELD, S_D_SENT, S_D_T, S_RES, S_DRAG, S_KB,
 S_HEADING_HINT, S_CURV_HINT, S_STARTED, S_GAIN) = range(14)
STATE_SIZE = 14
# diagnostics of the last sample (read only when internals are asked for)
(D_ALONG, D_CROSS, D_HEADING, D_COURSE, D_SPEED_DEMAND, D_PATH_SPEED, D_ACCEL_LAW,
 D_ACCEL_UNSAT, D_CURV_CMD, D_STEER_LAW, D_STEER_UNSAT, D_STEER_LIMIT, D_STEER_RATE,
 D_REF_X, D_REF_Y, D_REF_HEADING, D_REF_CURV, D_REF_SPEED, D_ACCEL_AW, D_STEER_AW) = range(20)
DIAG_SIZE = 20
DIAG_NAMES = ("along_track_m", "cross_track_m", "path_heading_error_rad", "course_error_rad",
              "speed_demand_mps", "path_speed_mps", "accel_law_mps2", "accel_unsaturated_mps2",
              "curvature_command_per_m", "steering_law_rad", "steering_unsaturated_rad",
              "steering_limit_rad", "steering_rate_limit_radps", "ref_x_m", "ref_y_m",
              "ref_heading_rad", "ref_curvature_per_m", "ref_speed_mps",
              "accel_adaptation_held", "steer_adaptation_held")


def steer_rate_at(c: CarLawConstants, u: float) -> float:
    """|dδ/dt| the car follows at speed u (envelope.steer_rate_limit, × margin)."""
    limit = c.steer_rate
    if c.rate_lo < math.inf or c.rate_hi < math.inf:
        if u <= c.rate_u_lo:
            scheduled = c.rate_lo
        elif u >= c.rate_u_hi:
            scheduled = c.rate_hi
        else:
            scheduled = c.rate_lo + (c.rate_hi - c.rate_lo) * (u - c.rate_u_lo) / (
                c.rate_u_hi - c.rate_u_lo)
        if scheduled < limit:
            limit = scheduled
    if c.lat_jerk < math.inf:
        ue = u if u > 1.0 else 1.0
        gain = c.wheelbase if c.curvature_steered > 0.5 else abs(
            c.wheelbase * (1.0 - c.slip_factor * ue * ue))
        by_jerk = gain * c.lat_jerk / (ue * ue)
        if by_jerk < limit:
            limit = by_jerk
    return limit


def steer_limit_at(c: CarLawConstants, u: float) -> float:
    """|δ| the car takes at speed u (envelope.steer_limit, × margin)."""
    limit = c.steer_max
    if c.lat_accel < math.inf:
        ue = u if u > 1.0 else 1.0
        kappa = c.lat_accel / (ue * ue)
        if c.curvature_steered > 0.5:
            by_lat = math.atan(c.wheelbase * kappa)
        else:
            by_lat = abs(c.wheelbase * (1.0 - c.slip_factor * ue * ue)) * kappa
        if by_lat < limit:
            limit = by_lat
    return limit


def held_step(held: float, target: float, step_up: float, step_down: float) -> float:
    """``held`` moved towards ``target`` by at most step_up (rising) / step_down (falling)."""
    if target > held + step_up:
        return held + step_up
    if target < held - step_down:
        return held - step_down
    return target


def car_law_core(st: list, dg: list, c: CarLawConstants, t: float, x: float, y: float,
                 psi: float, u_meas: float, v: float, r: float, px: float, py: float,
                 p_heading: float, p_curv: float, p_speed: float, p_accel: float
                 ) -> tuple[float, float, bool, bool]:
    """One sample: (T held, δ held, T transmitted, δ transmitted). ``st`` is the
    state (S_*), ``dg`` receives the diagnostics (D_*)."""
    # -- time since the previous sample; the adaptive estimates' Euler step
    dt = 0.0
    if st[S_STARTED] > 0.5:
        dt = t - st[S_T_PREV]
        dt = 0.0 if dt < 0.0 else (MAX_STEP_S if dt > MAX_STEP_S else dt)
    if st[S_STARTED] < 0.5:
        st[S_RES] = c.res0
        st[S_GAIN] = 1.0
    st[S_T_PREV] = t
    st[S_STARTED] = 1.0
    u = u_meas if u_meas > 0.0 else 0.0

    # -- 1. path errors (pathframe.path_errors, inlined as floats)
    ch, sh = math.cos(p_heading), math.sin(p_heading)
    dx, dy = x - px, y - py
    d_t = ch * dx + sh * dy
    d_n = -sh * dx + ch * dy
    k = p_curv
    q = 1.0 - k * d_n
    kt = k * d_t
    e_y = (2.0 * d_n - k * (d_t * d_t + d_n * d_n)) / (1.0 + math.sqrt(kt * kt + q * q))
    e_s = d_t if k == 0.0 else math.atan2(kt, q) / k
    e_psi = (psi - (p_heading + k * e_s) + math.pi) % (2.0 * math.pi) - math.pi
    stretch = 1.0 - k * e_y  # the path's arc per arc of the car's offset path
    stretch = 0.5 if stretch < 0.5 else (2.0 if stretch > 2.0 else stretch)
    cos_e, sin_e = math.cos(e_psi), math.sin(e_psi)
    s_dot = (u_meas * cos_e - v * sin_e) / stretch  # signed: a car rolling back is seen

    # -- 2. longitudinal: the along-track error closed at a bounded extra speed, and
    #    the car's own speed never beyond the reference's plus that extra (far from
    #    the path ṡ says little of how fast the car goes)
    speed_demand = p_speed - c.catch * math.tanh(c.k_e * e_s / c.catch)
    speed_demand = 0.0 if speed_demand < 0.0 else speed_demand
    speed_error = speed_demand - s_dot
    cap_error = p_speed + c.catch - u_meas
    if cap_error < speed_error:
        speed_error = cap_error
    resistance = st[S_RES] + st[S_DRAG] * u * u
    accel_unsat = p_accel + c.k_v * speed_error + resistance
    accel_law = c.accel_hi if accel_unsat > c.accel_hi else (
        c.accel_lo if accel_unsat < c.accel_lo else accel_unsat)

    # -- 3. lateral
    nominal = c.wheelbase * (1.0 - c.slip_factor * u * u)  # δ per κ, steady cornering
    gain = nominal / st[S_GAIN]  # the car's, as learnt
    # the CG's course is ψ + β, β = β_κ·κ_car the steady sideslip (β_κ = b at walking
    # pace): it turns with the steering itself, so the course terms are solved for δ
    beta_per_curv = c.sideslip_b - c.sideslip_dyn * u * u
    l_y = c.ty * u if c.ty * u > c.ly0 else c.ly0
    l_psi = c.tpsi * u if c.tpsi * u > c.lpsi0 else c.lpsi0
    ratio = e_y / l_y
    chi_ref = -math.atan(ratio)
    soften = 1.0 / (1.0 + ratio * ratio)
    beta_held = beta_per_curv * st[S_D_HELD] / gain
    # κ* = κ cos e_χ/(1 − κ e_y) + (χ* − e_χ)/ℓ_ψ + dχ*/ds + κ̂, with e_χ = e_ψ + β and
    # dχ*/ds = −sin(e_χ)/(ℓ_y (1 + (e_y/ℓ_y)²)), linear in β = β_κ κ*:
    # κ* = A − B β_κ κ*  ->  κ* = A / (1 + B β_κ)
    coef_a = (k * math.cos(e_psi + beta_held) / stretch + (chi_ref - e_psi) / l_psi
              - math.sin(e_psi) * soften / l_y + st[S_KB])
    coef_b = 1.0 / l_psi + math.cos(e_psi) * soften / l_y
    curv_cmd = coef_a / (1.0 + coef_b * beta_per_curv)
    e_chi = e_psi + beta_per_curv * curv_cmd
    steer_unsat = gain * curv_cmd
    limit = steer_limit_at(c, u)
    lo, hi = -limit, limit
    if c.curv_err < math.inf and u > c.curv_err_speed:  # the port's window around r/u
        measured = r / u
        lo_w = math.atan(c.wheelbase * (measured - c.curv_err))
        hi_w = math.atan(c.wheelbase * (measured + c.curv_err))
        lo = lo_w if lo_w > lo else lo
        hi = hi_w if hi_w < hi else hi
        if lo > hi:
            lo = hi = 0.5 * (lo + hi)
    steer_law = hi if steer_unsat > hi else (lo if steer_unsat < lo else steer_unsat)
    rate = steer_rate_at(c, u)
    steer_step = rate * c.steer_frame

    # -- 4. triggers and the held values
    a_held, d_held = st[S_A_HELD], st[S_D_HELD]
    d_acting = d_held  # what the car has been steering with over the last interval
    a_first, d_first = st[S_A_SENT] < 0.5, st[S_D_SENT] < 0.5
    a_thr = c.accel_thr + c.accel_rel * abs(a_held)
    d_thr = c.steer_thr + c.steer_rel * abs(d_held)
    if c.periodic > 0.5:
        send_a, send_d = True, True
    else:
        send_a = a_first or (abs(accel_law - a_held) >= a_thr and t - st[S_A_T] >= c.accel_gap)
        send_d = d_first or (abs(steer_law - d_held) >= d_thr and t - st[S_D_T] >= c.steer_gap)
    if send_a:
        a_held = held_step(a_held, accel_law, c.accel_step_up, c.accel_step_down)
        st[S_A_HELD], st[S_A_SENT], st[S_A_T] = a_held, 1.0, t
    if send_d:
        d_held = held_step(d_held, steer_law, steer_step, steer_step)
        st[S_D_HELD], st[S_D_SENT], st[S_D_T] = d_held, 1.0, t

    # -- 5. adaptation (explicit Euler over the last interval), anti-windup, projection
    #    saturated upwards: the law wants more than the envelope, or the held value is
    #    held back by the rate (it cannot reach the law's value in this transmission)
    a_sat_hi = accel_unsat > c.accel_hi or accel_law - a_held > a_thr + 1e-12
    a_sat_lo = accel_unsat < c.accel_lo or a_held - accel_law > a_thr + 1e-12
    d_sat_hi = steer_unsat > hi or steer_law - d_held > d_thr + 1e-12
    d_sat_lo = steer_unsat < lo or d_held - steer_law > d_thr + 1e-12
    a_hold = 0.0
    d_hold = 0.0
    if dt > 0.0 and u >= c.adapt_speed:
        d_res = c.g_res * speed_error * dt
        d_drag = c.g_drag * u * u * speed_error * dt
        if (speed_error > 0.0 and a_sat_hi) or (speed_error < 0.0 and a_sat_lo):
            a_hold = 1.0
        else:
            res = st[S_RES] + d_res
            st[S_RES] = c.res_hi if res > c.res_hi else (c.res_lo if res < c.res_lo else res)
            drag = st[S_DRAG] + d_drag
            st[S_DRAG] = c.drag_hi if drag > c.drag_hi else (0.0 if drag < 0.0 else drag)
        l_i = c.ti * u if c.ti * u > c.li0 else c.li0
        band = e_y / c.kb_band
        d_kb = -u * e_y * dt / (l_y * l_psi * l_i * (1.0 + band * band))
        if (d_kb > 0.0 and d_sat_hi) or (d_kb < 0.0 and d_sat_lo):
            d_hold = 1.0
        else:
            kb = st[S_KB] + d_kb
            st[S_KB] = c.kb_max if kb > c.kb_max else (-c.kb_max if kb < -c.kb_max else kb)
        # ĝ from the yaw rate the held steering gives (normalised gradient, projected)
        pred = u * d_acting / nominal
        g_new = st[S_GAIN] + c.g_gain * pred * (r - st[S_GAIN] * pred) * dt / (
            pred * pred + c.gain_p0 * c.gain_p0)
        st[S_GAIN] = c.gain_hi if g_new > c.gain_hi else (c.gain_lo if g_new < c.gain_lo
                                                           else g_new)
    else:
        a_hold = d_hold = 1.0

    dg[D_ALONG], dg[D_CROSS], dg[D_HEADING], dg[D_COURSE] = e_s, e_y, e_psi, e_chi
    dg[D_SPEED_DEMAND], dg[D_PATH_SPEED] = speed_demand, s_dot
    dg[D_ACCEL_LAW], dg[D_ACCEL_UNSAT] = accel_law, accel_unsat
    dg[D_CURV_CMD], dg[D_STEER_LAW], dg[D_STEER_UNSAT] = curv_cmd, steer_law, steer_unsat
    dg[D_STEER_LIMIT], dg[D_STEER_RATE] = limit, rate
    dg[D_REF_X], dg[D_REF_Y], dg[D_REF_HEADING] = px, py, p_heading
    dg[D_REF_CURV], dg[D_REF_SPEED] = p_curv, p_speed
    dg[D_ACCEL_AW], dg[D_STEER_AW] = a_hold, d_hold
    return c.mass * a_held, d_held, send_a, send_d


# ------------------------------------------------------------------ the object
class EtAccCarController:
    """ET-ACC-car (module docstring). ``step`` is the thin shell around
    :func:`car_law_core`; ``internals`` are built only when ``report_internals``."""

    def __init__(self, params: EtAccCarParams) -> None:
        if not isinstance(params, EtAccCarParams):
            raise TypeError("EtAccCarController needs EtAccCarParams")
        self.params = params
        self.constants = car_law_constants(params)
        self.governor: ReferenceGovernor | None = None
        self.report_internals = True
        self.reset()

    def reset(self) -> None:
        """Back to the first sample (a re-arm): nothing held, estimates at 0; the
        governor's plan (configuration, not state) is kept."""
        self.state = [0.0] * STATE_SIZE
        self.diag = [math.nan] * DIAG_SIZE

    def prepare_reference(self, reference: Callable[[float], Reference], duration_s: float,
                          initial_state: tuple[float, ...] = (0.0,) * 6) -> None:
        """Re-time the scenario for this car (the run calls it once it knows the
        scenario); without it the law tracks the reference it is given."""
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
        traction, steering, sent_t, sent_d = car_law_core(
            self.state, self.diag, self.constants, t_s, m.x_m, m.y_m, m.psi_rad, m.u_mps,
            m.v_mps, m.r_radps, pt.x_m, pt.y_m, pt.heading_rad, pt.curvature_per_m,
            pt.speed_mps, pt.accel_mps2)
        internals = self.internals(reference) if self.report_internals else {}
        return ControlOutput(traction, steering, sent_t, sent_d, internals)

    def internals(self, reference: Reference | None = None) -> dict[str, float]:
        """The last sample's diagnostics (never on the bus), with the distance to
        the reference point as ``distance_error_m`` and the path heading error as
        ``heading_error_rad`` (the names the run record expects)."""
        dg, st = self.diag, self.state
        out = dict(zip(DIAG_NAMES, dg))
        out["distance_error_m"] = math.hypot(dg[D_ALONG], dg[D_CROSS])
        out["heading_error_rad"] = dg[D_HEADING]
        out["resistance_hat_mps2"] = st[S_RES]
        out["drag_hat_per_m"] = st[S_DRAG]
        out["curvature_bias_hat_per_m"] = st[S_KB]
        out["steering_gain_hat"] = st[S_GAIN]
        out["traction_law_n"] = self.constants.mass * dg[D_ACCEL_LAW]
        return out

    def reference_rows(self) -> list[tuple[float, ...]] | None:
        """The governed reference on its grid (governor.ROW_COLUMNS), or None."""
        return None if self.governor is None else self.governor.rows()


def default_car_params(**overrides: Any) -> EtAccCarParams:
    return dataclasses.replace(EtAccCarParams(), **overrides)


__all__ = ["CarAdaptation", "CarLateralGains", "CarLawConstants", "CarLongitudinalGains",
           "CarTriggers", "DIAG_NAMES", "EtAccCarController", "EtAccCarParams",
           "car_law_constants", "car_law_core", "held_step", "steer_limit_at", "steer_rate_at"]
