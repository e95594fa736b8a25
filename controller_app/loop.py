"""The controller node: the control law's step object on the CAN bus.

Built from the link's controller-end parts (:mod:`hil.link.controller_end`):
state messages -> :class:`~hil.link.controller_end.StateAssembler` (E2E validity,
pairing by counter, ψ unwrapping, physics plausibility) -> the *same* step
object as the offline simulator (``controller_app.law.make_controller``) ->
:class:`~hil.link.controller_end.CommandSender` (limits, alive counters, send)
for each command whose ``ControlOutput.*_sent`` flag is set (every sample in
periodic mode); :class:`~hil.link.controller_end.HeartbeatSender` every heartbeat
period and at once on a mode change (:mod:`controller_app.modes`); every
sample and trigger to a run record (streamed to disk by the run engines).

Sample time: the first sample after arming is t = 0; every later delivered
sample advances t by the sample period times its counter distance to the
previous delivered one (lost samples advance time). t is the reference time
of the scenario, so the plant's sample clock, not the controller's, defines it
(consistent under ``--time-scale``).

Faults (latched, ``fault`` mode; docs/hil-runtime.md): ``no_state_sample``
(no state sample ever: none within ``first_sample_timeout_s`` of the start,
or the run stopped before one came), ``state_timeout``
(no delivered sample for ``state_timeout_s`` while running), ``state_invalid``
(the state stream's E2E window went INVALID: too many corrupt, out-of-sequence
or implausible samples), ``plant_safe_state:<fault>``, ``law_error:<type>``,
``law_nan``, ``encode_error``, ``bus_error`` (consecutive send failures). A
single bad sample is skipped and counted, never given to the law. On a fault:
one neutral command (T = 0 N), heartbeat mode ``fault``, armed = 0, no command
afterwards; :meth:`ControllerNode.rearm` (an operator action) starts over from
idle with the law, the limiter and the state references reset, so nothing
from before the fault is sent again.
"""
from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import can

from controller_app.law.types import ControlOutput, Measurement, Reference
from controller_app.modes import FAULT, IDLE, RUNNING, Modes
from hil.common.bus import bus_identity
from hil.common.codec import HEARTBEAT_PERIOD_S, STATE_PERIOD_S, Codec, FrameError
from hil.common.looptiming import Reservoir
from hil.common.nodeloop import DeadlineLoop
from hil.common.port import BusPort
from hil.common.rttuning import LoopTuning
from hil.common.runfolder import TRIGGER_COLUMNS, ControllerRecord, MemoryControllerRecord
from hil.common.telemetry import NullSink, TelemetrySink
from hil.common.validity import MessageValidity, ValidityConfig, usable
from hil.link.controller_end import (
    COMMANDS,
    CommandSender,
    EncodeFailed,
    HeartbeatSender,
    Sample,
    StateAssembler,
)
from hil.link.safety import CommandLimits, Plausibility, check_arming
from hil.link.secoc import ControllerSecurity, SecOcConfig

if TYPE_CHECKING:
    from hil.common.secoc import SecOcKey

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class ControllerConfig:
    sample_period_s: float = STATE_PERIOD_S  # state sample cycle (DBC) [s]
    heartbeat_period_s: float = HEARTBEAT_PERIOD_S  # heartbeat cycle (DBC; configurable) [s]
    state_timeout_s: float = 0.05  # no delivered state sample for this long: fault [s]
    duration_s: float | None = None  # stop after this much scenario time [s]
    stopping_heartbeats: int = 3  # "stopping" heartbeat periods before finishing [-]
    plant_status_grace_s: float = 0.3  # ignore PlantStatus.safe_state this long after arming [s]
    max_consecutive_send_errors: int = 10  # bus gone: fault [-]
    limits: CommandLimits = field(default_factory=CommandLimits)
    plausibility: Plausibility = field(default_factory=Plausibility)
    log_interval_s: float = 1.0  # rate limit of repeated warnings [s]
    secoc_key: SecOcKey | None = None  # None: the link is E2E only (not authenticated)
    secoc: SecOcConfig = field(default_factory=SecOcConfig)
    # no state sample ever within this long after the start: fault no_state_sample [s]
    first_sample_timeout_s: float = 5.0

    def __post_init__(self) -> None:
        for name in ("sample_period_s", "heartbeat_period_s", "state_timeout_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"ControllerConfig.{name} must be > 0, got {value!r}")

    @classmethod
    def from_codec(cls, codec: Codec, **overrides: Any) -> ControllerConfig:
        values: dict[str, Any] = {
            "sample_period_s": codec.cycle_time_s(codec.messages_of_class("state")[0]),
            "heartbeat_period_s": codec.cycle_time_s(codec.messages_of_class("heartbeat")[0]),
        }
        values.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**values)

    @property
    def linger_s(self) -> float:
        """How long the stopping/fault heartbeats go on before the node finishes [s]."""
        return self.stopping_heartbeats * self.heartbeat_period_s


class ControllerNode:
    """State samples in, the law in the middle, commands and heartbeats out."""

    def __init__(self, bus: can.BusABC, codec: Codec, law: Any,
                 reference: Callable[[float], Reference], *, trigger_mode: str = "event",
                 config: ControllerConfig | None = None, arm: bool = False,
                 sink: TelemetrySink | None = None, record: ControllerRecord | None = None,
                 initial_psi_rad: float | None = None,
                 bus_interface: str | None = None, bus_channel: Any = None,
                 wall_timestamps: bool = False, heartbeat_bcm: bool = False,
                 time_scale: float = 1.0) -> None:
        if trigger_mode not in ("event", "periodic"):
            raise ValueError(f"trigger_mode must be 'event' or 'periodic', got {trigger_mode!r}")
        interface, channel = bus_identity(bus)
        if bus_interface is not None:
            interface, channel = bus_interface, bus_channel
        check_arming(interface, channel, arm,  # raises ArmingRefused
                     authenticated=(config or ControllerConfig()).secoc_key is not None)
        self.bus_description = f"{interface}:{channel}"
        self.codec = codec
        self.law = law
        self.reference = reference
        self.trigger_mode = trigger_mode
        self.config = config or ControllerConfig.from_codec(codec)
        self.port = BusPort(bus, "controller", log_interval_s=self.config.log_interval_s,
                            logger_=logger)
        self.sink: TelemetrySink = sink if sink is not None else NullSink()
        self.record: ControllerRecord = record if record is not None \
            else MemoryControllerRecord()
        self.security = ControllerSecurity(codec, self.config.secoc_key, self.port,
                                           self.config.secoc)
        self.assembler = StateAssembler(
            codec, self.config.plausibility, timeout_s=self.config.state_timeout_s,
            initial_psi_rad=initial_psi_rad, security=self.security)
        self.commands = CommandSender(codec, self.port, self.config.limits, self.security)
        self.limits = self.commands.limits
        self.heartbeat = HeartbeatSender(codec, self.port, self.config.heartbeat_period_s,
                                         trigger_mode, bcm=heartbeat_bcm, time_scale=time_scale,
                                         security=self.security)
        self.started_s: float | None = None
        self.modes = Modes(lambda now_s, mode: self.heartbeat.send(now_s, mode,
                                                                   mode == RUNNING))
        status_name = codec.messages_of_class("status")[0]
        self.status_id = codec.frame_id(status_name)
        status_period_s = codec.cycle_time_s(status_name)
        if status_period_s is None:
            raise ValueError(f"{status_name} has no cycle time in the DBC")
        self.status_period_s = status_period_s
        self.status_validity = MessageValidity(
            status_name, self.status_period_s, ValidityConfig(timeout_periods=None))
        self.plant_status: Any = None
        self.initial_psi_rad = initial_psi_rad
        # frames carry time.time() receive timestamps (socketcan: kernel; virtual bus:
        # sender's send time): also measure bus timestamp -> command transmission
        self.wall_timestamps = wall_timestamps
        self.sample_index = 0  # sample periods since the first sample after arming
        self.last_sample_now_s: float | None = None
        self.held = dict.fromkeys(COMMANDS, 0.0)  # what the plant holds (sent)
        self._last_event_t: dict[str, float | None] = dict.fromkeys(COMMANDS)
        self.triggers = dict.fromkeys(COMMANDS, 0)
        self.neutral_commands = 0
        self.arming_resends = 0
        self.samples_recorded = 0
        self.first_sample_now_s: float | None = None  # the clock's time of the t = 0 sample
        self.ignored_frames = 0
        self.stale_at_start = 0  # frames queued before the real-time loop listened
        self.latency = Reservoir()  # sample complete -> last command sent (wall) [s]
        self.compute = Reservoir()  # sample complete -> law done (wall) [s]
        self.bus_latency = Reservoir()  # bus timestamp -> command sent (wall) [s]
        self.law_compute_s = 0.0  # the law's own computation time, summed [s]
        self._warm_up()

    def _warm_up(self) -> None:
        """One step of a *copy* of the law (its state untouched): first-call costs
        (imports, JIT compilation) must not land in the first real sample."""
        import copy

        try:
            twin = copy.deepcopy(self.law)
            reference = self.reference(0.0)
            twin.step(0.0, Measurement(reference.x_m, reference.y_m, self.initial_psi_rad or 0.0,
                                       0.0, 0.0, 0.0), reference)
        except Exception:  # noqa: BLE001 - a law that cannot be copied just skips it
            logger.debug("controller warm-up skipped", exc_info=True)

    # ================================================================ modes
    @property
    def mode(self) -> str:
        return self.modes.mode

    @property
    def finished(self) -> bool:
        return self.modes.finished

    @property
    def fault_reason(self) -> str | None:
        return self.modes.fault_reason

    @property
    def stop_reason(self) -> str | None:
        return self.modes.stop_reason

    def _scenario_time(self) -> float:
        return self.sample_index * self.config.sample_period_s

    def _neutral(self, now_s: float) -> None:
        """The last command of a stop or fault: T = 0 N (δ stays held)."""
        sent = self.commands.send_neutral(self._scenario_time(), now_s)
        if sent is not None:
            self.held["traction"] = 0.0
            self.neutral_commands += 1
            self.record.trigger((self._scenario_time(), "traction", 0.0, math.nan, math.nan,
                                 sent.counter, "neutral"))

    def stop(self, now_s: float, reason: str = "requested") -> None:
        """Begin the stop sequence (Ctrl-C, end of scenario, after a fault). The
        neutral command goes out before the "stopping" heartbeat, which makes
        the plant latch its safe state and ignore commands."""
        if self.mode == RUNNING and not self.finished:
            self._neutral(now_s)
        if self.modes.stop(now_s, reason, self.config.linger_s):
            logger.info("controller stopping at t=%.3f s (%s)", now_s, reason)

    def _fault(self, now_s: float, reason: str) -> None:
        if self.mode == FAULT or self.finished:
            return  # already latched
        if self.mode == RUNNING:
            self._neutral(now_s)  # before the "fault" heartbeat (see stop)
        self.modes.fault(now_s, reason)
        logger.error("controller FAULT at t=%.3f s: %s; commands stopped (latched until "
                     "re-armed)", now_s, reason)
        self.sink.publish("controller/fault", {"t_s": now_s, "reason": reason})

    def rearm(self, now_s: float) -> None:
        """Operator action: leave ``fault`` to ``idle``; the next sample arms again
        (the plant sees the idle -> running edge it needs) with the law, the
        limiter and the state references reset."""
        reason = self.fault_reason
        if not self.modes.rearm(now_s):
            return
        logger.warning("controller re-armed by operator at t=%.3f s (was: %s)", now_s, reason)
        self.assembler.reset()
        self.commands.reset()
        self.law.reset()
        self.held = dict.fromkeys(COMMANDS, 0.0)
        self._last_event_t = dict.fromkeys(COMMANDS)
        self.last_sample_now_s = None

    # ============================================================ receiving
    def handle(self, msg: can.Message, now_s: float, rx_wall_s: float | None = None) -> None:
        """One received frame."""
        rx_wall = time.perf_counter() if rx_wall_s is None else rx_wall_s
        arbitration_id = msg.arbitration_id
        state_name = self.assembler.ids.get(arbitration_id)
        if arbitration_id == self.security.sync_id:
            try:
                self.security.on_sync(self.codec.decode(msg), msg, now_s)
            except FrameError as exc:
                self.port.rejections.reject(exc.reason, msg, now_s, str(exc))
            return
        if state_name is None and arbitration_id != self.status_id:
            self.ignored_frames += 1  # commands of another controller, foreign traffic
            return
        try:
            frame = self.codec.decode(msg)
        except FrameError as exc:
            if state_name is not None:
                self.assembler.on_error(now_s, arbitration_id, exc.reason)
            else:
                self.status_validity.on_error(now_s, exc.reason)
            self.port.rejections.reject(exc.reason, msg, now_s, str(exc))
            self._check_state_stream(now_s)
            return
        if state_name is None:
            if usable(self.status_validity.on_frame(now_s, frame.counter)):
                self._on_plant_status(frame, now_s)
            return
        bus_ts = msg.timestamp if self.wall_timestamps else None
        sample = self.assembler.on_frame(now_s, state_name, frame, rx_wall, msg)
        if sample is not None:
            self.on_sample(now_s, sample, bus_ts)
        else:
            self._check_state_stream(now_s)

    def _check_state_stream(self, now_s: float) -> None:
        if self.mode == RUNNING and self.assembler.samples.state == "invalid":
            self._fault(now_s, "state_invalid")

    def _on_plant_status(self, status: Any, now_s: float) -> None:
        self.plant_status = status
        armed_for = None if self.modes.armed_at_s is None else now_s - self.modes.armed_at_s
        if self.mode != RUNNING or armed_for is None:
            return
        if status.supervision == "arming" and armed_for >= self.status_period_s - 1e-9:
            self._resend_held(now_s)
        elif status.safe_state and armed_for > self.config.plant_status_grace_s:
            self._fault(now_s, f"plant_safe_state:{status.fault}")

    def _resend_held(self, now_s: float) -> None:
        """The plant is still arming a status period after our first commands: a
        command frame was lost, and an event-triggered command may not come again
        for seconds. Send what the law holds again, unchanged, so the handshake
        completes (kind "arming" in triggers.csv; not a trigger)."""
        t_s = self._scenario_time()
        for command in COMMANDS:
            sent = self.commands.send(command, self.held[command], t_s, now_s,
                                      self.config.sample_period_s)
            if sent is not None:
                self.arming_resends += 1
                self.record.trigger((t_s, command, sent.value, math.nan, math.nan,
                                     sent.counter, "arming"))

    def on_sample(self, now_s: float, sample: Sample, bus_ts: float | None = None) -> None:
        """One checked state sample (from the assembler)."""
        if self.mode not in (IDLE, RUNNING):
            return
        self.last_sample_now_s = now_s
        if self.mode == IDLE:
            if self.heartbeat.sent == 0:
                self.heartbeat.send(now_s, IDLE, False)  # the plant sees "idle" before "running"
            self.sample_index = 0
            self.modes.arm(now_s)
            logger.info("controller armed at t=%.3f s on %s (%s, trigger mode %s)", now_s,
                        self.bus_description, type(self.law).__name__, self.trigger_mode)
        else:
            self.sample_index += sample.periods
        t_s = self._scenario_time()
        if self.config.duration_s is not None and t_s >= self.config.duration_s - 1e-9:
            self.stop(now_s, "end of scenario")
            return
        self._control(now_s, t_s, Measurement(*sample.state), sample.rx_wall_s, bus_ts)

    def _control(self, now_s: float, t_s: float, measurement: Measurement, rx_wall: float,
                 bus_ts: float | None) -> None:
        if self.first_sample_now_s is None:
            self.first_sample_now_s = now_s
        reference = self.reference(t_s)
        started = time.perf_counter()
        try:
            out: ControlOutput = self.law.step(t_s, measurement, reference)
        except Exception as exc:  # noqa: BLE001 - any law failure stops commanding
            logger.exception("control law failed at t=%.3f s", t_s)
            self._fault(now_s, f"law_error:{type(exc).__name__}")
            return
        self.law_compute_s += time.perf_counter() - started
        if not (math.isfinite(out.traction_n) and math.isfinite(out.steering_rad)):
            self._fault(now_s, "law_nan")
            return
        sent_any = False
        for command, flag, value in (("traction", out.traction_sent, out.traction_n),
                                     ("steering", out.steering_sent, out.steering_rad)):
            if not flag:
                continue
            try:
                sent = self.commands.send(command, value, t_s, now_s,
                                          self.config.sample_period_s)
            except EncodeFailed as exc:
                logger.error("controller %s", exc)
                self._fault(now_s, "encode_error")
                return
            if sent is None:
                if self.port.consecutive_send_errors >= self.config.max_consecutive_send_errors:
                    self._fault(now_s, "bus_error")
                    return
                continue
            sent_any = True
            self.held[command] = sent.value
            last = self._last_event_t[command]
            self._last_event_t[command] = t_s
            event = (t_s, command, sent.value, value,
                     math.nan if last is None else t_s - last, sent.counter, "trigger")
            self.triggers[command] += 1
            self.record.trigger(event)
            self.sink.publish("controller/trigger", dict(zip(TRIGGER_COLUMNS, event)))
        done = time.perf_counter()
        if sent_any:
            self.latency.add(done - rx_wall)
            if bus_ts is not None:
                self.bus_latency.add(time.time() - bus_ts)
        self.compute.add(done - rx_wall)
        internals = out.internals
        self.record.sample(
            (t_s, self.sample_index, *measurement, *reference,
             internals.get("distance_error_m", math.nan),
             internals.get("heading_error_rad", math.nan), self.held["traction"],
             self.held["steering"], bool(out.traction_sent), bool(out.steering_sent),
             out.traction_n, out.steering_rad), internals)
        self.samples_recorded += 1
        self.sink.publish("controller/internals", {"t_s": t_s, **internals})

    # ============================================================= periodic
    def never_sampled(self, now_s: float) -> bool:
        """The run ends without a state sample ever: that is the fault
        ``no_state_sample`` (a run that never started is no success); True if so."""
        if self.mode == IDLE and self.first_sample_now_s is None and not self.finished:
            self._fault(now_s, "no_state_sample")
            return True
        return False

    def start(self, now_s: float) -> None:
        """Open the link (the SecOC challenge): before the first step, so that
        the vehicle end's first state sample is already authenticated."""
        if self.started_s is None:
            self.started_s = now_s
            self.security.tick(now_s)

    def tick(self, now_s: float) -> None:
        """Time-driven duties: heartbeat, state timeout, the end of a stop sequence."""
        if self.finished:
            return
        self.start(now_s)
        started_s = self.started_s
        assert started_s is not None, "start() has set it"
        self.security.tick(now_s)
        if self.mode == IDLE and self.first_sample_now_s is None and self.stop_reason is None \
                and now_s - started_s > self.config.first_sample_timeout_s:
            self._fault(now_s, "no_state_sample")
        health = self.port.tick(now_s)
        if self.mode == RUNNING and not self.port.health.usable:
            self._fault(now_s, f"bus:{health}")
        self.heartbeat.tick(now_s, self.mode, self.modes.armed)
        self.assembler.check_timeouts(now_s)
        if self.mode == RUNNING and self.last_sample_now_s is not None and \
                now_s - self.last_sample_now_s > self.config.state_timeout_s:
            self._fault(now_s, "state_timeout")
        if self.modes.tick(now_s):
            logger.info("controller finished at t=%.3f s (mode %s)", now_s, self.mode)

    def step(self, now_s: float) -> None:
        """Drain what was received (non-blocking), then the time-driven duties."""
        for msg in self.port.receive(now_s):
            self.handle(msg, now_s)
        self.tick(now_s)

    def stop_bcm(self) -> None:
        self.heartbeat.stop()

    def close(self) -> None:
        """Stop the BCM task and close the run record."""
        self.heartbeat.stop()
        self.record.close()

    # ============================================================== summary
    def summary(self) -> dict[str, Any]:
        return {
            "node": "controller",
            "controller": type(self.law).__name__,
            "trigger_mode": self.trigger_mode,
            "bus": self.bus_description,
            "mode": self.mode,
            "finished": self.finished,
            "fault": self.fault_reason,
            "fault_at_s": self.modes.fault_at_s,
            "last_sample_s": self.last_sample_now_s,
            "state_timeout_s": self.config.state_timeout_s,
            "stop_reason": self.stop_reason,
            "samples": self.samples_recorded,
            "first_sample_now_s": self.first_sample_now_s,
            "state": self.assembler.summary(),
            "secoc": self.security.summary(),
            **self.port.summary(),
            "ignored_frames": self.ignored_frames,
            "stale_at_start": self.stale_at_start,
            "heartbeats_sent": self.heartbeat.sent,
            "heartbeat_sender": "bcm (send_periodic)" if self.heartbeat.bcm else "loop",
            "triggers": dict(self.triggers),
            "neutral_commands": self.neutral_commands,
            "arming_resends": self.arming_resends,
            "limited": self.commands.summary(),
            "limits": {name: getattr(self.limits, name) for name in (
                "traction_min_n", "traction_max_n", "traction_rate_nps", "steering_max_rad",
                "steering_rate_radps")},
            "law_compute_s": self.law_compute_s,
            "latency_ms": self.latency.percentiles(),
            "compute_ms": self.compute.percentiles(),
            "bus_latency_ms": self.bus_latency.percentiles(),
        }


class ControllerTask:
    """The controller node as a task of :class:`hil.common.nodeloop.DeadlineLoop`:
    it waits in ``recv`` until a frame arrives (low latency: the command goes
    out right after the state frame that completes a sample) or until its next
    time-driven duty (heartbeat, timeouts; at most ``max_wait_s`` wall). Every
    wake-up runs the time-driven checks first (after a stall, SIGSTOP or a long
    collection, the state timeout fires before a sample that waited in the
    queue is used), then the frame. A signal starts the stop sequence, a
    latched fault too; the loop ends when the sequence is done."""

    def __init__(self, node: ControllerNode, max_wait_s: float = 0.01,
                 progress: Callable[[float], None] | None = None) -> None:
        self.node = node
        self.max_wait_s = max_wait_s
        self.progress = progress
        self.stopping = False
        self._last_progress = -1.0
        self._clock: Any = None

    def begin(self, loop: Any) -> None:
        """Frames that waited in the bus's queue while the node was built and its
        loop's remedies applied (a collection of the whole heap, mlockall: up to
        a few hundred ms) are dropped, counted: the first sample the law sees
        is one that arrived while the controller listened, not a stale one.
        Then the link is opened (the SecOC challenge), as the embedded engines
        do before their first step."""
        self._clock = loop.clock
        node = self.node
        while True:
            try:
                msg = node.port.bus.recv(timeout=0.0)
            except can.CanError:
                break  # the loop's receive reports it
            if msg is None:
                break
            node.stale_at_start += 1
        node.start(loop.clock.now())  # the SecOC challenge, before the first sample

    @property
    def finished(self) -> bool:
        return self.node.finished

    def on_stop(self, now: float) -> bool:
        if not self.stopping:
            self.stopping = True
            self.node.stop(now, "interrupted (signal)")
        return False  # the stop sequence runs; the loop ends when it is done

    def poll(self, now: float) -> None:
        if self.node.mode == FAULT and not self.stopping:
            self.stopping = True  # latched fault: "fault" heartbeats for a while, then exit
            self.node.stop(now, "fault")

    def next_deadline(self, now: float) -> float:
        deadline = now + self.max_wait_s * getattr(self._clock, "time_scale", 1.0)
        due = self.node.heartbeat.next_due_s
        return deadline if due is None else min(deadline, due)

    def receive(self, timeout_wall_s: float) -> can.Message | None:
        port = self.node.port
        try:
            return port.bus.recv(timeout=timeout_wall_s)
        except can.CanError as exc:
            port.on_receive_error(self._clock.now(), exc)
            time.sleep(timeout_wall_s)  # a failing bus must not turn this loop into a spin
            return None

    def on_frame(self, msg: can.Message, now: float, rx_wall: float) -> bool:
        node = self.node
        node.tick(now)
        samples = node.samples_recorded
        if node.port.accept(msg, now):
            node.handle(msg, now, rx_wall)
        self._report_progress()
        return node.samples_recorded != samples  # a sample answered: slack until the next

    def due(self, now: float, deadline: float) -> None:
        self.node.tick(now)
        self._report_progress()

    def _report_progress(self) -> None:
        if self.progress is not None and self.node.mode == RUNNING:
            t = self.node._scenario_time()
            if t - self._last_progress >= 5.0:
                self._last_progress = t
                self.progress(t)


#: the controller's loop remedies by default: collections in the slack after a
#: sample was answered, the heap frozen after warm-up; no work ahead of a deadline
CONTROLLER_TUNING = LoopTuning(prepare_s=0.0)


def run_realtime(node: ControllerNode, clock: Any, should_stop: Callable[[], bool],
                 max_wait_s: float = 0.01, progress: Callable[[float], None] | None = None,
                 tuning: LoopTuning | None = None,
                 on_ready: Callable[[], None] | None = None) -> dict[str, Any]:
    """The controller's process loop: :class:`ControllerTask` in the one
    deadline loop (:class:`hil.common.nodeloop.DeadlineLoop`). ``should_stop()``
    (Ctrl-C) starts the stop sequence; returns when it is done, with the loop's
    timing report and the distributions behind ``latency_ms`` /
    ``bus_latency_ms`` (``hil timing`` plots them)."""
    loop = DeadlineLoop(clock, node.config.heartbeat_period_s,
                        tuning=tuning or CONTROLLER_TUNING, should_stop=should_stop,
                        on_ready=on_ready)
    report = loop.run(ControllerTask(node, max_wait_s, progress))
    report.update({"cpu_s": report["cpu_thread_s"], "cpu_fraction": report["cpu_thread_fraction"],
                   "latency_histogram": node.latency.histogram(),
                   "bus_latency_histogram": node.bus_latency.histogram()})
    return report
