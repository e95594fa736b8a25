"""A car that speaks its own CAN: the car's motion behind emulated ECUs.

:class:`CarEmulator` is the pure core (frames in, frames out, time passed
in); :class:`CarEmulatorNode` is its thin shell on python-can buses (one
bus per opendbc bus number, passed in). One :meth:`CarEmulator.step` is one
10 ms cycle, in this order:

1. command supervision: every monitored command message of the car port
   (``hil.vehicle.cars.CommandSpec``) must keep arriving; a gap longer than its
   timeout while the ECU is in control latches that ECU's fault;
2. the frames due at ``t`` (each at its own cycle time) are packed with
   opendbc's ``CANPacker`` from the state at ``t`` — counters and checksums
   as the car's DBC defines them — including the ECUs' status (a fault shows
   in the frames the port's CarState reads, as a real EPS/ACC reports it);
3. the ECUs turn the accepted commands into T and δ (see the car's module:
   ``hil.vehicle.tesla`` / ``hil.vehicle.ford``), held over the cycle, and the
   car's motion advances (``hil.vehicle.car_model.advance``, 1 ms steps).

Frames received between two steps are checked as they come
(:meth:`CarEmulator.receive`): length, checksum and counter where the DBC has
them, then the ECU's own range checks; a bad frame is rejected (counted) and
latches the ECU's fault.

Motion (``hil.vehicle.car_model``): opendbc's linear single-track model with
the car port's mass, CG position (centerToFront), yaw inertia and axle
cornering stiffnesses (opendbc's scaled estimates), without a tyre speed
floor, integrated exactly over each step so that it stays regular down to
standstill (its steady-state yaw rate is opendbc's ``VehicleModel``'s at every
speed); rolling resistance and drag from Table 1 (docs/vehicle.md, "Low
speed"). Standstill: the emulated car stands still until the drive force
exceeds the rolling resistance f·m·g, and a step that ends with u <= 0 stops
it (u = v = r = 0, no reverse gear is modelled): a braked car on its wheels
neither rolls back nor creeps. The frames report the EPS angle itself.

Ground truth (state, applied T and δ) is kept for the indices.
"""
from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple

from hil.vehicle import car_model
from hil.vehicle.car_model import CarModelParams
from hil.vehicle.carport import DT_CTRL, CanFrame, ResolvedCar, resolve_car
from hil.vehicle.dbcview import CounterCheck, FrameView

if TYPE_CHECKING:
    from hil.vehicle.cars import CarProfile, CommandSpec

logger = logging.getLogger(__name__)

FRAME_EPS_S = 1e-9  # tolerance of the frame schedule on a float clock [s]


@dataclass
class DriverInputs:
    """What the emulated driver does (tests change it with ``set_driver``)."""

    cruise_engaged: bool = True  # the driver switched the car's cruise on (pcm cruise)
    brake_pressed: bool = False  # pressing brakes at ``brake_decel_mps2`` and cancels cruise
    door_open: bool = False
    seatbelt_latched: bool = True
    in_drive: bool = True
    stock_lane_keeping: bool = False  # Tesla Autosteer / Ford lane centering left on
    brake_decel_mps2: float = 1.5  # deceleration of a driver brake application [m/s²]


@dataclass(frozen=True)
class EmulatorConfig:
    step_s: float = DT_CTRL  # cycle of the emulated car (opendbc's; frames at multiples) [s]
    plant_dt_s: float = 0.001  # RK4 step [s]
    # below this speed the car reports standstill [m/s]
    standstill_speed_mps: float = 0.01

    def __post_init__(self) -> None:
        ratio = self.step_s / self.plant_dt_s
        if not (self.step_s > 0 and self.plant_dt_s > 0) or abs(ratio - round(ratio)) > 1e-9:
            raise ValueError("plant_dt_s must divide step_s into whole steps")


class Motion(NamedTuple):
    """The state at a sample and what the car's sensors derive from it."""

    t_s: float
    x_m: float
    y_m: float
    psi_rad: float
    u_mps: float
    v_mps: float
    r_radps: float
    u_dot_mps2: float  # u̇ [m/s²]
    lateral_accel_mps2: float  # a_y = v̇ + u r, at the CG, left + [m/s²]
    longitudinal_accel_mps2: float  # a_x = u̇ − v r [m/s²]
    steering_rad: float  # δ applied [rad]
    traction_n: float  # T applied [N]


class VehicleTruth(NamedTuple):
    t_s: float
    x_m: float
    y_m: float
    psi_rad: float
    u_mps: float
    v_mps: float
    r_radps: float
    traction_n: float  # T applied over [t, t + step) [N]
    steering_rad: float  # δ applied over [t, t + step) [rad]


# ------------------------------------------------------------- shared parts
class FaultLatch:
    """An ECU fault: the first reason is kept until :meth:`clear`."""

    def __init__(self) -> None:
        self.reason: str | None = None
        self.last_reason: str | None = None  # kept after clear()
        self.since_s: float | None = None
        self.count = 0

    @property
    def active(self) -> bool:
        return self.reason is not None

    def set(self, t_s: float, reason: str) -> None:
        if self.reason is None:
            self.reason, self.since_s = reason, t_s
            self.last_reason = reason
            self.count += 1
            logger.info("emulated ECU fault at t=%.3f s: %s", t_s, reason)

    def clear(self) -> None:
        self.reason = self.since_s = None


class CommandMonitor:
    """Receive checks of one command message: length, checksum, counter (where
    the DBC defines them) and the gap since the last good frame."""

    def __init__(self, spec: CommandSpec, view: FrameView) -> None:
        self.spec = spec
        self.view = view
        self.counter = CounterCheck(view.counter_modulo) if view.counter_sig is not None else None
        self.last_good_s: float | None = None
        self.good = 0

    def check(self, t_s: float, data: bytes) -> str | None:
        """None when the frame is good, else the rejection reason."""
        if len(data) != self.view.size:
            return "dlc"
        if self.view.checksum_ok(data) is False:
            counter = self.view.counter(data)
            if self.counter is not None and counter is not None:
                self.counter.check(counter)  # keep following the sequence
            return "checksum"
        counter = self.view.counter(data)
        if self.counter is not None and counter is not None and not self.counter.check(counter):
            return "counter"
        self.last_good_s = t_s
        self.good += 1
        return None

    def gap_exceeded(self, t_s: float) -> bool:
        if self.last_good_s is None:
            return False
        return t_s - self.last_good_s > self.spec.timeout_s + FRAME_EPS_S


class FrameSchedule:
    """Periodic frames, each at its own cycle time, from t = 0."""

    def __init__(self, table: Iterable[tuple[str, int, float]]) -> None:
        self.table = [(name, bus, period) for name, bus, period in table]
        self.next_due = [0.0] * len(self.table)

    def due(self, t_s: float) -> list[tuple[str, int]]:
        out = []
        for i, (name, bus, period) in enumerate(self.table):
            if t_s + FRAME_EPS_S >= self.next_due[i]:
                out.append((name, bus))
                # next instant on the period grid after t (no bursts after a stall)
                self.next_due[i] = (math.floor((t_s + FRAME_EPS_S) / period) + 1) * period
        return out


EPS_RECOVERY_S = 0.1  # inactive steering requests that release an EPS fault [s]


class EmulatedCarBase:
    """What the emulated cars share: rejected-frame counts, the EPS and ACC
    fault latches, the driver's cruise switch and the EPS release rule. A car
    (``hil.vehicle.tesla.EmulatedCar``, ``hil.vehicle.ford.EmulatedCar``) adds its
    frames, checks and actuators."""

    def __init__(self, profile: CarProfile, port: Any, driver: DriverInputs,
                 config: EmulatorConfig) -> None:
        self.profile, self.port, self.driver, self.config = profile, port, driver, config
        self.car_bus = profile.car_bus
        self.rejected: dict[str, int] = {}
        self.eps_fault = FaultLatch()
        self.eps_active = False
        self._inactive_since: float | None = None
        self.acc_fault = FaultLatch()
        self.following = False  # valid acceleration requests are being followed
        self.accel_applied = 0.0  # [m/s²]
        self.cruise_on = driver.cruise_engaged
        self._driver_cruise_prev = driver.cruise_engaged

    def reject(self, reason: str) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1

    def fail_eps(self, t_s: float, reason: str) -> None:
        self.eps_fault.set(t_s, reason)
        self.eps_active = False
        self._inactive_since = None

    def fail_acc(self, t_s: float, reason: str) -> None:
        self.acc_fault.set(t_s, reason)
        self.following = False

    def inactive_steering_request(self, t_s: float) -> bool:
        """An inactive steering request: the EPS leaves control; a fault is
        released after EPS_RECOVERY_S of them. True when it was released now."""
        self.eps_active = False
        if not self.eps_fault.active:
            return False
        if self._inactive_since is None:
            self._inactive_since = t_s
        elif t_s - self._inactive_since >= EPS_RECOVERY_S - FRAME_EPS_S:
            self.eps_fault.clear()
            self._inactive_since = None
            return True
        return False

    def active_steering_request(self) -> None:
        self._inactive_since = None

    def supervise_driver(self) -> None:
        """The driver's cruise switch: the brake pedal cancels the cruise; the
        driver switching it on again also clears an ACC fault."""
        driver = self.driver
        if driver.brake_pressed and self.cruise_on:
            self.cruise_on = False
            driver.cruise_engaged = False
        if driver.cruise_engaged and not self._driver_cruise_prev:
            self.cruise_on = True
            self.acc_fault.clear()
        if not driver.cruise_engaged:
            self.cruise_on = False
        self._driver_cruise_prev = driver.cruise_engaged

    def supervise_commands(self, t_s: float, steering: tuple[CommandMonitor, ...],
                           acceleration: CommandMonitor) -> None:
        """Receive timeouts: the EPS of its command messages while in control,
        the ACC of its message while following."""
        if self.eps_active:
            for monitor in steering:
                if monitor.gap_exceeded(t_s):
                    self.reject(f"{monitor.view.name}_timeout")
                    self.fail_eps(t_s, f"{monitor.view.name} timeout")
                    break
        if self.following and acceleration.gap_exceeded(t_s):
            self.reject(f"{acceleration.view.name}_timeout")
            self.fail_acc(t_s, f"{acceleration.view.name} timeout")

    def follow_acceleration(self, target_mps2: float, down_mps2: float = -math.inf,
                            up_mps2: float = math.inf) -> float:
        """The ACC's applied acceleration this cycle: the target within the
        given steps while the cruise is on and following, else 0 (coasting)."""
        if self.cruise_on and self.following and not self.acc_fault.active:
            self.accel_applied = rate_limited(target_mps2, self.accel_applied, down_mps2, up_mps2)
        else:
            self.accel_applied = 0.0  # no propulsion, no ACC braking
        return self.accel_applied

    def status_of(self, eps: dict[str, Any]) -> dict[str, Any]:
        return {
            "eps": {**eps, "fault": self.eps_fault.reason, "faults": self.eps_fault.count,
                    "last_fault": self.eps_fault.last_reason},
            "acc": {"cruise_on": self.cruise_on, "following": self.following,
                    "fault": self.acc_fault.reason, "faults": self.acc_fault.count,
                    "last_fault": self.acc_fault.last_reason,
                    "accel_applied_mps2": self.accel_applied},
            "rejected": dict(self.rejected),
        }


def rate_limited(target: float, current: float, down: float, up: float) -> float:
    """``current`` moved towards ``target`` by at most ``down`` (<= 0) .. ``up``."""
    return min(max(target, current + down), current + up)


# --------------------------------------------------------------- the core
class CarEmulator:
    """The car's motion (``hil.vehicle.car_model``) + its emulated ECUs (pure:
    no can, no clock). ``params``: the car's true figures (default: the car
    port's; a robustness study passes perturbed ones the law does not know)."""

    def __init__(self, platform: str | ResolvedCar, initial_state: Iterable[float],
                 params: CarModelParams | None = None, config: EmulatorConfig | None = None,
                 driver: DriverInputs | None = None,
                 fingerprint: dict[int, dict[int, int]] | None = None) -> None:
        car = resolve_car(platform, fingerprint)  # a resolved car is shared as it is
        self.profile: CarProfile = car.profile
        self.config = config or EmulatorConfig()
        self.port_params = car.params
        self.params = params or CarModelParams.from_port(self.port_params)
        self._coefficients = car_model.coefficients(self.params)
        state = tuple(float(s) for s in initial_state)
        if len(state) != 6 or not all(math.isfinite(s) for s in state):
            raise ValueError(f"initial_state must be 6 finite numbers, got {state!r}")
        self.state = state
        self.standing = state[3] <= 0.0  # held by the brakes until driven off
        # drive force that overcomes the rolling resistance f·m·g [N]
        p = self.params
        self._breakaway_n = p.rolling_friction * p.mass_kg * p.gravity_mps2
        self.driver = driver or DriverInputs()
        self.car = self.profile.behaviour().EmulatedCar(self.profile, self.port_params,
                                                        self.driver, self.config)
        self.t_s: float | None = None
        self.applied = (0.0, 0.0)  # (T, δ) of the last step
        self.truth: VehicleTruth | None = None
        self.received = 0
        self.sent = 0

    def set_driver(self, **changes: Any) -> None:
        for key, value in changes.items():
            if not hasattr(self.driver, key):
                raise AttributeError(f"DriverInputs has no field {key!r}")
            setattr(self.driver, key, value)

    def receive(self, t_s: float, frame: CanFrame) -> None:
        """One frame from the car port at ``t_s``. The ECUs' receive timers run
        first: a frame that comes after its message's timeout faults the ECU
        even if it would restart the timer."""
        self.received += 1
        self.car.supervise(t_s, self.state)
        self.car.receive(t_s, frame)

    def motion(self, t_s: float, traction_n: float, steering_rad: float) -> Motion:
        x, y, psi, u, v, r = self.state
        if self.standing:  # held by the brakes: no acceleration
            return Motion(t_s, x, y, psi, u, v, r, 0.0, 0.0, 0.0, steering_rad, traction_n)
        d = car_model.derivative(self.state, traction_n, steering_rad, self._coefficients)
        return Motion(t_s, x, y, psi, u, v, r, d[3], d[4] + u * r, d[3] - v * r,
                      steering_rad, traction_n)

    def step(self, t_s: float) -> list[CanFrame]:
        """One cycle at ``t_s``: supervise, send the frames due (state at
        ``t_s``), then advance the model to ``t_s + step_s``."""
        if self.t_s is not None and t_s < self.t_s - FRAME_EPS_S:
            raise ValueError(f"time went backwards: {t_s} after {self.t_s}")
        self.t_s = t_s
        car = self.car
        car.supervise(t_s, self.state)
        traction, steering = car.actuation(t_s, self.state, self.config.step_s)
        if self.driver.brake_pressed and self.state[3] > self.config.standstill_speed_mps:
            traction = -self.params.mass_kg * self.driver.brake_decel_mps2
        self.applied = (traction, steering)
        motion = self.motion(t_s, traction, steering)
        frames = car.frames(t_s, motion)
        self.sent += len(frames)
        self.truth = VehicleTruth(t_s, *self.state, traction, steering)
        if self.standing and traction > self._breakaway_n:
            self.standing = False
        if not self.standing:
            substeps = round(self.config.step_s / self.config.plant_dt_s)
            state = car_model.advance(self.state, traction, steering,
                                      self.config.plant_dt_s, substeps, self._coefficients)
            if state[3] <= 0.0:  # no reverse: the car stops, it does not roll back
                state = (state[0], state[1], state[2], 0.0, 0.0, 0.0)
                self.standing = True
            x, y, psi, u, v, r = (float(s) for s in state)
            self.state = (x, y, psi, u, v, r)
        return frames

    def status(self) -> dict[str, Any]:
        return {"node": "car_emulator", "car": self.profile.platform,
                "frames_received": self.received, "frames_sent": self.sent,
                **self.car.status()}


class CarEmulatorNode:
    """:class:`CarEmulator` on python-can buses, stepped on a time passed in.

    ``buses`` maps opendbc bus numbers to open python-can buses (the car bus
    and the stock-ADAS bus; one bus may serve several numbers)."""

    def __init__(self, emulator: CarEmulator, buses: Mapping[int, Any]) -> None:
        import can  # the shell only; the core stays free of I/O

        self._can = can
        self.emulator = emulator
        self.buses = dict(buses)
        missing = {bus for _, bus, _ in emulator.car.schedule.table} - set(self.buses)
        if missing:
            raise ValueError(f"no python-can bus given for opendbc bus(es) {sorted(missing)}")
        self._bus_numbers: dict[int, list[int]] = {}
        for number, bus in self.buses.items():
            self._bus_numbers.setdefault(id(bus), []).append(number)
        self.ignored: dict[str, int] = {}

    def _drain(self, t_s: float) -> None:
        seen: set[int] = set()
        for bus in self.buses.values():
            if id(bus) in seen:
                continue
            seen.add(id(bus))
            numbers = self._bus_numbers[id(bus)]
            while True:
                msg = bus.recv(timeout=0.0)
                if msg is None:
                    break
                if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id or msg.is_fd:
                    kind = ("error" if msg.is_error_frame else "remote" if msg.is_remote_frame
                            else "extended" if msg.is_extended_id else "fd")
                    self.ignored[kind] = self.ignored.get(kind, 0) + 1
                    continue
                # a bus serving several opendbc numbers delivers to the first (car) one
                self.emulator.receive(t_s, CanFrame(msg.arbitration_id, bytes(msg.data),
                                                    numbers[0]))

    def step(self, t_s: float) -> list[Any]:
        self._drain(t_s)
        sent = []
        for frame in self.emulator.step(t_s):
            msg = self._can.Message(arbitration_id=frame.address, data=frame.data,
                                    is_extended_id=False, timestamp=t_s)
            self.buses[frame.bus].send(msg)
            sent.append(msg)
        return sent

    def status(self) -> dict[str, Any]:
        return {**self.emulator.status(), "ignored_frames": dict(self.ignored)}


def run_realtime(node: CarEmulatorNode, clock: Any, should_stop: Callable[[], bool],
                 duration_s: float | None = None, tuning: Any = None,
                 on_step: Callable[[float], None] | None = None,
                 on_ready: Callable[[], None] | None = None) -> dict[str, Any]:
    """The car emulator's process loop: :meth:`CarEmulatorNode.step` every
    cycle (then ``on_step(now)``, e.g. the truth record) in the one deadline
    loop (:func:`hil.common.nodeloop.run_periodic`)."""
    from hil.common.nodeloop import run_periodic

    def step(now_s: float) -> None:
        node.step(now_s)
        if on_step is not None:
            on_step(now_s)

    return run_periodic(step, clock, node.emulator.config.step_s, should_stop,
                        duration_s=duration_s, tuning=tuning, on_ready=on_ready)


__all__ = ["CarEmulator", "CarEmulatorNode", "CommandMonitor", "DriverInputs",
           "EmulatedCarBase", "EmulatorConfig", "FaultLatch", "FrameSchedule", "Motion",
           "VehicleTruth", "rate_limited", "run_realtime"]

