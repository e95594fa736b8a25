"""The plant emulator node: model (5) in (simulated) real time on a CAN bus.

One :meth:`PlantNode.tick` is one integration step (1 kHz by default) and
does that step's non-blocking work, in this order:

1. drain the bus (``recv(timeout=0)``): every frame is checked through the
   codec (ID, DLC, CRC, range, NaN, error/remote/FD/extended frames), then
   its alive counter (repeated or skipped counters are rejected: E2E);
   rejections are counted per reason and logged rate-limited; valid
   commands update the zero-order hold of their channel, heartbeats feed
   the :class:`~plant_emulator.safety.HeartbeatSupervisor`;
2. heartbeat supervision (lost after 3 missed periods, or never arrived)
   -> the latched safe state (see ``plant_emulator/safety.py``);
3. on a state-sample instant (every ``state_period_s``, the DBC cycle time
   of PlantPose/PlantMotion): send PlantPose and PlantMotion of the current
   state with the same alive counter; every ``status_period_s`` PlantStatus;
4. one RK4 step of model (5) with the held inputs.

The same node runs in its own process on a :class:`MonotonicClock`
(:func:`run_realtime`: absolute deadlines, lag counted) or interleaved
with the controller on one :class:`SimulatedClock` (``hil run`` on the
``virtual`` bus). A command received during step k is applied from step
k+1 on: the emulated transport delay is one integration step (1 ms) plus
whatever the bus adds.

Standstill hold: while the plant is not commanded (waiting for the first
armed heartbeat, re-arming, or in the safe state), friction and brakes stop
the vehicle, they do not reverse it: when a step would make u negative, the
vehicle stays where it was with u = v = r = 0 (model (5) on its own would roll
backwards under the rolling-resistance term). While commanded, model (5) runs as printed, exactly
as in the offline simulator (u may become negative there too).
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import can
import numpy as np

from hil_common.codec import (Codec, ControllerHeartbeat, CounterMonitor, FrameError,
                              PlantMotion, PlantPose, PlantStatus, SteeringCommand,
                              TractionCommand)
from hil_common.looptiming import LoopTimer
from hil_common.ratelimit import RateLimitedLog
from plant_emulator.model import VehicleParams, rk4_advance
from plant_emulator.safety import (ARMING, SAFE, HeartbeatSupervisor, SafeStateParams,
                                   safe_steering_rad, safe_traction_n)

logger = logging.getLogger(__name__)

SATURATE_U16 = 65535


@dataclass(frozen=True)
class PlantConfig:
    step_s: float = 0.001  # RK4 integration step (1 kHz) [s]
    state_period_s: float = 0.01  # PlantPose/PlantMotion cycle (DBC GenMsgCycleTime) [s]
    status_period_s: float = 0.1  # PlantStatus cycle (DBC) [s]
    heartbeat_period_s: float = 0.1  # expected ControllerHeartbeat cycle (DBC) [s]
    heartbeat_missed_periods: int = 3  # heartbeat lost after this many missed periods [-]
    never_armed_timeout_s: float | None = None  # None: = the heartbeat timeout [s]
    traction_limit_n: float = 20000.0  # |T| the actuator accepts, beyond: rejected "range" [N]
    steering_limit_rad: float = 1.0  # |δ| the actuator accepts [rad]
    safe: SafeStateParams = field(default_factory=SafeStateParams)
    # while NOT commanded (waiting for the controller, or in the safe state) the
    # vehicle is held at standstill: u < 0 after a step -> u = v = r = 0 (brakes
    # stop it, they do not reverse it; model (5) alone would roll backwards under
    # the rolling-resistance term). While commanded, model (5) runs as printed,
    # as in the offline simulator.
    standstill_hold: bool = True
    log_interval_s: float = 1.0  # at most one warning per kind and interval [s]

    def __post_init__(self) -> None:
        if not (self.step_s > 0 and math.isfinite(self.step_s)):
            raise ValueError(f"step_s must be > 0, got {self.step_s!r}")
        for name in ("state_period_s", "status_period_s"):
            ratio = getattr(self, name) / self.step_s
            if ratio < 1 or abs(ratio - round(ratio)) > 1e-6:
                raise ValueError(f"{name} must be a whole multiple of step_s ({self.step_s} s)")

    @classmethod
    def from_codec(cls, codec: Codec, **overrides: Any) -> "PlantConfig":
        """Cycle times from the DBC (the single source), ``overrides`` win."""
        values: dict[str, Any] = {
            "state_period_s": codec.cycle_time_s("PlantPose"),
            "status_period_s": codec.cycle_time_s("PlantStatus"),
            "heartbeat_period_s": codec.cycle_time_s("ControllerHeartbeat"),
        }
        values.update(overrides)
        return cls(**values)

    @property
    def heartbeat_timeout_s(self) -> float:
        return self.heartbeat_period_s * self.heartbeat_missed_periods


class PlantNode:
    """Model (5) + ZOH of the commands + checks + heartbeat supervision."""

    def __init__(self, bus: can.BusABC, codec: Codec, initial_state: Any,
                 params: VehicleParams | None = None, config: PlantConfig | None = None,
                 start_s: float = 0.0, record_applied: bool = True) -> None:
        self.bus = bus
        self.codec = codec
        self.params = params or VehicleParams()
        self.config = config or PlantConfig.from_codec(codec)
        state = np.asarray(initial_state, dtype=float)
        if state.shape != (6,) or not np.all(np.isfinite(state)):
            raise ValueError(f"initial_state must be 6 finite numbers, got {initial_state!r}")
        self.state: tuple[float, ...] = tuple(float(value) for value in state)  # x, y, ψ, u, v, r
        # warm-up: the integrator may be JIT-compiled on first use (seconds); never
        # inside the deadline loop
        rk4_advance(self.state, 0.0, 0.0, 1e-3, 1, self.params)
        self.start_s = start_s
        self.step_index = 0
        self._steps_per_state = round(self.config.state_period_s / self.config.step_s)
        self._steps_per_status = round(self.config.status_period_s / self.config.step_s)
        self.supervisor = HeartbeatSupervisor(
            start_s, self.config.heartbeat_period_s, self.config.heartbeat_missed_periods,
            self.config.never_armed_timeout_s)
        self.counters = CounterMonitor()
        # last valid command of each channel (ZOH); None = nothing fresh held (at the
        # start, and cleared on entering the safe state or the re-arm handshake)
        self.held_traction_n: float | None = None
        self.held_steering_rad: float | None = None
        self.applied_traction_n = 0.0  # T actually applied in the last step
        self.applied_steering_rad = 0.0
        self.id_traction = codec.frame_id("TractionCommand")
        self.id_steering = codec.frame_id("SteeringCommand")
        self.id_heartbeat = codec.frame_id("ControllerHeartbeat")
        self.id_pose = codec.frame_id("PlantPose")
        self.id_motion = codec.frame_id("PlantMotion")
        self.id_status = codec.frame_id("PlantStatus")
        self.sample_counter = 0  # alive counter of the state sample
        self.status_counter = 0
        self.sent: dict[int, int] = {}
        self.received: dict[int, int] = {}
        self.rejected: dict[str, int] = {}
        self.rejected_total = 0
        self.ignored_commands = 0  # valid commands while not active (waiting/safe)
        self.heartbeat_skips = 0  # heartbeats accepted with a skipped counter
        self.send_errors = 0
        self.state_encode_errors = 0
        self.state_saturations = 0  # state samples sent saturated to the DBC range
        self.overruns = 0  # set by the real-time shell
        self.applied_commands: list[tuple[float, str, float]] = []  # (t, channel, value)
        self.record_applied = record_applied
        self._rlog = RateLimitedLog(logger, self.config.log_interval_s)

    # ------------------------------------------------------------ time
    @property
    def time_s(self) -> float:
        """Plant (simulated) time of the state about to be integrated [s]."""
        return self.start_s + self.step_index * self.config.step_s

    # ------------------------------------------------------------- rx
    def _reject(self, reason: str, msg: can.Message, now_s: float, detail: str = "") -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
        self.rejected_total += 1
        self._rlog.warning("reject:" + reason, now_s,
                           "plant rejected frame id=0x%03X dlc=%d (%s)%s; %d rejected so far",
                           msg.arbitration_id, msg.dlc, reason, (": " + detail) if detail else "",
                           self.rejected_total)

    def handle(self, msg: can.Message, now_s: float) -> None:
        """Check one received frame and act on it."""
        self.received[msg.arbitration_id] = self.received.get(msg.arbitration_id, 0) + 1
        try:
            frame = self.codec.decode(msg)
        except FrameError as exc:
            self._reject(exc.reason, msg, now_s, str(exc))
            return
        if isinstance(frame, (TractionCommand, SteeringCommand)):
            self._handle_command(frame, msg, now_s)
        elif isinstance(frame, ControllerHeartbeat):
            verdict = self.counters.check(msg.arbitration_id, frame.counter)
            if verdict == "repeated":
                self._reject("counter_repeated", msg, now_s)
                return
            if verdict == "skipped":
                self.heartbeat_skips += 1
            self._on_transition(now_s, self.supervisor.on_heartbeat(now_s, frame.mode,
                                                                    frame.armed))
        else:  # a valid frame this node does not consume (e.g. another plant's state)
            self._reject("unexpected_id", msg, now_s, type(frame).__name__)

    def _handle_command(self, frame: Any, msg: can.Message, now_s: float) -> None:
        verdict = self.counters.check(msg.arbitration_id, frame.counter)
        if verdict in ("repeated", "skipped"):
            self._reject("counter_" + verdict, msg, now_s)
            return
        if isinstance(frame, TractionCommand):
            channel, value, limit = "traction", frame.traction_n, self.config.traction_limit_n
        else:
            channel, value, limit = "steering", frame.steering_rad, self.config.steering_limit_rad
        if not math.isfinite(value):
            self._reject("nan", msg, now_s)
            return
        if abs(value) > limit:
            self._reject("range", msg, now_s, f"{channel}={value} beyond ±{limit}")
            return
        if not self.supervisor.accepts_commands:
            self.ignored_commands += 1
            self._rlog.warning("ignored", now_s, "plant ignores %s command: supervision state %s "
                               "(fault %s)", channel, self.supervisor.state, self.supervisor.fault)
            return
        if channel == "traction":
            self.held_traction_n = value
        else:
            self.held_steering_rad = value
        if self.record_applied:
            self.applied_commands.append((now_s, channel, value))
        self._on_transition(now_s, self.supervisor.on_command(now_s, channel))

    def _on_transition(self, now_s: float, entered: str | None) -> None:
        """Entering the safe state or the re-arm handshake clears the held
        commands (nothing from before is ever re-applied); the handshake also
        forgets the command counters, so a restarted controller's first frames
        (counter 0) are accepted."""
        if entered in (SAFE, ARMING):
            self.held_traction_n = None
            self.held_steering_rad = None
        if entered == ARMING:
            self.counters.reset(self.id_traction)
            self.counters.reset(self.id_steering)
        if entered is not None:
            self._log_transition(now_s)

    def poll(self, now_s: float) -> int:
        """Drain every frame already received (non-blocking); returns the count."""
        count = 0
        while True:
            try:
                msg = self.bus.recv(timeout=0.0)
            except can.CanError as exc:
                self._rlog.warning("recv", now_s, "plant bus receive failed: %s", exc)
                return count
            if msg is None:
                return count
            self.handle(msg, now_s)
            count += 1

    # ------------------------------------------------------------- tx
    def _send(self, msg: can.Message, now_s: float) -> bool:
        msg.timestamp = now_s
        try:
            self.bus.send(msg, timeout=0.005)
        except can.CanError as exc:
            self.send_errors += 1
            self._rlog.warning("send", now_s, "plant send of 0x%03X failed: %s (%d errors)",
                               msg.arbitration_id, exc, self.send_errors)
            return False
        self.sent[msg.arbitration_id] = self.sent.get(msg.arbitration_id, 0) + 1
        return True

    def _send_state(self, now_s: float) -> None:
        x, y, psi, u, v, r = self.state
        counter = self.sample_counter
        pose = PlantPose(x_m=x, y_m=y, counter=counter)
        motion = PlantMotion(psi_rad=psi, u_mps=u, v_mps=v, r_radps=r, counter=counter)
        # a sensor saturates at its range: clamp to the DBC range, count it
        pose_sat, motion_sat = self.codec.saturate(pose), self.codec.saturate(motion)
        if pose_sat is not pose or motion_sat is not motion:
            self.state_saturations += 1
            self._rlog.warning("state_saturated", now_s, "plant state beyond the DBC range, "
                               "sent saturated: %s %s", pose_sat, motion_sat)
        try:
            pose = self.codec.encode(pose_sat)
            motion = self.codec.encode(motion_sat)
        except FrameError as exc:
            self.state_encode_errors += 1
            self._rlog.warning("state_encode", now_s, "plant state not encodable (%s): %s; "
                               "state frames not sent", exc.reason, exc)
        else:
            self._send(pose, now_s)
            self._send(motion, now_s)
        self.sample_counter = (counter + 1) % 16

    def _send_status(self, now_s: float) -> None:
        fault = self.supervisor.fault
        msg = self.codec.encode(PlantStatus(
            safe_state=self.supervisor.safe_state, fault=fault,
            rejected_frames=min(self.rejected_total, SATURATE_U16),
            overruns=min(self.overruns, SATURATE_U16), counter=self.status_counter))
        self.status_counter = (self.status_counter + 1) % 16
        self._send(msg, now_s)

    # ------------------------------------------------------------ step
    def _inputs(self) -> tuple[float, float]:
        sup = self.supervisor
        if sup.commands_applied:
            return self.held_traction_n, self.held_steering_rad
        if sup.safe_outputs:
            safe, dt = self.config.safe, self.config.step_s
            return (safe_traction_n(self.applied_traction_n, float(self.state[3]), dt, safe),
                    safe_steering_rad(self.applied_steering_rad, dt, safe))
        return 0.0, 0.0  # waiting for the first armed controller

    def tick(self, now_s: float) -> None:
        """One integration step's work (non-blocking): :meth:`begin_step` then
        :meth:`end_step`."""
        self.begin_step(now_s)
        self.end_step(now_s)

    def begin_step(self, now_s: float) -> None:
        """Receive and check frames, supervise, send the frames due now."""
        self.poll(now_s)
        self._on_transition(now_s, self.supervisor.poll(now_s))
        if self.step_index % self._steps_per_state == 0:
            self._send_state(now_s)
        if self.step_index % self._steps_per_status == 0:
            self._send_status(now_s)

    def end_step(self, now_s: float, poll: bool = False) -> None:
        """(Optionally receive again, then) integrate one step with the held inputs.

        The embedded run calls ``begin_step``, lets the controller answer the
        state frames, and calls ``end_step(poll=True)``: the command computed
        from x(t_k) is applied from t_k on, as in the offline simulator (no
        transport delay). The process loop calls :meth:`tick`: a command is
        applied from the step after the one in which it arrived."""
        if poll:
            self.poll(now_s)
        traction, steering = self._inputs()
        self.applied_traction_n, self.applied_steering_rad = traction, steering
        new_state = rk4_advance(self.state, traction, steering, self.config.step_s, 1,
                                self.params)
        if new_state[3] < 0.0 and self.config.standstill_hold \
                and not self.supervisor.commands_applied:
            new_state = standstill(self.state)
        if not all(math.isfinite(value) for value in new_state):
            # cannot happen with finite bounded inputs; never propagate NaN
            self._rlog.warning("nan_state", now_s, "plant state became non-finite; held")
        else:
            self.state = new_state
        self.step_index += 1

    def _log_transition(self, now_s: float) -> None:
        sup = self.supervisor
        if sup.state == SAFE:
            logger.warning("plant SAFE STATE at t=%.3f s: fault %s (propulsion removed, braking "
                           "to standstill at <= %.0f N, steering %s from %.4f rad) until the "
                           "controller re-arms", now_s, sup.fault,
                           self.config.safe.brake_force_n, self.config.safe.steering_rule,
                           self.applied_steering_rad)
        else:
            logger.info("plant supervision %s at t=%.3f s", sup.state, now_s)

    # --------------------------------------------------------- summary
    def summary(self) -> dict[str, Any]:
        def hexkeys(counts: dict[int, int]) -> dict[str, int]:
            return {f"0x{key:03X}": value for key, value in sorted(counts.items())}
        return {
            "node": "plant",
            "time_s": self.time_s,
            "steps": self.step_index,
            "frames_sent": hexkeys(self.sent),
            "frames_received": hexkeys(self.received),
            "rejected": dict(sorted(self.rejected.items())),
            "rejected_total": self.rejected_total,
            "ignored_commands": self.ignored_commands,
            "heartbeat_skips": self.heartbeat_skips,
            "applied_commands": {
                "traction": sum(1 for _, c, _ in self.applied_commands if c == "traction"),
                "steering": sum(1 for _, c, _ in self.applied_commands if c == "steering"),
            },
            "send_errors": self.send_errors,
            "state_encode_errors": self.state_encode_errors,
            "state_saturations": self.state_saturations,
            "overruns": self.overruns,
            "supervision": {
                "state": self.supervisor.state,
                "fault": self.supervisor.fault,
                "heartbeats": self.supervisor.heartbeats,
                "transitions": [list(item) for item in self.supervisor.transitions],
            },
            "final_state": dict(zip(("x_m", "y_m", "psi_rad", "u_mps", "v_mps", "r_radps"),
                                    self.state)),
        }


def standstill(state: tuple[float, ...]) -> tuple[float, ...]:
    """The vehicle held at rest where it is: brakes and friction stop it, they do
    not reverse it (model (5) alone would roll backwards under the rolling
    resistance, and move the pose with the negative u of the RK4 stages)."""
    return (state[0], state[1], state[2], 0.0, 0.0, 0.0)


def run_realtime(node: PlantNode, clock: Any, should_stop: Callable[[], bool],
                 duration_s: float | None = None, resync_after_s: float = 0.1) -> dict[str, Any]:
    """The plant process's loop: one ``tick`` per step on absolute deadlines of
    ``clock`` (a :class:`~hil_common.clock.MonotonicClock`). A late cycle is
    caught up (the next ones do not sleep), so simulated time does not drift;
    a cycle starting more than one period late is an overrun (counted, also in
    PlantStatus). More than ``resync_after_s`` behind: the deadlines are reset
    to now (counted as a resync). Returns the timing report."""
    import gc

    step = node.config.step_s
    timer = LoopTimer(clock.wall_seconds(step))
    gc.collect()
    gc.freeze()  # what exists now is never scanned again: shorter collector pauses
    deadline = clock.now()
    resyncs = 0
    end = None if duration_s is None else deadline + duration_s
    while not should_stop():
        if end is not None and deadline >= end:
            break
        clock.sleep_until(deadline)
        start_wall = time.monotonic()
        now = clock.now()
        timer.record(start_wall, clock.wall_deadline(deadline))
        node.overruns = timer.overruns
        node.tick(now)
        deadline += step
        if now - deadline > resync_after_s:
            resyncs += 1
            logger.warning("plant loop %.1f ms behind: deadlines reset (resync %d)",
                           (now - deadline) * 1e3, resyncs)
            deadline = now
    report = timer.report()
    report["resyncs"] = resyncs
    report["time_scale"] = getattr(clock, "time_scale", 1.0)
    return report
