"""The car side of the vehicle gateway: one opendbc car port on python-can buses.

:class:`CarSide` implements :class:`hil.vehicle.interface.CarSideInterface`. One
:meth:`CarSide.step` (every 10 ms, time passed in) does, in order:

1. drain every car bus without blocking; frames that cannot be the car's
   (error, remote, extended-ID or FD frames, a known ID with the wrong
   length) are dropped and counted per reason, the rest go to the port's
   ``CarInterface.update`` -> CarState: those received at or before the
   step's instant ``t_s``; a frame received after it (the gateway woke late)
   waits for the step of the next instant (:mod:`hil.common.arrivals`), so a
   late cycle reads the car as an on-time one would;
2. the pose estimator takes this cycle's sensor sample (``hil.vehicle.estimator``);
3. engagement: the car is engaged on a rising edge of ``engaged`` once no
   blocker remains, and disengaged at once by any blocker, a non-finite
   command or ``engaged`` falling; after a blocker it waits for a new rising
   edge (:mod:`hil.vehicle.interface`);
4. the port's ``apply()`` for the held commands (or its disengage path) ->
   the car's command frames, sent on their buses; clamps counted.

``buses`` maps opendbc bus numbers to python-can buses: the car bus and the
stock-ADAS bus behind the harness (``CarProfile.car_bus`` / ``adas_bus``);
the port reads both. Whether a bus may carry commands at all (test bus or
``--arm``) is the caller's rule (``hil.common.bus.is_test_bus``).
"""
from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

import can
from opendbc.can.dbc import DBC

from hil.common.arrivals import ArrivalQueue
from hil.common.ratelimit import RateLimitedLog
from hil.vehicle.carport import (
    DEFAULT_DISENGAGE_ACCEL_MPS2,
    DT_CTRL,
    CanFrame,
    CarPort,
    ResolvedCar,
)
from hil.vehicle.estimator import EstimatorParams, PoseEstimate, PoseEstimator
from hil.vehicle.interface import CarSideStatus

logger = logging.getLogger(__name__)


class CarCommandSample(NamedTuple):
    """One 10 ms cycle of the car side's commands (``car_commands.csv``): what
    it was given (the link's held T and δ), what it asked the port for
    (CarControl, in the port's units: acceleration [m/s²]; steering-wheel angle
    [deg] for an angle-steered car, curvature [1/m] for a curvature-steered
    one), what the port's frames carried (the last value sent, held between
    the frames; ``*_frame`` = 1 when this cycle sent one) and whether the port
    changed it (``*_clamped``: the rule of the clamp counters), and what was
    sent in the law's units (T = m·a, δ from the steering command)."""

    engaged: int  # the car side had the car engaged this cycle
    traction_held_n: float  # T given by the link [N]
    steering_held_rad: float  # δ given by the link [rad]
    accel_request_mps2: float  # CarControl accel (the disengage braking while off) [m/s²]
    accel_sent_mps2: float  # acceleration in the port's last frame [m/s²]
    accel_frame: int  # this cycle sent an acceleration frame
    accel_clamped: int  # ... and the port changed the request
    steering_request: float  # CarControl steering [deg of wheel, or 1/m]
    steering_sent: float  # steering in the port's last frame [deg of wheel, or 1/m]
    steering_frame: int
    steering_clamped: int
    traction_sent_n: float  # m · accel_sent [N]
    steering_sent_rad: float  # road-wheel angle of steering_sent [rad]


@dataclass(frozen=True)
class CarSideConfig:
    period_s: float = DT_CTRL  # cycle of the car port (opendbc's) [s]
    disengage_accel_mps2: float = DEFAULT_DISENGAGE_ACCEL_MPS2  # <= 0 [m/s²]
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)  # X, Y [m], ψ [rad] at the start
    estimator: EstimatorParams | None = None  # None: from the car port's figures
    log_interval_s: float = 1.0  # at most one warning per kind and interval [s]


class CarSide:
    """Car port + estimator + engagement on python-can buses."""

    def __init__(self, platform: str | ResolvedCar, buses: Mapping[int, can.BusABC],
                 config: CarSideConfig | None = None,
                 fingerprint: dict[int, dict[int, int]] | None = None) -> None:
        self.config = config or CarSideConfig()
        self.port = CarPort(platform, fingerprint, self.config.disengage_accel_mps2)
        self.platform = platform = self.port.car.platform
        profile = self.port.profile
        missing = {profile.car_bus, profile.adas_bus} - set(buses)
        if missing:
            raise ValueError(f"{platform}: no python-can bus for opendbc bus(es) {sorted(missing)} "
                             f"(car bus {profile.car_bus}, stock-ADAS bus {profile.adas_bus})")
        self.buses = dict(buses)
        self._sizes = {addr: msg.size for addr, msg in DBC(profile.dbc).addr_to_msg.items()}
        self.estimator = PoseEstimator(
            self.config.estimator or EstimatorParams.from_port(self.port.params),
            self.config.origin)
        self.active = False
        self._engaged_prev = False
        self._armed = False
        self.disengage_reason: str | None = None
        self.engagements = 0
        self.t_s = 0.0
        self.dropped: dict[str, int] = {}
        self.received = 0
        self.sent: dict[int, int] = {}
        self.send_errors = 0
        self.non_finite_commands = 0
        self._warn = RateLimitedLog(logger, self.config.log_interval_s)
        self._blockers: tuple[str, ...] = ()
        # cycles the link asked to engage and a blocker kept the car off, by
        # blocker: why a car did not engage, in the summary
        self.blocked_cycles: dict[str, int] = {}
        self._held = (0.0, 0.0)  # the commands of the last step, as the port got them
        # the valid frames of each car bus by receive time (the step's instant takes its own)
        self._arrivals = {id(bus): ArrivalQueue() for bus in self.buses.values()}

    def use_bus_time(self, bus_time: Any, lead_s: float) -> None:
        """Receive times from ``bus_time`` (bus stamp -> the gateway's clock), a
        stamp up to ``lead_s`` ahead believed (:class:`hil.common.arrivals.ArrivalQueue`)."""
        for queue in self._arrivals.values():
            queue.use(bus_time, lead_s)

    # ---------------------------------------------------------------- rx
    def _drop(self, reason: str, t_s: float, msg: can.Message) -> None:
        self.dropped[reason] = self.dropped.get(reason, 0) + 1
        self._warn.warning(f"drop-{reason}", t_s, "car side: dropped a %s frame (id 0x%X)",
                           reason, msg.arbitration_id)

    def _drain(self, t_s: float, now_s: float) -> list[CanFrame]:
        """The frames received at or before ``t_s`` (bus by bus, in arrival
        order); every bus drained up to ``now_s``."""
        frames: list[CanFrame] = []
        seen: set[int] = set()
        for number, bus in self.buses.items():
            if id(bus) in seen:
                continue
            seen.add(id(bus))
            arrivals = self._arrivals[id(bus)]
            while True:
                msg = bus.recv(timeout=0.0)
                if msg is None:
                    break
                if msg.is_error_frame:
                    self._drop("error", t_s, msg)
                elif msg.is_remote_frame:
                    self._drop("remote", t_s, msg)
                elif msg.is_extended_id:
                    self._drop("extended_id", t_s, msg)
                elif msg.is_fd:
                    self._drop("fd", t_s, msg)
                elif (size := self._sizes.get(msg.arbitration_id)) is not None and msg.dlc != size:
                    self._drop("dlc", t_s, msg)
                else:
                    self.received += 1
                    arrivals.add(CanFrame(msg.arbitration_id, bytes(msg.data), number),
                                 msg.timestamp, now_s)
            frames.extend(arrivals.due(t_s))
        return frames

    # -------------------------------------------------------------- step
    def step(self, t_s: float, held_traction_n: float, held_steering_rad: float,
             engaged: bool, now_s: float | None = None) -> list[can.Message]:
        """The cycle of instant ``t_s``, run at clock time ``now_s`` (later when
        the loop woke late; default ``t_s``)."""
        self.t_s = t_s
        t_ns = int(round(t_s * 1e9))
        self.port.update(t_ns, self._drain(t_s, t_s if now_s is None else now_s))
        sensors = self.port.sensors()
        traction = self.port.params.traction_force(self.port.accel_sent_mps2)
        self.estimator.step(t_s, *sensors, sensors_valid=self.port.sensors_valid(),
                            traction_n=traction)

        finite = math.isfinite(held_traction_n) and math.isfinite(held_steering_rad)
        if not finite:
            self.non_finite_commands += 1
            self._warn.warning("non-finite", t_s, "car side: non-finite command T=%r δ=%r "
                               "(disengaging)", held_traction_n, held_steering_rad)
        blockers = self.port.blockers()
        if not finite:
            blockers = (*blockers, "non_finite_command")
        self._blockers = blockers
        if engaged and not self._engaged_prev:
            self._armed = True
        if not engaged:
            self._armed = False
            if self.active:
                self._disengage(t_s, "link_disengaged")
        elif self.active and blockers:
            self._armed = False  # latched until the link side re-arms
            self._disengage(t_s, blockers[0])
        if not self.active and self._armed and blockers:
            for reason in blockers:
                self.blocked_cycles[reason] = self.blocked_cycles.get(reason, 0) + 1
        if not self.active and self._armed and not blockers:
            self.active = True
            self.engagements += 1
            logger.info("car side: engaged %s at t=%.3f s", self.platform, t_s)
        self._engaged_prev = engaged

        traction = held_traction_n if finite else 0.0
        steering = held_steering_rad if finite else 0.0
        self._held = (traction, steering)
        frames = self.port.actuate(t_ns, traction, steering, self.active)
        return self._send(t_s, frames)

    def command_sample(self) -> CarCommandSample:
        """This cycle's commands, given to sent (after :meth:`step`)."""
        port = self.port
        steer_request, accel_request = port.last_control
        carried, clamped = port.last_carried, port.last_clamped
        return CarCommandSample(
            int(self.active), self._held[0], self._held[1], accel_request,
            port.accel_sent_mps2, int(carried[1]), int(clamped[1]), steer_request,
            port.steering_sent, int(carried[0]), int(clamped[0]),
            port.params.traction_force(port.accel_sent_mps2),
            port.params.road_wheel_angle(port.steering_sent))

    def _disengage(self, t_s: float, reason: str) -> None:
        self.active = False
        self.disengage_reason = reason
        # the link's own end logs why it stopped applying commands (INFO for the
        # controller's planned stop, WARNING for a fault); the car's blockers are ours
        log = logger.info if reason == "link_disengaged" else logger.warning
        log("car side: disengaged %s at t=%.3f s: %s", self.platform, t_s, reason)

    def _send(self, t_s: float, frames: list[CanFrame]) -> list[can.Message]:
        out = []
        for frame in frames:
            bus = self.buses.get(frame.bus)
            if bus is None:
                self.dropped["no_bus"] = self.dropped.get("no_bus", 0) + 1
                continue
            msg = can.Message(arbitration_id=frame.address, data=frame.data,
                              is_extended_id=False, timestamp=t_s)
            try:
                bus.send(msg)
            except can.CanError as exc:
                self.send_errors += 1
                self._warn.warning("send", t_s, "car side: send of 0x%X failed: %s",
                                   frame.address, exc)
                continue
            self.sent[frame.address] = self.sent.get(frame.address, 0) + 1
            out.append(msg)
        return out

    # ------------------------------------------------------------ queries
    def estimate(self) -> PoseEstimate:
        return self.estimator.estimate()

    def set_external_pose(self, t_s: float, x_m: float, y_m: float,
                          psi_rad: float | None = None) -> None:
        self.estimator.set_external_pose(t_s, x_m, y_m, psi_rad)

    def pose_fix(self, t_s: float, x_m: float, y_m: float, psi_rad: float,
                 sigma_position_m: float, sigma_heading_rad: float) -> bool:
        """A GNSS/INS fix of the car's pose with its 1σ errors, fused by the pose
        estimator (``PoseEstimator.fuse_pose_fix``); False: refused (counted)."""
        return self.estimator.fuse_pose_fix(t_s, x_m, y_m, psi_rad, sigma_position_m,
                                            sigma_heading_rad)

    def status(self) -> CarSideStatus:
        return CarSideStatus(self.t_s, self.active, self.port.car_state_valid, self._blockers,
                             self.disengage_reason, self.engagements, self.port.clamps.as_dict())

    def summary(self) -> dict[str, Any]:
        return {
            "node": "car_side", "car": self.platform,
            "engaged": self.active, "engagements": self.engagements,
            "disengage_reason": self.disengage_reason,
            "blocked_cycles": dict(sorted(self.blocked_cycles.items())),
            "frames_received": self.received,
            # received after the instant of the (late) cycle that drained them, taken
            # by the next one; stamps not believed (another time base)
            "frames_held_back": sum(q.held_back for q in self._arrivals.values()),
            "rx_time_clamped": sum(q.clamped for q in self._arrivals.values()),
            "frames_sent_by_id": {f"0x{a:03X}": n for a, n in sorted(self.sent.items())},
            "frames_dropped": dict(self.dropped), "send_errors": self.send_errors,
            "non_finite_commands": self.non_finite_commands,
            "pose_fixes": dict(self.estimator.fixes),
            "clamps": self.port.clamps.as_dict(),
            # the port's figures (what converts car_commands.csv's units)
            "port_params": dataclasses.asdict(self.port.params),
        }
