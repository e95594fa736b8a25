"""One opendbc car port: CarState in, CarControl from the held T and δ, frames out.

:class:`CarPort` opens ``opendbc.car.car_helpers.interfaces[platform]`` with
the car's fingerprint and ``alpha_long=True`` (longitudinal control by the
port) and, each 10 ms (``DT_CTRL``):

1. :meth:`CarPort.update` feeds the frames received from the car to
   ``CarInterface.update`` -> ``CarState`` (with ``canValid``/``canTimeout``:
   every message the port's CarState reads is present, on time, with good
   checksums and counters);
2. :meth:`CarPort.actuate` fills a ``CarControl`` from the held commands and
   calls ``CarInterface.apply`` -> the frames to send, exactly as the port
   makes them (counters, checksums, cadence, limits).

Command conversions (documented in docs/vehicle.md):

* traction/brake force T -> acceleration request ``a = T / m`` with the port's
  mass ``CarParams.mass`` (curb mass + opendbc's 136 kg payload). The car's
  ACC is asked for the acceleration the force would give a car of that mass
  without resistances; the emulator (and a real car, approximately) turns it
  back into that force, so the chain carries T unchanged up to the limits.
* road-wheel angle δ -> for angle-steered cars the steering-wheel angle
  ``δ_sw = δ · steerRatio`` [deg] (``CarControl.actuators.steeringAngleDeg``);
  for curvature-steered cars the path curvature of the kinematic bicycle
  ``κ = tan(δ) / wheelbase`` (``actuators.curvature``), which ignores the
  understeer of a real car (the car's own controller closes that loop).

Sign conventions are openpilot's: positive = left, as the paper's δ and ψ.

Clamps: every command frame the port sends while active is decoded and
compared with the request; a difference beyond half an LSB of the signal
counts as clamped (:class:`ClampCounters`): the port's angle-rate and lateral
acceleration limits (Tesla), curvature range, rate and error limits and the
creep compensation (Ford), the acceleration range and jerk limits (both).

Disengaged (``active=False``): lateral and longitudinal inactive, the
acceleration request a bounded braking ``disengage_accel_mps2`` (never
positive); what reaches the car is what the port does with that (Tesla sends
it in DAS_control, Ford drops the brake request and the car coasts).
"""
from __future__ import annotations

import logging
import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, NamedTuple

from hil.vehicle.cars import ANGLE, CarProfile, get_profile
from plant_emulator.model import VehicleParams

logger = logging.getLogger(__name__)

INSTALL_HINT = ("opendbc is not installed: pip install 'hil-can-stack[car]' "
                "(opendbc needs Python >= 3.11 and < 3.13)")


class CarPortUnavailable(ImportError):
    """opendbc (the ``car`` extra) is missing or cannot be imported."""


try:
    from opendbc.can import CANParser
    from opendbc.car import DT_CTRL, structs
    from opendbc.car.car_helpers import interfaces
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise CarPortUnavailable(f"{INSTALL_HINT} ({exc})") from exc

GearShifter = structs.CarState.GearShifter
DT_CTRL_NS = int(round(DT_CTRL * 1e9))  # 10 ms [ns]
DEFAULT_DISENGAGE_ACCEL_MPS2 = -1.0  # bounded braking while disengaged (~0.1 g) [m/s²]


class CanFrame(NamedTuple):
    """opendbc's frame tuple (``CanData``): address, payload, opendbc bus number."""

    address: int
    data: bytes
    bus: int


class CarSensors(NamedTuple):
    """What the estimator reads from the car, in the paper's conventions."""

    speed_mps: float  # u, longitudinal speed [m/s]
    yaw_rate_radps: float | None  # r, counter-clockwise + [rad/s] (None: not measured)
    lateral_accel_mps2: float | None  # a_y at the CG, left + [m/s²] (None: not measured)
    road_wheel_angle_rad: float  # δ measured by the EPS, left + [rad]


@dataclass(frozen=True)
class CarPortParams:
    """The car's figures as the port gives them (CarParams), SI units."""

    platform: str
    steering: str  # ANGLE or CURVATURE
    mass_kg: float  # CarParams.mass (curb + 136 kg payload) [kg]
    wheelbase_m: float  # [m]
    center_to_front_m: float  # CG to front axle, a [m]
    steer_ratio: float  # steering-wheel angle / road-wheel angle [-]
    yaw_inertia_kgm2: float  # CarParams.rotationalInertia (opendbc's scaled estimate) [kg·m²]
    tire_stiffness_front_npr: float  # C_f, front axle (opendbc's scaled estimate) [N/rad]
    tire_stiffness_rear_npr: float  # C_r, rear axle [N/rad]
    pcm_cruise: bool  # engagement follows the car's own cruise state
    openpilot_longitudinal: bool  # the port sends the acceleration commands

    @property
    def center_to_rear_m(self) -> float:
        return self.wheelbase_m - self.center_to_front_m

    def vehicle_params(self, base: VehicleParams | None = None) -> VehicleParams:
        """Model (5)'s parameters for this car: mass, a, b, I, C_f, C_r from the
        port; h, f, k₁, k₂, the tyre speed floor and the sign readings from
        ``base`` (Table 1 by default)."""
        import dataclasses
        base = base or VehicleParams()
        return dataclasses.replace(
            base, mass_kg=self.mass_kg, yaw_inertia_kgm2=self.yaw_inertia_kgm2,
            cg_to_front_m=self.center_to_front_m, cg_to_rear_m=self.center_to_rear_m,
            cornering_front_npr=self.tire_stiffness_front_npr,
            cornering_rear_npr=self.tire_stiffness_rear_npr)

    # -- command conversions (one place, used by the port and the emulator) --
    def steering_command(self, steering_rad: float) -> float:
        """δ -> steering-wheel angle [deg] (angle cars) or curvature [1/m]."""
        if self.steering == ANGLE:
            return math.degrees(steering_rad) * self.steer_ratio
        return math.tan(steering_rad) / self.wheelbase_m

    def road_wheel_angle(self, command: float) -> float:
        """Inverse of :meth:`steering_command`."""
        if self.steering == ANGLE:
            return math.radians(command / self.steer_ratio)
        return math.atan(command * self.wheelbase_m)

    def accel_request(self, traction_n: float) -> float:
        """T -> a = T / m [m/s²]."""
        return traction_n / self.mass_kg

    def traction_force(self, accel_mps2: float) -> float:
        """a -> T = m a [N]."""
        return accel_mps2 * self.mass_kg


@dataclass
class ClampCounters:
    """Command frames sent while active, and how many the port changed."""

    steering_frames: int = 0
    steering_clamped: int = 0
    steering_max_excess: float = 0.0  # |requested − sent| [deg of wheel, or 1/m: see unit]
    accel_frames: int = 0
    accel_clamped: int = 0
    accel_max_excess_mps2: float = 0.0
    steering: str = ANGLE  # the port's steering command: ANGLE [deg] or CURVATURE [1/m]

    @property
    def steering_excess_key(self) -> str:
        """The key with its unit: ``steering_max_excess_deg`` (an angle-steered
        car's wheel angle) or ``steering_max_excess_per_m`` (a curvature)."""
        return "steering_max_excess_" + ("deg" if self.steering == ANGLE else "per_m")

    def as_dict(self) -> dict[str, float | int]:
        return {"steering_frames": self.steering_frames,
                "steering_clamped": self.steering_clamped,
                self.steering_excess_key: self.steering_max_excess,
                "accel_frames": self.accel_frames, "accel_clamped": self.accel_clamped,
                "accel_max_excess_mps2": self.accel_max_excess_mps2}


class CommandReadback(NamedTuple):
    """What one apply() put in its command frames (openpilot units; None: not
    in this cycle's frames). ``*_lsb``: resolution of that signal."""

    steering: float | None
    steering_lsb: float
    accel_mps2: float | None
    accel_lsb: float


def open_car_params(platform: str, fingerprint: dict[int, dict[int, int]] | None = None):
    """(opendbc CarParams, :class:`CarPortParams`) of ``platform`` with its
    fingerprint (the profile's when None), longitudinal control by the port."""
    return _open_car_params(get_profile(platform), fingerprint)


def _open_car_params(profile: CarProfile, fingerprint: dict[int, dict[int, int]] | None):
    platform = profile.platform
    if platform not in interfaces:
        raise KeyError(f"opendbc has no car port {platform!r}")
    prints: dict[int, dict[int, int]] = {i: {} for i in range(8)}
    for bus, addresses in (profile.fingerprint if fingerprint is None else fingerprint).items():
        prints.setdefault(bus, {}).update(addresses)
    cp = interfaces[platform].get_params(platform, prints, [], alpha_long=True,
                                         is_release=False, docs=False)
    params = CarPortParams(
        platform=platform, steering=profile.steering, mass_kg=float(cp.mass),
        wheelbase_m=float(cp.wheelbase), center_to_front_m=float(cp.centerToFront),
        steer_ratio=float(cp.steerRatio), yaw_inertia_kgm2=float(cp.rotationalInertia),
        tire_stiffness_front_npr=float(cp.tireStiffnessFront),
        tire_stiffness_rear_npr=float(cp.tireStiffnessRear),
        pcm_cruise=bool(cp.pcmCruise),
        openpilot_longitudinal=bool(cp.openpilotLongitudinalControl))
    return cp, params


@dataclass(frozen=True)
class ResolvedCar:
    """A car resolved once (:func:`resolve_car`): its profile, opendbc's
    CarParams for its fingerprint and the port's figures. One object is what
    the emulator, the port, the car side and the estimator of a run share
    (opendbc's ``get_params`` runs once per process, not once per part)."""

    profile: CarProfile
    car_params: Any  # opendbc CarParams (capnp struct; read, never changed)
    params: CarPortParams
    fingerprint: Any = None  # what get_params was given (None: the profile's)

    @property
    def platform(self) -> str:
        return self.profile.platform


def resolve_car(car: str | ResolvedCar,
                fingerprint: dict[int, dict[int, int]] | None = None) -> ResolvedCar:
    """``car`` resolved (a platform name), or ``car`` itself when it already is
    (then ``fingerprint`` must be None or its own)."""
    if isinstance(car, ResolvedCar):
        if fingerprint is not None and fingerprint != car.fingerprint:
            raise ValueError(f"{car.platform} was resolved with another fingerprint")
        return car
    profile = get_profile(car)
    cp, params = _open_car_params(profile, fingerprint)
    return ResolvedCar(profile, cp, params, fingerprint)


# (reason, condition on CarState), causes before their consequences (an ACC
# fault also drops the cruise)
_BLOCKERS = (
    ("can_invalid", lambda cs: not cs.canValid),
    ("can_timeout", lambda cs: cs.canTimeout),
    ("steer_fault", lambda cs: cs.steerFaultTemporary or cs.steerFaultPermanent),
    ("acc_fault", lambda cs: cs.accFaulted),
    ("door_open", lambda cs: cs.doorOpen),
    ("seatbelt_unlatched", lambda cs: cs.seatbeltUnlatched),
    ("brake_pressed", lambda cs: cs.brakePressed),
    ("driver_steering_override", lambda cs: cs.steeringDisengage),
    ("vehicle_sensors_invalid", lambda cs: cs.vehicleSensorsInvalid),
    ("stock_lane_keeping_on", lambda cs: cs.invalidLkasSetting),
    ("stock_aeb", lambda cs: cs.stockAeb),
)


def engagement_blockers(cs, drivable_gears: Iterable, pcm_cruise: bool) -> tuple[str, ...]:
    """Why the car may not be engaged now (empty: it may): the conditions a
    car port's user (openpilot) checks before and while engaged."""
    reasons = [name for name, blocked in _BLOCKERS[:4] if blocked(cs)]
    if pcm_cruise and not cs.cruiseState.enabled:
        reasons.append("cruise_not_engaged")
    if cs.gearShifter not in (GearShifter.drive, *drivable_gears):
        reasons.append("gear_not_drive")
    reasons.extend(name for name, blocked in _BLOCKERS[4:] if blocked(cs))
    return tuple(reasons)


class CarPort:
    """One opendbc ``CarInterface`` (no I/O: frames in, frames out)."""

    def __init__(self, platform: str | ResolvedCar,
                 fingerprint: dict[int, dict[int, int]] | None = None,
                 disengage_accel_mps2: float = DEFAULT_DISENGAGE_ACCEL_MPS2) -> None:
        if not (math.isfinite(disengage_accel_mps2) and disengage_accel_mps2 <= 0.0):
            raise ValueError("disengage_accel_mps2 must be finite and <= 0 (a safe state "
                             f"never accelerates), got {disengage_accel_mps2!r}")
        self.car = resolve_car(platform, fingerprint)
        self.profile: CarProfile = self.car.profile
        self.behaviour = self.profile.behaviour()
        self.interface_class = interfaces[self.car.platform]
        self.car_params, self.params = self.car.car_params, self.car.params
        if self.car_params.dashcamOnly:
            raise ValueError(f"opendbc's port of {self.car.platform} is dashcam-only with this "
                             "fingerprint: it does not control the car")
        self.interface = self.interface_class(self.car_params)
        self.disengage_accel_mps2 = float(disengage_accel_mps2)
        self.extra_parsers: dict[int, CANParser] = {}
        by_bus: dict[int, list[tuple[str, int]]] = {}
        for name, hz, bus in self.profile.estimator_messages:
            by_bus.setdefault(bus, []).append((name, hz))
        for bus, messages in by_bus.items():
            self.extra_parsers[bus] = CANParser(self.profile.dbc, messages, bus)
        self.drivable_gears = tuple(self.interface_class.DRIVABLE_GEARS)
        self.car_state = structs.CarState.new_message()
        self.clamps = ClampCounters(steering=self.params.steering)
        self.last_sent: list[CanFrame] = []
        self.last_request: tuple[float, float] | None = None  # (steering command, accel)
        self.accel_sent_mps2 = 0.0  # the acceleration the last command frame asked for
        self.steering_sent = 0.0  # the steering command the last steering frame carried
        # this cycle's CarControl (steering command, accel), also while inactive (the
        # disengage path), whether its frames carried steering / acceleration, and
        # whether the port changed them (the clamp counters' rule)
        self.last_control: tuple[float, float] = (0.0, 0.0)
        self.last_carried: tuple[bool, bool] = (False, False)
        self.last_clamped: tuple[bool, bool] = (False, False)

    # ------------------------------------------------------------ receive
    def update(self, t_ns: int, frames: list[CanFrame]):
        """One CarInterface.update over the frames received since the last
        call (stamped ``t_ns``, opendbc's monotonic nanoseconds)."""
        packet = [(int(t_ns), [tuple(f) for f in frames])]
        self.car_state = self.interface.update(packet)
        for parser in self.extra_parsers.values():
            parser.update(packet)
        return self.car_state

    @property
    def car_state_valid(self) -> bool:
        return bool(self.car_state.canValid and not self.car_state.canTimeout)

    def blockers(self) -> tuple[str, ...]:
        return engagement_blockers(self.car_state, self.drivable_gears, self.params.pcm_cruise)

    def sensors(self) -> CarSensors:
        return self.behaviour.read_sensors(self.car_state, self.extra_parsers, self.params)

    def sensors_valid(self) -> bool:
        """CarState valid and the estimator's extra messages present and on time."""
        return self.car_state_valid and all(p.can_valid for p in self.extra_parsers.values())

    # --------------------------------------------------------------- send
    def make_car_control(self, traction_n: float, steering_rad: float, active: bool):
        """The CarControl the held commands ask for (inactive: the disengage path)."""
        cc = structs.CarControl.new_message()
        cc.enabled = active
        cc.latActive = active
        cc.longActive = active
        actuators = cc.actuators
        if active:
            actuators.accel = self.params.accel_request(traction_n)
            actuators.longControlState = structs.CarControl.Actuators.LongControlState.pid
            command = self.params.steering_command(steering_rad)
        else:
            actuators.accel = self.disengage_accel_mps2
            actuators.longControlState = structs.CarControl.Actuators.LongControlState.off
            command = 0.0
        if self.params.steering == ANGLE:
            actuators.steeringAngleDeg = command
        else:
            actuators.curvature = command
        return cc

    def apply(self, t_ns: int, car_control) -> list[CanFrame]:
        """CarInterface.apply of a ready CarControl (the frames as the port makes them)."""
        _, sends = self.interface.apply(car_control.as_reader(), int(t_ns))
        return [CanFrame(int(a), bytes(d), int(b)) for a, d, b in sends]

    def actuate(self, t_ns: int, traction_n: float, steering_rad: float,
                active: bool) -> list[CanFrame]:
        """Frames for this 10 ms cycle from the held commands; clamps counted."""
        if active and not (math.isfinite(traction_n) and math.isfinite(steering_rad)):
            raise ValueError(f"non-finite command T={traction_n!r} δ={steering_rad!r}")
        cc = self.make_car_control(traction_n, steering_rad, active)
        frames = self.apply(t_ns, cc)
        self.last_sent = frames
        readback: CommandReadback = self.behaviour.read_commands(frames, self.profile)
        if readback.accel_mps2 is not None:
            self.accel_sent_mps2 = readback.accel_mps2
        if readback.steering is not None:
            self.steering_sent = readback.steering
        steer_req = (cc.actuators.steeringAngleDeg if self.params.steering == ANGLE
                     else cc.actuators.curvature)
        self.last_control = (float(steer_req), float(cc.actuators.accel))
        self.last_carried = (readback.steering is not None, readback.accel_mps2 is not None)
        if active:
            self.last_request = self.last_control
            self.last_clamped = self._count_clamps(readback, *self.last_control)
        else:
            self.last_request = None
            self.last_clamped = (False, False)
        return frames

    def _count_clamps(self, readback: CommandReadback, steer_req: float, accel_req: float
                      ) -> tuple[bool, bool]:
        """Count this cycle's frames; whether the port changed (steering, accel)."""
        c = self.clamps
        clamped = [False, False]
        if readback.steering is not None:
            c.steering_frames += 1
            excess = abs(readback.steering - steer_req)
            if excess > 0.5 * readback.steering_lsb + 1e-12:
                c.steering_clamped += 1
                c.steering_max_excess = max(c.steering_max_excess, excess)
                clamped[0] = True
        if readback.accel_mps2 is not None:
            c.accel_frames += 1
            excess = abs(readback.accel_mps2 - accel_req)
            if excess > 0.5 * readback.accel_lsb + 1e-12:
                c.accel_clamped += 1
                c.accel_max_excess_mps2 = max(c.accel_max_excess_mps2, excess)
                clamped[1] = True
        return clamped[0], clamped[1]


def fingerprint_of(frames: Iterable[CanFrame]) -> dict[int, dict[int, int]]:
    """The fingerprint of a bus capture: per bus, address -> payload length
    (what openpilot collects in the first second to identify a car)."""
    prints: dict[int, dict[int, int]] = {}
    for frame in frames:
        prints.setdefault(frame.bus, {})[frame.address] = len(frame.data)
    return prints


__all__ = [
    "DT_CTRL_NS",
    "CanFrame",
    "CarPort",
    "CarPortParams",
    "CarPortUnavailable",
    "CarSensors",
    "ClampCounters",
    "CommandReadback",
    "ResolvedCar",
    "engagement_blockers",
    "fingerprint_of",
    "open_car_params",
    "resolve_car",
]

