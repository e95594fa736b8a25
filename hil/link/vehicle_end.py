"""The vehicle end of the link: what the plant emulator and the vehicle gateway
share (the controller cannot tell the two apart).

:class:`VehicleEnd` receives the command messages (class "traction" and
"steering") and the heartbeat (class "heartbeat"), checks every frame (the
codec's ID, DLC, CRC and range checks; E2E validity per message,
:mod:`hil.common.validity`; the actuator's range), supervises the controller
(:class:`hil.link.supervision.HeartbeatSupervisor`: arming, fresh commands, the
latched safe state) and holds the fresh command values; it sends the state
sample (every message of class "state", one alive counter per sample) and the
status message (class "status") when the node says so. What the node does
with the held values (integrate a model, fill a car port's CarControl) and
what it does in the safe state is the node's own business.

With a SecOC key (``VehicleEndConfig.secoc_key``) the link is authenticated
(:mod:`hil.link.secoc`): a command or heartbeat is checked for its MAC and
freshness before anything else looks at it (a refused frame costs no genuine
one: the E2E checks never see it), the state sample goes out with its
authenticator, and the end answers the controller's challenge. A command
older than ``command_max_age_periods`` state periods (its authenticated
freshness names the sample it was computed from) is refused and counted
(``secoc_expired``); ``expired_commands_fault`` in a row while arming or
active is the safe state with fault ``command_expired``.
"""
from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from hil.common.codec import HEARTBEAT_PERIOD_S, STATE_PERIOD_S, STATUS_PERIOD_S, Codec, FrameError
from hil.common.e2e import AliveCounter
from hil.common.validity import (
    IMPLAUSIBLE,
    INVALID,
    OKSOMELOST,
    MessageValidity,
    ValidityConfig,
    usable,
)
from hil.link.controller_end import COMMANDS
from hil.link.secoc import SecOcConfig, VehicleSecurity
from hil.link.supervision import ARMING, PLANNED_STOP, SAFE, HeartbeatSupervisor

if TYPE_CHECKING:
    import can

    from hil.common.port import BusPort
    from hil.common.secoc import SecOcKey

logger = logging.getLogger(__name__)

SATURATE_U16 = 65535


@dataclass(frozen=True)
class VehicleEndConfig:
    state_period_s: float = STATE_PERIOD_S  # state sample cycle (DBC GenMsgCycleTime) [s]
    status_period_s: float = STATUS_PERIOD_S  # status message cycle (DBC) [s]
    heartbeat_period_s: float = HEARTBEAT_PERIOD_S  # expected ControllerHeartbeat cycle (DBC) [s]
    heartbeat_missed_periods: int = 3  # heartbeat lost after this many missed periods [-]
    never_armed_timeout_s: float | None = None  # None: = the heartbeat timeout [s]
    traction_limit_n: float = 20000.0  # |T| the actuator accepts, beyond: rejected "range" [N]
    steering_limit_rad: float = 1.0  # |δ| the actuator accepts [rad]
    # E2E check of the command streams: event-sent, so no timeout; a counter step
    # up to 7 is frames lost (the newest value is what counts), 8..15 is a frame
    # from before (replayed or reordered: WRONGSEQUENCE); more errors than the
    # window allows while arming or active -> safe state (fault command_invalid)
    command_validity: ValidityConfig = ValidityConfig(max_delta_counter=7,
                                                      timeout_periods=None)
    log_interval_s: float = 1.0  # at most one warning per kind and interval [s]
    secoc_key: SecOcKey | None = None  # None: the link is E2E only (not authenticated)
    secoc: SecOcConfig = SecOcConfig()
    # a command computed from a sample sent more than this many state periods ago
    # is refused (counted); ``expired_commands_fault`` of them in a row while
    # arming or active: the safe state, fault command_expired
    command_max_age_periods: int = 3
    expired_commands_fault: int = 3

    @classmethod
    def from_codec(cls, codec: Codec, **overrides: Any) -> VehicleEndConfig:
        """Cycle times from the DBC (the single source); ``overrides`` win."""
        values: dict[str, Any] = {
            "state_period_s": codec.cycle_time_s(codec.messages_of_class("state")[0]),
            "status_period_s": codec.cycle_time_s(codec.messages_of_class("status")[0]),
            "heartbeat_period_s": codec.cycle_time_s(codec.messages_of_class("heartbeat")[0]),
        }
        values.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**values)

    @property
    def heartbeat_timeout_s(self) -> float:
        return self.heartbeat_period_s * self.heartbeat_missed_periods


class VehicleEnd:
    """Commands and heartbeat in (checked, supervised, held); state and status out."""

    def __init__(self, port: BusPort, codec: Codec, config: VehicleEndConfig, start_s: float,
                 on_applied: Callable[[float, str, float], None] | None = None,
                 on_transition: Callable[[float, str], None] | None = None) -> None:
        self.port = port
        self.codec = codec
        self.config = config
        port.know(codec.frame_id(name) for name in codec.message_names)
        self.supervisor = HeartbeatSupervisor(
            start_s, config.heartbeat_period_s, config.heartbeat_missed_periods,
            config.never_armed_timeout_s, commands=COMMANDS)
        self._commands: dict[int, tuple[str, str, float]] = {}  # id -> (command, field, limit)
        limits = {"traction": config.traction_limit_n, "steering": config.steering_limit_rad}
        self.validity: dict[int, MessageValidity] = {}
        for command in COMMANDS:
            name = codec.messages_of_class(command)[0]
            frame_id = codec.frame_id(name)
            self._commands[frame_id] = (command, codec.spec(name).fields[0][0], limits[command])
            self.validity[frame_id] = MessageValidity(name, None, config.command_validity)
        heartbeat = codec.messages_of_class("heartbeat")[0]
        self.heartbeat_id = codec.frame_id(heartbeat)
        self.validity[self.heartbeat_id] = MessageValidity(
            heartbeat, config.heartbeat_period_s,
            ValidityConfig(timeout_periods=config.heartbeat_missed_periods))
        self._state_classes = [codec.spec(n).cls for n in codec.messages_of_class("state")]
        self._status_class = codec.spec(codec.messages_of_class("status")[0]).cls
        # the fresh value of each command (None: nothing fresh since the start,
        # the safe state or the re-arm handshake)
        self.held: dict[str, float | None] = dict.fromkeys(COMMANDS)
        self.sample_counter = AliveCounter()
        self.status_counter = AliveCounter()
        self.ignored_commands = 0  # valid commands while not arming/active
        self.lost_heartbeats = 0  # heartbeats the counter says never arrived
        self.applied_counts = dict.fromkeys(COMMANDS, 0)
        self.state_encode_errors = 0
        self.state_saturations = 0  # state samples sent saturated to the DBC range
        self._on_applied = on_applied
        self._on_transition = on_transition
        self.security = VehicleSecurity(
            codec, config.secoc_key, port, config.secoc,
            max_age_s=config.command_max_age_periods * config.state_period_s)
        auth = codec.secoc_messages("authenticator")[0]
        self._auth_cls = codec.spec(auth).cls
        self.expired_in_a_row = 0

    # ------------------------------------------------------------- rx
    def receive(self, now_s: float) -> int:
        """Drain and handle every frame already received; returns the count."""
        count = 0
        for msg in self.port.receive(now_s):
            self.handle(msg, now_s)
            count += 1
        return count

    def handle(self, msg: can.Message, now_s: float) -> None:
        """Check one received frame and act on it."""
        rejections = self.port.rejections
        try:
            frame = self.codec.decode(msg)
        except FrameError as exc:
            validity = self.validity.get(msg.arbitration_id)
            if validity is not None and exc.reason in ("dlc", "crc", "range"):
                validity.on_error(now_s, exc.reason)
                self._check_command_streams(now_s)
            rejections.reject(exc.reason, msg, now_s, str(exc))
            return
        arbitration_id = msg.arbitration_id
        if arbitration_id == self.security.challenge_id:
            self.security.on_challenge(frame, msg, now_s)
        elif arbitration_id == self.heartbeat_id:
            if not self.security.verify_heartbeat(msg, now_s):
                return
            status = self.validity[arbitration_id].on_frame(now_s, frame.counter)
            if not usable(status):
                rejections.reject("counter_" + status, msg, now_s)
                return
            if status == OKSOMELOST:
                self.lost_heartbeats += 1
            self._transition(now_s, self.supervisor.on_heartbeat(now_s, frame.mode, frame.armed))
        elif arbitration_id in self._commands:
            self._handle_command(frame, msg, now_s)
        else:  # a valid frame this node does not consume (e.g. another plant's state)
            rejections.reject("unexpected_id", msg, now_s, type(frame).__name__)

    def _handle_command(self, frame: Any, msg: can.Message, now_s: float) -> None:
        command, field, limit = self._commands[msg.arbitration_id]
        rejections = self.port.rejections
        expired = self.security.refused["expired"]
        if not self.security.verify_command(msg, now_s):
            if self.security.refused["expired"] > expired:
                self.expired_in_a_row += 1
                if self.expired_in_a_row >= self.config.expired_commands_fault:
                    self.fault(now_s, "command_expired")
            return
        self.expired_in_a_row = 0
        validity = self.validity[msg.arbitration_id]
        value = getattr(frame, field)
        in_range = math.isfinite(value) and abs(value) <= limit
        status = validity.on_frame(now_s, frame.counter, plausible=in_range)
        if not usable(status):
            if status == IMPLAUSIBLE:  # the counter was fine, the value is not
                rejections.reject("range" if math.isfinite(value) else "nan", msg, now_s,
                                  f"{command}={value} beyond ±{limit}")
            else:
                rejections.reject("counter_" + status, msg, now_s)
            self._check_command_streams(now_s)
            return
        if not self.supervisor.accepts_commands:
            self.ignored_commands += 1
            self.port.log.warning("ignored", now_s, "%s ignores %s command: supervision state "
                                  "%s (fault %s)", self.port.node, command,
                                  self.supervisor.state, self.supervisor.fault)
            return
        self.held[command] = value
        self.applied_counts[command] += 1
        if self._on_applied is not None:
            self._on_applied(now_s, command, value)
        self._transition(now_s, self.supervisor.on_command(now_s, command))

    def _check_command_streams(self, now_s: float) -> None:
        if any(self.validity[i].state == INVALID for i in self._commands):
            self.fault(now_s, "command_invalid")

    def fault(self, now_s: float, reason: str) -> None:
        """A fault the node found (e.g. its car went off): the safe state while
        arming or active (``reason`` is a PlantStatus.Fault value)."""
        self._transition(now_s, self.supervisor.on_fault(now_s, reason))

    def supervise(self, now_s: float) -> None:
        """The time-driven checks: heartbeat timeout, never armed, no command, and
        this node's own bus (bus-off, error-passive, interface down: the safe
        state, fault bus_fault; the controller cannot be heard reliably)."""
        self.validity[self.heartbeat_id].poll(now_s)
        self.security.tick(now_s)
        self._transition(now_s, self.supervisor.check_timeouts(now_s))
        self.port.tick(now_s)
        if not self.port.health.usable:
            self.fault(now_s, "bus_fault")

    def _transition(self, now_s: float, entered: str | None) -> None:
        """Entering the safe state or the re-arm handshake clears the held
        commands (nothing from before is ever re-applied); the handshake also
        forgets the command counters, so a restarted controller's first frames
        (counter 0) are accepted."""
        if entered is None:
            return
        if entered in (SAFE, ARMING):
            self.held = dict.fromkeys(COMMANDS)
        if entered == ARMING:
            for frame_id in self._commands:
                self.validity[frame_id].reset()
        sup = self.supervisor
        if entered == SAFE and sup.fault == PLANNED_STOP:
            # the controller's own stop sequence (end of run, Ctrl-C): expected, not a fault
            logger.info("%s stopped at t=%.3f s: the controller's planned stop (safe state "
                        "until the controller re-arms)", self.port.node, now_s)
        elif entered == SAFE:
            logger.warning("%s SAFE STATE at t=%.3f s: fault %s, until the controller re-arms",
                           self.port.node, now_s, sup.fault)
        else:
            logger.info("%s supervision %s at t=%.3f s", self.port.node, entered, now_s)
        if self._on_transition is not None:
            self._on_transition(now_s, entered)

    # --------------------------------------------------------- queries
    @property
    def commands_applied(self) -> bool:
        return self.supervisor.commands_applied

    @property
    def safe_outputs(self) -> bool:
        return self.supervisor.safe_outputs

    @property
    def held_traction_n(self) -> float | None:
        return self.held["traction"]

    @property
    def held_steering_rad(self) -> float | None:
        return self.held["steering"]

    # ------------------------------------------------------------- tx
    def send_state(self, now_s: float, state: tuple[float, ...]) -> None:
        """One state sample (x, y, ψ, u, v, r) as every state message, one counter;
        a value beyond the DBC range is sent saturated (a sensor saturates)."""
        values = dict(zip(("x_m", "y_m", "psi_rad", "u_mps", "v_mps", "r_radps"), state))
        counter = self.sample_counter.next()
        frames = [cls(**{f: values[f] for f in cls._fields if f != "counter"}, counter=counter)
                  for cls in self._state_classes]
        saturated = [self.codec.saturate(frame) for frame in frames]
        if any(a is not b for a, b in zip(saturated, frames)):
            self.state_saturations += 1
            self.port.log.warning("state_saturated", now_s, "%s state beyond the DBC range, "
                                  "sent saturated: %s", self.port.node, saturated)
        try:
            messages = [self.codec.encode(frame) for frame in saturated]
        except FrameError as exc:
            self.state_encode_errors += 1
            self.port.log.warning("state_encode", now_s, "%s state not encodable (%s): %s; state "
                                  "frames not sent", self.port.node, exc.reason, exc)
            return
        auth = self.security.seal_sample(
            messages, self.codec.encode(self._auth_cls(counter=counter)), now_s)
        for msg in messages + ([auth] if auth is not None else []):
            self.port.send(msg, now_s)

    def send_status(self, now_s: float, overruns: int = 0) -> None:
        sup = self.supervisor
        self.port.send(self.codec.encode(self._status_class(
            safe_state=sup.safe_state, supervision=sup.state, fault=sup.fault,
            rejected_frames=min(self.port.rejections.total, SATURATE_U16),
            overruns=min(overruns, SATURATE_U16), counter=self.status_counter.next())), now_s)

    def summary(self) -> dict[str, Any]:
        sup = self.supervisor
        return {
            **self.port.summary(),
            "ignored_commands": self.ignored_commands,
            "lost_heartbeats": self.lost_heartbeats,
            "applied_commands": dict(self.applied_counts),
            "state_encode_errors": self.state_encode_errors,
            "state_saturations": self.state_saturations,
            "secoc": self.security.summary(),
            "validity": {self.codec.name_of(i): v.summary() for i, v in self.validity.items()},
            "supervision": {
                "state": sup.state,
                "fault": sup.fault,
                "heartbeats": sup.heartbeats,
                "last_heartbeat_s": sup.last_heartbeat_s,
                "timeout_s": sup.timeout_s,
                "transitions": [list(item) for item in sup.transitions],
            },
        }
