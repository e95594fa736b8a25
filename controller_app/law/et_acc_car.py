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

The law, per 10 ms sample (one kernel over flat vectors, :func:`car_law_kernel`,
compiled by numba from this source or run as it is: :mod:`hil.common.jit`):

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
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, NamedTuple

from controller_app.law.envelope import ActuatorEnvelope
from controller_app.law.governor import GovernorParams, ReferenceGovernor
from controller_app.law.pathframe import PathPoint, path_errors_values, path_point_values
from controller_app.law.types import ControlOutput, Measurement, Reference
from hil.common.jit import compiled, kernel

if TYPE_CHECKING:
    from controller_app.law.types import Vector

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
    # dead zone of ĝ's prediction error r − ĝ p, in LSBs of the measured yaw rate
    # (envelope.yaw_rate_resolution_radps): half an LSB is the rounding error of a
    # quantised r, which a gradient law would otherwise integrate as if it were
    # the car's (the dead-zone modification, Ioannou & Sun, Robust Adaptive
    # Control, 8.4.2) [-]
    gain_dead_zone_lsb: float = 0.5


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
            raise ValueError("trigger_mode must be 'event' or 'periodic', "
                             f"got {self.trigger_mode!r}")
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
    gain_dead: float  # [rad/s]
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
        gain_dead=p.adaptation.gain_dead_zone_lsb * e.yaw_rate_resolution_radps,
        adapt_speed=p.adaptation.adapt_min_speed_mps, periodic=1.0 if periodic else 0.0)


# ------------------------------------------------------------ the kernel's layout
# The kernel's flat vectors (hil.common.jit: a list on the Python path, a
# float64 array compiled). Parameters p: the fields of CarLawConstants, in
# order (numba freezes these positions into the machine code; the cache
# digest covers this file):
(P_MASS, P_WHEELBASE, P_SLIP_FACTOR, P_SIDESLIP_B, P_SIDESLIP_DYN, P_ACCEL_LO, P_ACCEL_HI,
 P_ACCEL_STEP_UP, P_ACCEL_STEP_DOWN, P_ACCEL_GAP, P_ACCEL_THR, P_ACCEL_REL, P_STEER_MAX,
 P_STEER_RATE, P_RATE_U_LO, P_RATE_LO, P_RATE_U_HI, P_RATE_HI, P_LAT_ACCEL, P_LAT_JERK,
 P_CURVATURE_STEERED, P_CURV_ERR, P_CURV_ERR_SPEED, P_STEER_FRAME, P_STEER_GAP, P_STEER_THR,
 P_STEER_REL, P_K_E, P_CATCH, P_K_V, P_LY0, P_TY, P_LPSI0, P_TPSI, P_G_RES, P_RES_LO, P_RES_HI,
 P_G_DRAG, P_DRAG_HI, P_LI0, P_TI, P_KB_MAX, P_KB_BAND, P_RES0, P_G_GAIN, P_GAIN_LO, P_GAIN_HI,
 P_GAIN_P0, P_GAIN_DEAD, P_ADAPT_SPEED, P_PERIODIC) = range(51)
P_SIZE = 51
# state s
(S_T_PREV, S_A_HELD, S_A_SENT, S_A_T, S_D_HELD, S_D_SENT, S_D_T, S_RES, S_DRAG, S_KB,
 S_HEADING_HINT, S_CURV_HINT, S_STARTED, S_GAIN) = range(14)
STATE_SIZE = 14
# output o: the diagnostics of the last sample (read only when internals are asked for)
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
# status of a sample (the shell raises)
OK, BAD_INPUT = range(2)


# ------------------------------------------------------------ the kernels
@kernel
def steer_rate_at(p, u: float) -> float:
    """|dδ/dt| the car follows at speed u (envelope.steer_rate_limit, × margin)."""
    limit = p[P_STEER_RATE]
    if p[P_RATE_LO] < math.inf or p[P_RATE_HI] < math.inf:
        if u <= p[P_RATE_U_LO]:
            scheduled = p[P_RATE_LO]
        elif u >= p[P_RATE_U_HI]:
            scheduled = p[P_RATE_HI]
        else:
            scheduled = p[P_RATE_LO] + (p[P_RATE_HI] - p[P_RATE_LO]) * (u - p[P_RATE_U_LO]) / (
                p[P_RATE_U_HI] - p[P_RATE_U_LO])
        if scheduled < limit:
            limit = scheduled
    if p[P_LAT_JERK] < math.inf:
        ue = u if u > 1.0 else 1.0
        gain = p[P_WHEELBASE] if p[P_CURVATURE_STEERED] > 0.5 else abs(
            p[P_WHEELBASE] * (1.0 - p[P_SLIP_FACTOR] * ue * ue))
        by_jerk = gain * p[P_LAT_JERK] / (ue * ue)
        if by_jerk < limit:
            limit = by_jerk
    return limit


@kernel
def steer_limit_at(p, u: float) -> float:
    """|δ| the car takes at speed u (envelope.steer_limit, × margin)."""
    limit = p[P_STEER_MAX]
    if p[P_LAT_ACCEL] < math.inf:
        ue = u if u > 1.0 else 1.0
        kappa = p[P_LAT_ACCEL] / (ue * ue)
        if p[P_CURVATURE_STEERED] > 0.5:
            by_lat = math.atan(p[P_WHEELBASE] * kappa)
        else:
            by_lat = abs(p[P_WHEELBASE] * (1.0 - p[P_SLIP_FACTOR] * ue * ue)) * kappa
        if by_lat < limit:
            limit = by_lat
    return limit


@kernel
def curvature_window(p, u: float, r: float, lo: float, hi: float) -> tuple[float, float]:
    """(lo, hi) of δ narrowed to a curvature-steered port's window around the
    measured curvature r/u above its speed (one point where the two disagree)."""
    if p[P_CURV_ERR] < math.inf and u > p[P_CURV_ERR_SPEED]:
        measured = r / u
        lo_w = math.atan(p[P_WHEELBASE] * (measured - p[P_CURV_ERR]))
        hi_w = math.atan(p[P_WHEELBASE] * (measured + p[P_CURV_ERR]))
        lo = lo_w if lo_w > lo else lo
        hi = hi_w if hi_w < hi else hi
        if lo > hi:
            lo = hi = 0.5 * (lo + hi)
    return lo, hi


@kernel
def held_step(held: float, target: float, step_up: float, step_down: float) -> float:
    """``held`` moved towards ``target`` by at most step_up (rising) / step_down (falling)."""
    if target > held + step_up:
        return held + step_up
    if target < held - step_down:
        return held - step_down
    return target


@kernel
def inputs_finite(t, x, y, psi, u, v, r, rx, ry, rvx, rvy, rax, ray) -> bool:
    """t, the measurement and the scenario's reference all finite."""
    isfinite = math.isfinite
    return (isfinite(t) and isfinite(x) and isfinite(y) and isfinite(psi) and isfinite(u)
            and isfinite(v) and isfinite(r) and isfinite(rx) and isfinite(ry)
            and isfinite(rvx) and isfinite(rvy) and isfinite(rax) and isfinite(ray))


@kernel
def car_law_core(st, dg, p, t: float, x: float, y: float, psi: float, u_meas: float, v: float,
                 r: float, px: float, py: float, p_heading: float, p_curv: float,
                 p_speed: float, p_accel: float) -> tuple[float, float, bool, bool]:
    """One sample: (T held, δ held, T transmitted, δ transmitted). ``st`` is the
    state (S_*), ``dg`` receives the diagnostics (D_*), ``p`` the constants (P_*)."""
    # -- time since the previous sample; the adaptive estimates' Euler step
    dt = 0.0
    if st[S_STARTED] > 0.5:
        dt = t - st[S_T_PREV]
        dt = 0.0 if dt < 0.0 else (MAX_STEP_S if dt > MAX_STEP_S else dt)
    if st[S_STARTED] < 0.5:
        st[S_RES] = p[P_RES0]
        st[S_GAIN] = 1.0
    st[S_T_PREV] = t
    st[S_STARTED] = 1.0
    u = u_meas if u_meas > 0.0 else 0.0

    # -- 1. path errors
    k = p_curv
    e_s, e_y, e_psi = path_errors_values(x, y, psi, px, py, p_heading, k)
    stretch = 1.0 - k * e_y  # the path's arc per arc of the car's offset path
    stretch = 0.5 if stretch < 0.5 else (2.0 if stretch > 2.0 else stretch)
    cos_e, sin_e = math.cos(e_psi), math.sin(e_psi)
    s_dot = (u_meas * cos_e - v * sin_e) / stretch  # signed: a car rolling back is seen

    # -- 2. longitudinal: the along-track error closed at a bounded extra speed, and
    #    the car's own speed never beyond the reference's plus that extra (far from
    #    the path ṡ says little of how fast the car goes)
    catch = p[P_CATCH]
    speed_demand = p_speed - catch * math.tanh(p[P_K_E] * e_s / catch)
    speed_demand = 0.0 if speed_demand < 0.0 else speed_demand
    speed_error = speed_demand - s_dot
    cap_error = p_speed + catch - u_meas
    if cap_error < speed_error:
        speed_error = cap_error
    resistance = st[S_RES] + st[S_DRAG] * u * u
    accel_unsat = p_accel + p[P_K_V] * speed_error + resistance
    accel_hi, accel_lo = p[P_ACCEL_HI], p[P_ACCEL_LO]
    accel_law = accel_hi if accel_unsat > accel_hi else (
        accel_lo if accel_unsat < accel_lo else accel_unsat)

    # -- 3. lateral
    nominal = p[P_WHEELBASE] * (1.0 - p[P_SLIP_FACTOR] * u * u)  # δ per κ, steady cornering
    gain = nominal / st[S_GAIN]  # the car's, as learnt
    # the CG's course is ψ + β, β = β_κ·κ_car the steady sideslip (β_κ = b at walking
    # pace): it turns with the steering itself, so the course terms are solved for δ
    beta_per_curv = p[P_SIDESLIP_B] - p[P_SIDESLIP_DYN] * u * u
    l_y = p[P_TY] * u if p[P_TY] * u > p[P_LY0] else p[P_LY0]
    l_psi = p[P_TPSI] * u if p[P_TPSI] * u > p[P_LPSI0] else p[P_LPSI0]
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
    limit = steer_limit_at(p, u)
    lo, hi = curvature_window(p, u, r, -limit, limit)
    steer_law = hi if steer_unsat > hi else (lo if steer_unsat < lo else steer_unsat)
    rate = steer_rate_at(p, u)
    steer_step = rate * p[P_STEER_FRAME]

    # -- 4. triggers and the held values
    a_held, d_held = st[S_A_HELD], st[S_D_HELD]
    d_acting = d_held  # what the car has been steering with over the last interval
    a_first, d_first = st[S_A_SENT] < 0.5, st[S_D_SENT] < 0.5
    a_thr = p[P_ACCEL_THR] + p[P_ACCEL_REL] * abs(a_held)
    d_thr = p[P_STEER_THR] + p[P_STEER_REL] * abs(d_held)
    if p[P_PERIODIC] > 0.5:
        send_a, send_d = True, True
    else:
        send_a = a_first or (abs(accel_law - a_held) >= a_thr
                             and t - st[S_A_T] >= p[P_ACCEL_GAP])
        send_d = d_first or (abs(steer_law - d_held) >= d_thr
                             and t - st[S_D_T] >= p[P_STEER_GAP])
    if send_a:
        a_held = held_step(a_held, accel_law, p[P_ACCEL_STEP_UP], p[P_ACCEL_STEP_DOWN])
        st[S_A_HELD], st[S_A_SENT], st[S_A_T] = a_held, 1.0, t
    if send_d:
        d_held = held_step(d_held, steer_law, steer_step, steer_step)
        st[S_D_HELD], st[S_D_SENT], st[S_D_T] = d_held, 1.0, t

    # -- 5. adaptation (explicit Euler over the last interval), anti-windup, projection
    #    saturated upwards: the law wants more than the envelope, or the held value is
    #    held back by the rate (it cannot reach the law's value in this transmission)
    a_sat_hi = accel_unsat > accel_hi or accel_law - a_held > a_thr + 1e-12
    a_sat_lo = accel_unsat < accel_lo or a_held - accel_law > a_thr + 1e-12
    d_sat_hi = steer_unsat > hi or steer_law - d_held > d_thr + 1e-12
    d_sat_lo = steer_unsat < lo or d_held - steer_law > d_thr + 1e-12
    a_hold = 0.0
    d_hold = 0.0
    if dt > 0.0 and u >= p[P_ADAPT_SPEED]:
        d_res = p[P_G_RES] * speed_error * dt
        d_drag = p[P_G_DRAG] * u * u * speed_error * dt
        if (speed_error > 0.0 and a_sat_hi) or (speed_error < 0.0 and a_sat_lo):
            a_hold = 1.0
        else:
            res = st[S_RES] + d_res
            st[S_RES] = p[P_RES_HI] if res > p[P_RES_HI] else (
                p[P_RES_LO] if res < p[P_RES_LO] else res)
            drag = st[S_DRAG] + d_drag
            st[S_DRAG] = p[P_DRAG_HI] if drag > p[P_DRAG_HI] else (0.0 if drag < 0.0 else drag)
        l_i = p[P_TI] * u if p[P_TI] * u > p[P_LI0] else p[P_LI0]
        band = e_y / p[P_KB_BAND]
        d_kb = -u * e_y * dt / (l_y * l_psi * l_i * (1.0 + band * band))
        if (d_kb > 0.0 and d_sat_hi) or (d_kb < 0.0 and d_sat_lo):
            d_hold = 1.0
        else:
            kb = st[S_KB] + d_kb
            kb_max = p[P_KB_MAX]
            st[S_KB] = kb_max if kb > kb_max else (-kb_max if kb < -kb_max else kb)
        # ĝ from the yaw rate the held steering gives (normalised gradient, projected)
        pred = u * d_acting / nominal
        miss = r - st[S_GAIN] * pred  # within the dead zone: the measurement's rounding
        dead = p[P_GAIN_DEAD]
        miss = miss - dead if miss > dead else (miss + dead if miss < -dead else 0.0)
        g_new = st[S_GAIN] + p[P_G_GAIN] * pred * miss * dt / (
            pred * pred + p[P_GAIN_P0] * p[P_GAIN_P0])
        st[S_GAIN] = p[P_GAIN_HI] if g_new > p[P_GAIN_HI] else (
            p[P_GAIN_LO] if g_new < p[P_GAIN_LO] else g_new)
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
    return p[P_MASS] * a_held, d_held, send_a, send_d


@kernel
def car_law_kernel(t, x, y, psi, u, v, r, rx, ry, rvx, rvy, rax, ray,
                   px, py, p_heading, p_curv, p_speed, p_accel, governed, s, p, o):
    """One sample of ET-ACC-car at t [s] with the measurement (x, y, ψ, u, v, r),
    the scenario's reference (x_d … ÿ_d) and, when ``governed``, the governor's
    point (x, y, θ, κ, σ, σ̇) — else the point is the reference's own
    (:func:`~controller_app.law.pathframe.path_point_values`). Returns (status,
    T, δ, T sent?, δ sent?); a non-finite input is BAD_INPUT before any state changes."""
    if not inputs_finite(t, x, y, psi, u, v, r, rx, ry, rvx, rvy, rax, ray):
        return BAD_INPUT, 0.0, 0.0, False, False
    if not governed:
        p_heading, p_curv, p_speed, p_accel = path_point_values(
            rvx, rvy, rax, ray, s[S_HEADING_HINT], s[S_CURV_HINT])
        px, py = rx, ry
        s[S_HEADING_HINT], s[S_CURV_HINT] = p_heading, p_curv
    traction, steering, sent_t, sent_d = car_law_core(
        s, o, p, t, x, y, psi, u, v, r, px, py, p_heading, p_curv, p_speed, p_accel)
    return OK, traction, steering, sent_t, sent_d


def car_kernel_signature(numba):
    """numba's signature of a car-law kernel: t, the measurement, the reference
    and the governed point (19 float64), the governed flag, then the state,
    parameter and output vectors (contiguous float64)."""
    vector = numba.float64[::1]
    return (numba.float64,) * 19 + (numba.boolean, vector, vector, vector)


_NO_POINT = PathPoint(math.nan, math.nan, math.nan, math.nan, math.nan, math.nan)


# ------------------------------------------------------------------ the object
class CarLawShell:
    """The Python shell of a car-grade law kernel (ET-ACC-car, Stanley): the
    constants packed once into the parameter vector, the state and output
    vectors (lists on the Python path, float64 arrays compiled), the governor,
    the inputs in and the :class:`ControlOutput` out, the status raised.
    ``record_internals`` (default True): False leaves ``internals`` empty."""

    KERNEL: Callable = staticmethod(car_law_kernel)
    STATE_SIZE = STATE_SIZE
    DIAG_SIZE = DIAG_SIZE
    HEADING_HINT = S_HEADING_HINT  # the state slot of the initial heading

    def __init__(self, params: Any, constants: tuple, parameter_vector: list[float],
                 jit: bool = True) -> None:
        self.params = params
        self.constants = constants
        self.governor: ReferenceGovernor | None = None
        self.record_internals = True
        self._jit = jit
        twin = compiled(self.KERNEL, car_kernel_signature) if jit else None
        self.compiled = twin is not None
        self._kernel = twin if twin is not None else self.KERNEL
        # float64 arrays compiled, plain lists on the Python path
        self._p: Vector
        self._new_vector: Callable[[int, float], Vector]
        if self.compiled:
            import numpy as np

            self._p = np.array(parameter_vector, dtype=np.float64)
            self._new_vector = lambda size, fill: np.full(size, fill, dtype=np.float64)
        else:  # plain lists: Python floats index and compute fastest
            self._p = [float(value) for value in parameter_vector]
            self._new_vector = lambda size, fill: [fill] * size
        self.reset()

    def reset(self) -> None:
        """Back to the first sample (a re-arm): nothing held, estimates at 0; the
        governor's plan (configuration, not state) is kept."""
        self._s = self._new_vector(self.STATE_SIZE, 0.0)
        self._o = self._new_vector(self.DIAG_SIZE, math.nan)

    @property
    def state(self) -> list[float]:
        """The law's state vector (S_*), a copy."""
        return [float(x) for x in self._s]

    def _diag(self) -> list[float]:
        o = self._o
        return list(o) if isinstance(o, list) else o.tolist()  # list: the Python path

    def prepare_reference(self, reference: Callable[[float], Reference], duration_s: float,
                          initial_state: tuple[float, ...] = (0.0,) * 6) -> None:
        """Re-time the scenario for this car (the run calls it once it knows the
        scenario); without it the law tracks the reference it is given."""
        self._s[self.HEADING_HINT] = float(initial_state[2])
        if self.params.use_governor:
            self.governor = ReferenceGovernor(reference, duration_s, self.params.envelope,
                                              initial_speed_mps=float(initial_state[3]),
                                              initial_heading_rad=float(initial_state[2]),
                                              params=self.params.governor, jit=self._jit)

    def _sample(self, t_s: float, measurement: Measurement,
                reference: Reference) -> tuple[float, float, bool, bool]:
        governor = self.governor
        if governor is None:
            point, governed = _NO_POINT, False
        else:
            point = governor.point(t_s) if math.isfinite(t_s) else _NO_POINT
            governed = True
        status, traction, steering, sent_t, sent_d = self._kernel(
            t_s, *measurement, *reference, *point, governed, self._s, self._p, self._o)
        if status:
            raise ValueError(f"non-finite controller input at t={t_s!r}: {measurement!r} "
                             f"{reference!r}")
        return traction, steering, sent_t, sent_d

    def step(self, t_s: float, measurement: Measurement, reference: Reference) -> ControlOutput:
        traction, steering, sent_t, sent_d = self._sample(t_s, measurement, reference)
        internals = self.internals(reference) if self.record_internals else {}
        return ControlOutput(traction, steering, sent_t, sent_d, internals)

    def internals(self, reference: Reference | None = None) -> dict[str, float]:
        raise NotImplementedError

    def reference_rows(self) -> list[tuple[float, ...]] | None:
        """The governed reference on its grid (governor.ROW_COLUMNS), or None."""
        return None if self.governor is None else self.governor.rows()


class EtAccCarController(CarLawShell):
    """ET-ACC-car (module docstring): the shell around :func:`car_law_kernel`;
    ``internals`` are built only when ``record_internals``. ``jit=False``: the
    pure-Python kernel (the reference, what ``HIL_NO_JIT=1`` runs)."""

    constants: CarLawConstants

    def __init__(self, params: EtAccCarParams, *, jit: bool = True) -> None:
        if not isinstance(params, EtAccCarParams):
            raise TypeError("EtAccCarController needs EtAccCarParams")
        constants = car_law_constants(params)
        super().__init__(params, constants, list(constants), jit)

    def internals(self, reference: Reference | None = None) -> dict[str, float]:
        """The last sample's diagnostics (never on the bus), with the distance to
        the reference point as ``distance_error_m`` and the path heading error as
        ``heading_error_rad`` (the names the run record expects)."""
        dg, st = self._diag(), self._s
        out = dict(zip(DIAG_NAMES, dg))
        out["distance_error_m"] = math.hypot(dg[D_ALONG], dg[D_CROSS])
        out["heading_error_rad"] = dg[D_HEADING]
        out["resistance_hat_mps2"] = float(st[S_RES])
        out["drag_hat_per_m"] = float(st[S_DRAG])
        out["curvature_bias_hat_per_m"] = float(st[S_KB])
        out["steering_gain_hat"] = float(st[S_GAIN])
        out["traction_law_n"] = self.constants.mass * dg[D_ACCEL_LAW]
        return out


def default_car_params(**overrides: Any) -> EtAccCarParams:
    return dataclasses.replace(EtAccCarParams(), **overrides)


__all__ = [
    "DIAG_NAMES",
    "CarAdaptation",
    "CarLateralGains",
    "CarLawConstants",
    "CarLawShell",
    "CarLongitudinalGains",
    "CarTriggers",
    "EtAccCarController",
    "EtAccCarParams",
    "car_kernel_signature",
    "car_law_constants",
    "car_law_core",
    "car_law_kernel",
    "curvature_window",
    "held_step",
    "steer_limit_at",
    "steer_rate_at",
]
