"""What a car-grade law knows of the actuators it drives: one frozen envelope.

Pure math: no can, zenoh or clock imports. The law (``et-acc-car``,
``stanley``) never asks for more than this envelope, in the link's units:
the drive force T [N] (T = m·a with the port's mass, so the car's
acceleration request is exactly a) and the road-wheel angle δ [rad].

Who fills it in (the law never reads a DBC or a car port itself):

* driving a car: ``hil.vehicle.envelope.car_envelope(platform)`` from the
  opendbc port's CarParams (mass, wheelbase, steer ratio, the slip factor of
  its ``VehicleModel``) and the limits its ``carcontroller``/``values`` apply
  (acceleration range and jerk, steering-wheel angle and angle rate for an
  angle-steered car, curvature and curvature rate for a curvature-steered one,
  the lateral acceleration and jerk it steers within), each converted to δ;
* on the plant emulator: ``hil.runner.setup.dbc_envelope`` from the project
  DBC's signal ranges and resolutions (T ±20 kN at 0.05 N, δ ±1 rad at
  2·10⁻⁶ rad) and the vehicle the law knows (Table 1's mass). The defaults
  below are those figures, so ``make_controller("et-acc-car")`` alone is the
  plant emulator's law.

Speed-dependent limits are functions of the longitudinal speed u [m/s]
(:func:`steer_limit`, :func:`steer_rate_limit`); opendbc evaluates its
lateral-acceleration and -jerk limits at max(u, 1 m/s), and so do these.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

INF = math.inf


@dataclass(frozen=True)
class ActuatorEnvelope:
    """The actuator envelope (units in the comments; ``inf``: no such limit)."""

    # -- the car
    # the car takes a path curvature κ = tan(δ)/L (its limits are on κ, kinematic);
    # False: a road-wheel angle (its limits through the vehicle model, δ = L κ (1 − K u²))
    curvature_steered: bool = False
    mass_kg: float = 1480.0  # m of T = m·a (the port's CarParams.mass) [kg]
    wheelbase_m: float = 2.68  # L [m]
    # K of δ = L·κ·(1 − K u²), opendbc's calc_slip_factor (< 0: understeer) [s²/m²]
    slip_factor_s2pm2: float = 0.0
    cg_to_front_m: float = 1.05  # a [m] (the steady sideslip of the CG)
    cornering_rear_npr: float = 95000.0  # C_r, axle [N/rad] (the steady sideslip)
    # -- longitudinal: the acceleration request a = T/m
    accel_min_mps2: float = -20000.0 / 1480.0  # most negative request [m/s²]
    accel_max_mps2: float = 20000.0 / 1480.0  # largest request [m/s²]
    jerk_up_max_mps3: float = INF  # fastest rise of the request the car follows [m/s³]
    jerk_down_max_mps3: float = INF  # fastest fall [m/s³]
    accel_frame_s: float = 0.01  # period of the car's acceleration command frame [s]
    accel_resolution_mps2: float = 0.05 / 1480.0  # LSB of the request [m/s²]
    # -- lateral, as the road-wheel angle δ
    steer_max_rad: float = 1.0  # |δ| [rad]
    steer_rate_max_radps: float = INF  # |dδ/dt| at every speed [rad/s]
    # a speed-scheduled rate limit (curvature-steered ports): linear in u between
    # two points, held outside them [m/s], [rad/s]
    steer_rate_speed_low_mps: float = 0.0
    steer_rate_at_low_radps: float = INF
    steer_rate_speed_high_mps: float = 1.0
    steer_rate_at_high_radps: float = INF
    lat_accel_max_mps2: float = INF  # |κ|·u² the steering stays within [m/s²]
    lat_jerk_max_mps3: float = INF  # |dκ/dt|·u² [m/s³]
    steer_frame_s: float = 0.01  # period of the car's steering command frame [s]
    steer_resolution_rad: float = 2e-6  # LSB of the car's steering signal, as δ [rad]
    # curvature-steered ports above a speed keep the request within this of the
    # measured curvature r/u (Ford: 0.002 1/m above 9 m/s) [1/m], [m/s]
    curvature_error_max_per_m: float = INF
    curvature_error_speed_mps: float = 0.0
    # -- what the law measures the car's turn with
    # LSB of the yaw rate the law is fed, as the car's sensor gives it (Tesla: one
    # 0.04 km/h step of the rear wheels' speed difference over the track; the plant
    # emulator: the link DBC's YawRate) [rad/s]
    yaw_rate_resolution_radps: float = 0.001
    # -- the reference governor's speed cap (not an actuator: a speed the car may use)
    speed_max_mps: float = 30.0  # [m/s]

    def __post_init__(self) -> None:
        if not isinstance(self.curvature_steered, bool):
            raise ValueError("ActuatorEnvelope.curvature_steered must be true or false, got "
                             f"{self.curvature_steered!r}")
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "curvature_steered":
                continue
            if not isinstance(value, (int, float)) or math.isnan(value):
                raise ValueError(f"ActuatorEnvelope.{f.name} must be a number, got {value!r}")
        positive = ("mass_kg", "wheelbase_m", "cg_to_front_m", "cornering_rear_npr",
                    "jerk_up_max_mps3", "jerk_down_max_mps3", "accel_frame_s",
                    "accel_resolution_mps2", "steer_max_rad", "steer_rate_max_radps",
                    "steer_rate_at_low_radps", "steer_rate_at_high_radps",
                    "lat_accel_max_mps2", "lat_jerk_max_mps3", "steer_frame_s",
                    "steer_resolution_rad", "curvature_error_max_per_m", "speed_max_mps",
                    "yaw_rate_resolution_radps")
        for name in positive:
            if not getattr(self, name) > 0.0:
                raise ValueError(f"ActuatorEnvelope.{name} must be > 0, "
                                 f"got {getattr(self, name)!r}")
        if not self.accel_min_mps2 < 0.0 < self.accel_max_mps2:
            raise ValueError("ActuatorEnvelope needs accel_min_mps2 < 0 < accel_max_mps2, got "
                             f"{self.accel_min_mps2!r}, {self.accel_max_mps2!r}")
        if not self.steer_rate_speed_low_mps < self.steer_rate_speed_high_mps:
            raise ValueError("ActuatorEnvelope.steer_rate_speed_low_mps must be < "
                             "steer_rate_speed_high_mps")
        for name in ("mass_kg", "wheelbase_m", "accel_min_mps2", "accel_max_mps2",
                     "accel_frame_s", "steer_frame_s"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"ActuatorEnvelope.{name} must be finite")

    @property
    def cg_to_rear_m(self) -> float:
        return self.wheelbase_m - self.cg_to_front_m


def curvature_gain(env: ActuatorEnvelope, u_mps: float) -> float:
    """L·(1 − K u²): δ = this × κ in steady cornering (opendbc's
    ``VehicleModel.get_steer_from_curvature`` per road-wheel angle) [m]."""
    return env.wheelbase_m * (1.0 - env.slip_factor_s2pm2 * u_mps * u_mps)


def steady_sideslip_per_curvature(env: ActuatorEnvelope, u_mps: float) -> float:
    """β/κ of the CG in steady cornering, b − m a u²/(L C_r) [m]
    (the linear single track; b at walking pace)."""
    return env.cg_to_rear_m - (env.mass_kg * env.cg_to_front_m * u_mps * u_mps
                               / (env.wheelbase_m * env.cornering_rear_npr))


def limit_gain(env: ActuatorEnvelope, u_mps: float) -> float:
    """dδ/dκ of the car's own limits at speed u [m]: L for a curvature-steered
    car (κ = tan δ / L, the bound at small angles), L (1 − K u²) through the
    vehicle model for an angle-steered one."""
    return env.wheelbase_m if env.curvature_steered else abs(curvature_gain(env, u_mps))


def steer_limit(env: ActuatorEnvelope, u_mps: float) -> float:
    """Largest |δ| at speed u [rad]: the range and the lateral acceleration."""
    limit = env.steer_max_rad
    if env.lat_accel_max_mps2 < INF:
        ue = u_mps if u_mps > 1.0 else 1.0
        kappa = env.lat_accel_max_mps2 / (ue * ue)
        by_lat = (math.atan(env.wheelbase_m * kappa) if env.curvature_steered
                  else limit_gain(env, ue) * kappa)
        if by_lat < limit:
            limit = by_lat
    return limit


def steer_rate_limit(env: ActuatorEnvelope, u_mps: float) -> float:
    """Largest |dδ/dt| at speed u [rad/s]: the constant cap, the speed schedule
    and the lateral jerk."""
    limit = env.steer_rate_max_radps
    lo, hi = env.steer_rate_speed_low_mps, env.steer_rate_speed_high_mps
    r_lo, r_hi = env.steer_rate_at_low_radps, env.steer_rate_at_high_radps
    if r_lo < INF or r_hi < INF:
        if u_mps <= lo:
            scheduled = r_lo
        elif u_mps >= hi:
            scheduled = r_hi
        else:
            scheduled = r_lo + (r_hi - r_lo) * (u_mps - lo) / (hi - lo)
        if scheduled < limit:
            limit = scheduled
    if env.lat_jerk_max_mps3 < INF:
        ue = u_mps if u_mps > 1.0 else 1.0
        by_jerk = limit_gain(env, ue) * env.lat_jerk_max_mps3 / (ue * ue)
        if by_jerk < limit:
            limit = by_jerk
    return limit


def curvature_rate_limit(env: ActuatorEnvelope, u_mps: float) -> float:
    """|dκ/dt| the steering can follow at speed u [1/(m·s)]."""
    return steer_rate_limit(env, u_mps) / abs(curvature_gain(env, max(u_mps, 1.0)))


ENVELOPE_FIELDS = tuple(f.name for f in fields(ActuatorEnvelope))

__all__ = [
    "ENVELOPE_FIELDS",
    "INF",
    "ActuatorEnvelope",
    "curvature_gain",
    "curvature_rate_limit",
    "limit_gain",
    "steady_sideslip_per_curvature",
    "steer_limit",
    "steer_rate_limit",
]
