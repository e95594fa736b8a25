"""The controller node: the control law's step object on the CAN bus.

Receives PlantPose + PlantMotion, pairs them by their alive counter (one
state sample), unwraps ψ, checks plausibility, runs the *same* step object
as the offline simulator (``controller_app.law.make_controller``) and sends
``TractionCommand`` / ``SteeringCommand`` only when that channel's
``ControlOutput.*_sent`` flag is set (every sample in periodic mode), after
:class:`~controller_app.safety.CommandLimiter`. A ``ControllerHeartbeat``
goes out every heartbeat period (DBC cycle time) and at once on every mode
change.

Sample time: the first state sample after arming is t = 0; every later
sample advances t by the sample period times the counter difference (a
lost sample advances time, a repeated counter is stale). t is the
reference time of the scenario, so the plant's sample clock, not the
controller's, defines it (consistent under ``--time-scale``).

Modes (heartbeat ``mode``; docs/hil-runtime.md):
``idle``      waiting for the first state sample (heartbeat armed = 0);
``running``   commanding (armed = 1);
``stopping``  stop sequence: a last neutral command (T = 0 N; δ stays
              held, as in the plant's safe state), then ``stopping``
              heartbeats for ``stopping_heartbeats`` periods, then
              ``finished`` (the process exits; the plant, seeing
              "stopping", has latched its safe state);
``fault``     latched: the same neutral command, then no more commands,
              heartbeats with mode ``fault`` and armed = 0 (alive but not
              commanding). Causes: state timeout, implausible or stale state,
              plant in safe state, law or encode error, bus errors. It
              never resumes by itself; only :meth:`ControllerNode.rearm`
              (an operator action: a restart of ``hil controller``) does.
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import can

from controller_app.law.types import ControlOutput, Measurement, Reference
from controller_app.safety import (CommandLimiter, CommandLimits, Plausibility, check_arming,
                                   implausibility)
from hil_common.bus import bus_identity
from hil_common.codec import (Codec, ControllerHeartbeat, FrameError, PlantMotion, PlantPose,
                              PlantStatus, SteeringCommand, TractionCommand, unwrap_angle)
from hil_common.ratelimit import RateLimitedLog
from hil_common.telemetry import NullSink, TelemetrySink

logger = logging.getLogger(__name__)

IDLE, RUNNING, STOPPING, FAULT = "idle", "running", "stopping", "fault"

SAMPLE_COLUMNS = ("t_s", "sample", "x_m", "y_m", "psi_rad", "u_mps", "v_mps", "r_radps",
                  "x_d_m", "y_d_m", "vx_d_mps", "vy_d_mps", "ax_d_mps2", "ay_d_mps2",
                  "distance_error_m", "heading_error_rad", "traction_n",
                  "steering_rad", "traction_sent", "steering_sent", "traction_law_n",
                  "steering_law_rad")
TRIGGER_COLUMNS = ("t_s", "channel", "value", "law_value", "inter_event_s", "counter", "kind")


@dataclass(frozen=True)
class ControllerConfig:
    sample_period_s: float = 0.01  # PlantPose/PlantMotion cycle (DBC) [s]
    heartbeat_period_s: float = 0.1  # ControllerHeartbeat cycle (DBC, configurable) [s]
    state_timeout_s: float = 0.05  # no complete state sample for this long: fault [s]
    duration_s: float | None = None  # stop after this much scenario time [s]
    stopping_heartbeats: int = 3  # "stopping" heartbeat periods before finishing [-]
    plant_status_grace_s: float = 0.3  # ignore PlantStatus.safe_state this long after arming [s]
    max_consecutive_send_errors: int = 10  # bus gone: fault [-]
    limits: CommandLimits = field(default_factory=CommandLimits)
    plausibility: Plausibility = field(default_factory=Plausibility)
    log_interval_s: float = 1.0  # rate limit of repeated warnings [s]

    def __post_init__(self) -> None:
        for name in ("sample_period_s", "heartbeat_period_s", "state_timeout_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"ControllerConfig.{name} must be > 0, got {value!r}")

    @classmethod
    def from_codec(cls, codec: Codec, **overrides: Any) -> "ControllerConfig":
        values: dict[str, Any] = {
            "sample_period_s": codec.cycle_time_s("PlantPose"),
            "heartbeat_period_s": codec.cycle_time_s("ControllerHeartbeat"),
        }
        values.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**values)


class ControllerNode:
    """Pairs state frames, runs the law, sends commands and heartbeats."""

    def __init__(self, bus: can.BusABC, codec: Codec, controller: Any,
                 reference: Callable[[float], Reference], *, trigger_mode: str = "event",
                 config: ControllerConfig | None = None, arm: bool = False,
                 sink: TelemetrySink | None = None, initial_psi_rad: float | None = None,
                 bus_interface: str | None = None, bus_channel: Any = None,
                 wall_timestamps: bool = False, heartbeat_bcm: bool = False,
                 time_scale: float = 1.0) -> None:
        if trigger_mode not in ("event", "periodic"):
            raise ValueError(f"trigger_mode must be 'event' or 'periodic', got {trigger_mode!r}")
        interface, channel = bus_identity(bus)
        if bus_interface is not None:
            interface, channel = bus_interface, bus_channel
        check_arming(interface, channel, arm)  # raises ArmingRefused
        self.bus_description = f"{interface}:{channel}"
        self.bus = bus
        self.codec = codec
        self.controller = controller
        self.reference = reference
        self.trigger_mode = trigger_mode
        self.config = config or ControllerConfig.from_codec(codec)
        traction_range = codec.limits("TractionCommand", "traction_n")
        steering_range = codec.limits("SteeringCommand", "steering_rad")
        self.limits = self.config.limits.within(traction_range, steering_range)
        self.limiter = CommandLimiter(self.limits)
        self.sink: TelemetrySink = sink if sink is not None else NullSink()
        self.initial_psi_rad = initial_psi_rad
        # frames carry time.time() receive timestamps (socketcan: kernel; virtual bus:
        # sender's send time): also measure bus timestamp -> command transmission
        self.wall_timestamps = wall_timestamps
        self._sample_bus_ts: float | None = None
        self.bus_latencies_s: list[float] = []
        self.id_traction = codec.frame_id("TractionCommand")
        self.id_steering = codec.frame_id("SteeringCommand")
        self.id_heartbeat = codec.frame_id("ControllerHeartbeat")
        self.id_pose = codec.frame_id("PlantPose")
        self.id_motion = codec.frame_id("PlantMotion")
        self.id_status = codec.frame_id("PlantStatus")

        self.mode = IDLE
        self.finished = False
        self.fault_reason: str | None = None
        self.stop_reason: str | None = None
        self.counters = {"traction": 0, "steering": 0, "heartbeat": 0}
        self.next_heartbeat_s: float | None = None
        self.heartbeats_sent = 0
        self._stopping_until_s: float | None = None
        # state pairing
        self._pose: tuple[int, PlantPose, float] | None = None  # (counter, frame, rx wall)
        self._motion: tuple[int, PlantMotion, float] | None = None
        self._last_sample_counter: int | None = None
        self._last_measurement: Measurement | None = None
        self._last_psi: float | None = None
        self.sample_index = 0  # plant samples since the first one after arming
        self.last_sample_now_s: float | None = None
        self.armed_at_s: float | None = None
        self.samples_lost = 0
        self.state_pairs = 0
        # what goes to the run folder
        self.samples: list[tuple] = []  # rows of SAMPLE_COLUMNS
        self.internals: list[dict[str, float]] = []  # ControlOutput.internals per sample
        self.triggers: list[tuple] = []  # rows of TRIGGER_COLUMNS
        self.latencies_s: list[float] = []  # state-frame rx -> last command tx (wall)
        self.compute_s: list[float] = []  # state-frame rx -> done, every sample (wall)
        self.held = {"traction": 0.0, "steering": 0.0}  # what the plant holds (sent values)
        self._last_event_t = {"traction": None, "steering": None}
        # counts
        self.sent: dict[int, int] = {}
        self.received: dict[int, int] = {}
        self.rejected: dict[str, int] = {}
        self.ignored_frames = 0
        self.send_errors = 0
        self._consecutive_send_errors = 0
        self.plant_status: PlantStatus | None = None
        self._rlog = RateLimitedLog(logger, self.config.log_interval_s)
        self._warm_up()
        # heartbeat through the kernel's broadcast manager (socketcan send_periodic):
        # 16 frames (counter 0..15, CRC each) cycled by the kernel; a mode change
        # replaces them (modify_data), visible within one period
        self.heartbeat_bcm = heartbeat_bcm
        self.time_scale = time_scale
        self._bcm_task: Any = None
        self._bcm_started_s: float | None = None

    def _warm_up(self) -> None:
        """One step of a *copy* of the law (its state untouched): first-call costs
        (imports, JIT compilation) must not land in the first real sample."""
        import copy

        try:
            twin = copy.deepcopy(self.controller)
            reference = self.reference(0.0)
            twin.step(0.0, Measurement(reference.x_m, reference.y_m, self.initial_psi_rad or 0.0,
                                       0.0, 0.0, 0.0), reference)
        except Exception:  # noqa: BLE001 - a law that cannot be copied just skips it
            logger.debug("controller warm-up skipped", exc_info=True)

    # ============================================================== sending
    def _send(self, msg: can.Message, now_s: float) -> bool:
        msg.timestamp = now_s
        try:
            self.bus.send(msg, timeout=0.005)
        except can.CanError as exc:
            self.send_errors += 1
            self._consecutive_send_errors += 1
            self._rlog.warning("send", now_s, "controller send of 0x%03X failed: %s",
                               msg.arbitration_id, exc)
            if self._consecutive_send_errors >= self.config.max_consecutive_send_errors \
                    and self.mode in (IDLE, RUNNING):
                self._fault(now_s, "bus_error")
            return False
        self._consecutive_send_errors = 0
        self.sent[msg.arbitration_id] = self.sent.get(msg.arbitration_id, 0) + 1
        return True

    def _heartbeat_cycle(self) -> list[can.Message]:
        armed = self.mode == RUNNING
        return [self.codec.encode(ControllerHeartbeat(
            mode=self.mode, armed=armed, trigger_mode=self.trigger_mode, counter=counter))
            for counter in range(16)]

    def _send_heartbeat_bcm(self, now_s: float) -> None:
        frames = self._heartbeat_cycle()
        if self._bcm_task is None:
            self._bcm_task = self.bus.send_periodic(
                frames, self.config.heartbeat_period_s / self.time_scale)
            self._bcm_started_s = now_s
            logger.info("heartbeat via %s", type(self._bcm_task).__name__)
        else:
            self._bcm_task.modify_data(frames)
        self.heartbeats_sent += 1  # BCM updates (frames on the bus: see summary)
        if self.next_heartbeat_s is None:
            self.next_heartbeat_s = now_s + self.config.heartbeat_period_s

    def stop_bcm(self) -> None:
        if self._bcm_task is not None:
            self._bcm_task.stop()
            self._bcm_task = None

    def _send_heartbeat(self, now_s: float) -> None:
        if self.heartbeat_bcm:
            self._send_heartbeat_bcm(now_s)
            return
        armed = self.mode == RUNNING
        msg = self.codec.encode(ControllerHeartbeat(
            mode=self.mode, armed=armed, trigger_mode=self.trigger_mode,
            counter=self.counters["heartbeat"]))
        self.counters["heartbeat"] = (self.counters["heartbeat"] + 1) % 16
        if self._send(msg, now_s):
            self.heartbeats_sent += 1
        if self.next_heartbeat_s is None:
            self.next_heartbeat_s = now_s + self.config.heartbeat_period_s

    def _send_command(self, channel: str, value: float, now_s: float) -> bool:
        counter = self.counters[channel]
        frame = (TractionCommand(traction_n=value, counter=counter) if channel == "traction"
                 else SteeringCommand(steering_rad=value, counter=counter))
        try:
            msg = self.codec.encode(frame)
        except FrameError as exc:
            logger.error("controller cannot encode %s=%r (%s)", channel, value, exc)
            self._fault(now_s, "encode_error")
            return False
        self.counters[channel] = (counter + 1) % 16
        return self._send(msg, now_s)

    # ========================================================= mode changes
    def _set_mode(self, now_s: float, mode: str) -> None:
        if mode != self.mode:
            self.mode = mode
            self._send_heartbeat(now_s)  # out of cycle: the plant learns at once

    def _neutral_command(self, now_s: float, t_s: float) -> None:
        """The last command of a stop or fault: T = 0 N (δ held)."""
        if self.armed_at_s is None or self.finished:
            return
        if self._send_command("traction", 0.0, now_s):
            self.held["traction"] = 0.0
            self.triggers.append((t_s, "traction", 0.0, float("nan"), float("nan"),
                                  (self.counters["traction"] - 1) % 16, "neutral"))

    def _scenario_time(self) -> float:
        return self.sample_index * self.config.sample_period_s

    def stop(self, now_s: float, reason: str = "requested") -> None:
        """Begin the stop sequence (Ctrl-C, end of scenario)."""
        if self.mode in (STOPPING, FAULT) or self.finished:
            if self.mode == FAULT and not self.finished:
                self._stopping_until_s = now_s + \
                    self.config.stopping_heartbeats * self.config.heartbeat_period_s
            return
        self.stop_reason = reason
        if self.mode == RUNNING:
            self._neutral_command(now_s, self._scenario_time())
        logger.info("controller stopping at t=%.3f s (%s)", now_s, reason)
        self._set_mode(now_s, STOPPING)
        self._stopping_until_s = now_s + \
            self.config.stopping_heartbeats * self.config.heartbeat_period_s

    def _fault(self, now_s: float, reason: str) -> None:
        if self.mode == FAULT:
            return
        was_running = self.mode == RUNNING
        self.fault_reason = reason
        logger.error("controller FAULT at t=%.3f s: %s; commands stopped (latched until "
                     "re-armed)", now_s, reason)
        if was_running:
            self._neutral_command(now_s, self._scenario_time())
        self._set_mode(now_s, FAULT)
        self.sink.publish("controller/fault", {"t_s": now_s, "reason": reason})

    def rearm(self, now_s: float) -> None:
        """Operator action: leave ``fault`` to ``idle``; the next state sample arms
        again (the plant sees the idle -> running edge it needs to re-arm)."""
        if self.mode != FAULT:
            return
        logger.warning("controller re-armed by operator at t=%.3f s (was: %s)", now_s,
                       self.fault_reason)
        self.fault_reason = None
        self._pose = self._motion = None
        self._last_sample_counter = None
        self._last_measurement = None
        self._stopping_until_s = None
        self.last_sample_now_s = None
        self._set_mode(now_s, IDLE)

    # ============================================================ receiving
    def _reject(self, reason: str, msg: can.Message, now_s: float, detail: str = "") -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
        self._rlog.warning("reject:" + reason, now_s, "controller rejected frame 0x%03X (%s) %s",
                           msg.arbitration_id, reason, detail)

    def handle(self, msg: can.Message, now_s: float, rx_wall_s: float | None = None) -> None:
        """One received frame."""
        rx_wall = time.perf_counter() if rx_wall_s is None else rx_wall_s
        self.received[msg.arbitration_id] = self.received.get(msg.arbitration_id, 0) + 1
        arbitration_id = msg.arbitration_id
        if arbitration_id not in (self.id_pose, self.id_motion, self.id_status):
            self.ignored_frames += 1  # commands of another controller, foreign traffic
            return
        try:
            frame = self.codec.decode(msg)
        except FrameError as exc:
            self._reject(exc.reason, msg, now_s, str(exc))
            return
        if isinstance(frame, PlantPose):
            self._pose = (frame.counter, frame, rx_wall)
        elif isinstance(frame, PlantMotion):
            self._motion = (frame.counter, frame, rx_wall)
        elif isinstance(frame, PlantStatus):
            self._on_plant_status(frame, now_s)
            return
        if self._pose is not None and self._motion is not None \
                and self._pose[0] == self._motion[0]:
            pose, motion = self._pose[1], self._motion[1]
            self._sample_bus_ts = msg.timestamp if self.wall_timestamps else None
            rx = max(self._pose[2], self._motion[2])
            self._pose = self._motion = None
            self.on_state_sample(now_s, pose.counter, pose.x_m, pose.y_m, motion.psi_rad,
                                 motion.u_mps, motion.v_mps, motion.r_radps, rx)

    def _on_plant_status(self, status: PlantStatus, now_s: float) -> None:
        self.plant_status = status
        if status.safe_state and self.mode == RUNNING and self.armed_at_s is not None \
                and now_s - self.armed_at_s > self.config.plant_status_grace_s:
            self._fault(now_s, f"plant_safe_state:{status.fault}")

    def on_state_sample(self, now_s: float, counter: int, x_m: float, y_m: float,
                        psi_wrapped_rad: float, u_mps: float, v_mps: float, r_radps: float,
                        rx_wall_s: float | None = None) -> None:
        """One complete (paired) state sample; public for tests of bad values."""
        rx_wall = time.perf_counter() if rx_wall_s is None else rx_wall_s
        self.state_pairs += 1
        if self.mode not in (IDLE, RUNNING):
            return
        periods = 1
        if self._last_sample_counter is not None:
            periods = (counter - self._last_sample_counter) % 16
            if periods == 0:
                self._fault(now_s, "stale_state")
                return
            self.samples_lost += periods - 1
        if self._last_psi is None:
            hint = self.initial_psi_rad if self.initial_psi_rad is not None else psi_wrapped_rad
            psi = unwrap_angle(hint, psi_wrapped_rad) if math.isfinite(psi_wrapped_rad) \
                else psi_wrapped_rad
        else:
            psi = unwrap_angle(self._last_psi, psi_wrapped_rad) \
                if math.isfinite(psi_wrapped_rad) else psi_wrapped_rad
        measurement = Measurement(x_m, y_m, psi, u_mps, v_mps, r_radps)
        why = implausibility(self._last_measurement, measurement, periods,
                             self.config.plausibility)
        if why is not None:
            self._fault(now_s, why)
            return
        self._last_measurement = measurement
        self._last_psi = psi
        self.last_sample_now_s = now_s
        if self.mode == IDLE:
            if self.heartbeats_sent == 0:
                self._send_heartbeat(now_s)  # the plant must see "idle" before "running"
            self._last_sample_counter = counter
            self.sample_index = 0
            self.armed_at_s = now_s
            logger.info("controller armed at t=%.3f s on %s (%s, trigger mode %s)", now_s,
                        self.bus_description, type(self.controller).__name__, self.trigger_mode)
            self._set_mode(now_s, RUNNING)
        else:
            self._last_sample_counter = counter
            self.sample_index += periods
        t_s = self._scenario_time()
        if self.config.duration_s is not None and t_s >= self.config.duration_s - 1e-9:
            self.stop(now_s, "end of scenario")
            return
        self._control(now_s, t_s, measurement, rx_wall)

    def _control(self, now_s: float, t_s: float, measurement: Measurement,
                 rx_wall: float) -> None:
        reference = self.reference(t_s)
        try:
            out: ControlOutput = self.controller.step(t_s, measurement, reference)
        except Exception as exc:  # noqa: BLE001 - any law failure stops commanding
            logger.exception("control law failed at t=%.3f s", t_s)
            self._fault(now_s, f"law_error:{type(exc).__name__}")
            return
        if not (math.isfinite(out.traction_n) and math.isfinite(out.steering_rad)):
            self._fault(now_s, "law_nan")
            return
        sent_any = False
        for channel, flag, value in (("traction", out.traction_sent, out.traction_n),
                                     ("steering", out.steering_sent, out.steering_rad)):
            if not flag:
                continue
            limited = self.limiter.limit(channel, value, t_s, self.config.sample_period_s)
            if not self._send_command(channel, limited, now_s):
                if self.mode == FAULT:
                    return
                continue
            sent_any = True
            self.limiter.commit(channel, limited, t_s)
            self.held[channel] = limited
            last = self._last_event_t[channel]
            inter_event = float("nan") if last is None else t_s - last
            self._last_event_t[channel] = t_s
            event = (t_s, channel, limited, value, inter_event,
                     (self.counters[channel] - 1) % 16, "trigger")
            self.triggers.append(event)
            self.sink.publish("controller/trigger", dict(zip(TRIGGER_COLUMNS, event)))
        done = time.perf_counter()
        if sent_any:
            self.latencies_s.append(done - rx_wall)
            if self._sample_bus_ts is not None:
                self.bus_latencies_s.append(time.time() - self._sample_bus_ts)
        self.compute_s.append(done - rx_wall)
        internals = out.internals
        distance_error = internals.get("distance_error_m", float("nan"))
        heading_error = internals.get("heading_error_rad", float("nan"))
        self.samples.append((t_s, self.sample_index, *measurement, *reference,
                             distance_error, heading_error, self.held["traction"],
                             self.held["steering"], bool(out.traction_sent),
                             bool(out.steering_sent), out.traction_n, out.steering_rad))
        self.internals.append(internals)
        self.sink.publish("controller/internals", {"t_s": t_s, **internals})

    # ============================================================= periodic
    def poll(self, now_s: float) -> None:
        """Time-driven duties: heartbeat, state timeout, stop sequence."""
        if self.finished:
            return
        if self.next_heartbeat_s is None or now_s >= self.next_heartbeat_s - 1e-9:
            if not self.heartbeat_bcm or self._bcm_task is None:
                self._send_heartbeat(now_s)
            period = self.config.heartbeat_period_s
            # absolute schedule; a long stall skips the missed slots instead of bursting
            while self.next_heartbeat_s <= now_s + 1e-9:
                self.next_heartbeat_s += period
        if self.mode == RUNNING and self.last_sample_now_s is not None and \
                now_s - self.last_sample_now_s > self.config.state_timeout_s:
            self._fault(now_s, "state_timeout")
        if self._stopping_until_s is not None and now_s >= self._stopping_until_s - 1e-9:
            self.finished = True
            logger.info("controller finished at t=%.3f s (mode %s)", now_s, self.mode)

    def tick(self, now_s: float) -> None:
        """Drain what was received (non-blocking), then the periodic duties."""
        while True:
            try:
                msg = self.bus.recv(timeout=0.0)
            except can.CanError as exc:
                self._rlog.warning("recv", now_s, "controller receive failed: %s", exc)
                break
            if msg is None:
                break
            self.handle(msg, now_s)
        self.poll(now_s)

    # ============================================================== summary
    def summary(self) -> dict[str, Any]:
        from hil_common.looptiming import percentiles

        def hexkeys(counts: dict[int, int]) -> dict[str, int]:
            return {f"0x{key:03X}": value for key, value in sorted(counts.items())}
        triggers = [row for row in self.triggers if row[6] == "trigger"]
        return {
            "node": "controller",
            "controller": type(self.controller).__name__,
            "trigger_mode": self.trigger_mode,
            "bus": self.bus_description,
            "mode": self.mode,
            "finished": self.finished,
            "fault": self.fault_reason,
            "stop_reason": self.stop_reason,
            "samples": len(self.samples),
            "samples_lost": self.samples_lost,
            "state_pairs": self.state_pairs,
            "frames_sent": hexkeys(self.sent),
            "frames_received": hexkeys(self.received),
            "rejected": dict(sorted(self.rejected.items())),
            "ignored_frames": self.ignored_frames,
            "send_errors": self.send_errors,
            "heartbeats_sent": self.heartbeats_sent,
            "heartbeat_sender": "bcm (send_periodic)" if self.heartbeat_bcm else "loop",
            "triggers": {"traction": sum(1 for r in triggers if r[1] == "traction"),
                         "steering": sum(1 for r in triggers if r[1] == "steering")},
            "neutral_commands": sum(1 for row in self.triggers if row[6] == "neutral"),
            "limited": {"saturated": dict(self.limiter.saturated),
                        "rate_limited": dict(self.limiter.rate_limited)},
            "limits": {name: getattr(self.limits, name) for name in (
                "traction_min_n", "traction_max_n", "traction_rate_nps", "steering_max_rad",
                "steering_rate_radps")},
            "latency_ms": percentiles(self.latencies_s),
            "compute_ms": percentiles(self.compute_s),
            "bus_latency_ms": percentiles(self.bus_latencies_s),
        }


def run_realtime(node: ControllerNode, clock: Any, should_stop: Callable[[], bool],
                 max_wait_s: float = 0.01,
                 progress: Callable[[float], None] | None = None) -> dict[str, Any]:
    """The controller process's loop: block in ``recv`` until a frame arrives
    (low latency: the command goes out right after the state frame that
    completes a sample) or until the next time-driven duty (heartbeat,
    timeouts; at most ``max_wait_s`` wall). Reads the clock once per
    wake-up. ``should_stop()`` (Ctrl-C) starts the stop sequence; returns
    when it is done."""
    import gc

    stop_requested = False
    gc.collect()
    gc.freeze()  # what exists now is never scanned again: shorter collector pauses
    wall_start = time.perf_counter()
    cpu_start = time.thread_time()
    last_progress = -1.0
    while not node.finished:
        now = clock.now()
        if should_stop() and not stop_requested:
            stop_requested = True
            node.stop(now, "interrupted (signal)")
        elif node.mode == FAULT and not stop_requested:
            stop_requested = True  # latched fault: "fault" heartbeats for a while, then exit
            node.stop_reason = "fault"
            node.stop(now, "fault")
        wait_s = max_wait_s
        if node.next_heartbeat_s is not None:
            wait_s = min(wait_s, max(clock.wall_seconds(node.next_heartbeat_s - now), 0.0))
        try:
            msg = node.bus.recv(timeout=wait_s)
        except can.CanError as exc:
            node._rlog.warning("recv", now, "controller receive failed: %s", exc)
            msg = None
            time.sleep(wait_s)
        rx_wall = time.perf_counter()
        now = clock.now()
        if msg is not None:
            node.handle(msg, now, rx_wall)
        node.poll(now)
        if progress is not None and node.mode == RUNNING:
            t = node._scenario_time()
            if t - last_progress >= 5.0:
                last_progress = t
                progress(t)
    wall = time.perf_counter() - wall_start
    cpu = time.thread_time() - cpu_start  # this thread (= the process in ``hil controller``)
    return {"wall_s": wall, "cpu_s": cpu, "cpu_fraction": cpu / wall if wall > 0 else None,
            "time_scale": getattr(clock, "time_scale", 1.0)}
