"""The controller end of the link: the parts a controller node is built from.

* :class:`StateAssembler` turns the state messages (every message of class
  "state" in the DBC: PlantPose + PlantMotion, sharing one alive counter per
  sample) into checked state samples: E2E validity per message
  (:mod:`hil.common.validity`), pairing by counter, ψ unwrapping, then the
  sample's own counter continuity and physics (:mod:`hil.link.safety`). Only a
  sample that passes every check reaches the law.
* :class:`CommandSender` sends the command messages (class "traction" and
  "steering"): saturation and rate limit, one alive counter per message,
  encode, send.
* :class:`HeartbeatSender` sends ControllerHeartbeat on its absolute schedule
  (from the loop, or handed to ``send_periodic``: the kernel's broadcast
  manager on SocketCAN) and at once on a mode change.

With a SecOC key (:class:`hil.link.secoc.ControllerSecurity`) the state
frames of a sample count only once its authenticator (PlantStateAuth)
verifies them: until then they are candidates (a few per message and sample),
not seen by the E2E checks, so a forged or replayed frame costs no genuine
one; commands and heartbeats go out sealed, each command bound to the sample
it was computed from.
"""
from __future__ import annotations

import logging
import math
from typing import TYPE_CHECKING, Any, NamedTuple

from hil.common.codec import Codec, FrameError, unwrap_angle
from hil.common.e2e import AliveCounter
from hil.common.validity import INITIAL, OK, OKSOMELOST, MessageValidity, ValidityConfig, usable
from hil.link.safety import (
    CommandLimiter,
    CommandLimits,
    Plausibility,
    StateSample,
    implausibility,
    static_implausibility,
)

if TYPE_CHECKING:
    import can

    from hil.common.port import BusPort
    from hil.link.secoc import ControllerSecurity

logger = logging.getLogger(__name__)

COMMANDS = ("traction", "steering")  # the message classes of the command messages
STATE_FIELDS = StateSample._fields  # what a state sample is made of (x, y, ψ, u, v, r)
VELOCITY_FIELDS = ("u_mps", "v_mps", "r_radps")  # may saturate at their DBC range


class Sample(NamedTuple):
    """A checked state sample, ready for the law."""

    counter: int  # alive counter of the sample
    periods: int  # sample periods since the previous delivered sample (1 without loss)
    state: StateSample  # ψ unwrapped
    rx_wall_s: float  # wall time the sample was complete (latency statistics) [s]
    fv: int | None = None  # its SecOC freshness (the vehicle end's sample count)


class StateAssembler:
    """State messages in, checked samples out (see module doc).

    Sample-level rules: the first sample after start or :meth:`reset` is
    delivered on the checks of one sample (finite, in range); every later one
    only if it directly follows (counter + 1) a sample that passed those checks
    and is consistent with it (:func:`hil.link.safety.implausibility`). A sample
    after lost ones, or one that fails the consistency check, is not delivered
    but becomes the reference for the next. So no bound grows with a counter
    gap, and a single forged sample never reaches the law.
    """

    def __init__(self, codec: Codec, rules: Plausibility, *, timeout_s: float,
                 initial_psi_rad: float | None = None,
                 sample_validity: ValidityConfig | None = None,
                 security: ControllerSecurity | None = None) -> None:
        self.codec = codec
        self.rules = rules
        names = codec.messages_of_class("state")
        if not names:
            raise ValueError("the DBC has no message of class 'state'")
        self.message_names = names
        self.ids = {codec.frame_id(name): name for name in names}
        self._field_of: dict[str, tuple[str, ...]] = {}
        self._limits: dict[str, tuple[float, float]] = {}
        for name in names:
            fields = tuple(field for field, _, _ in codec.spec(name).fields)
            self._field_of[name] = fields
            for field in fields:
                if field in VELOCITY_FIELDS:
                    self._limits[field] = codec.limits(name, field)
        missing = set(STATE_FIELDS) - {f for fields in self._field_of.values() for f in fields}
        if missing:
            raise ValueError(f"the state messages {names} lack the fields {sorted(missing)}")
        cycle = codec.cycle_time_s(names[0])
        if cycle is None:
            raise ValueError(f"{names[0]} has no cycle time in the DBC")
        self.sample_period_s = cycle
        timeout_periods = max(timeout_s / cycle, 1.0)
        message_config = ValidityConfig(timeout_periods=timeout_periods)
        self.validity = {name: MessageValidity(name, cycle, message_config) for name in names}
        self.samples = MessageValidity("state sample", cycle,
                                       sample_validity or ValidityConfig(
                                           timeout_periods=timeout_periods))
        self.initial_psi_rad = initial_psi_rad
        self.rejected: dict[str, int] = {}
        self.lost_samples = 0  # samples the counters say were never complete
        self.delivered = 0
        self.pairs = 0  # complete samples (before the sample checks)
        self._parts: dict[str, tuple[Any, float]] = {}  # name -> (frame, rx wall time)
        self._parts_counter: int | None = None
        self._reference: StateSample | None = None
        self._reference_saturated: frozenset[str] = frozenset()
        self._last_psi: float | None = None
        self._last_delivered_counter: int | None = None
        self.security = security
        self._secured = security is not None and security.authenticated
        if security is not None and security.authenticated:
            self.ids[security.auth_id] = security.auth_name
        # authenticated: counter -> message name -> [(frame, msg, rx wall time)]
        self._candidates: dict[int, dict[str, list[tuple[Any, can.Message, float]]]] = {}

    def reset(self) -> None:
        """Forget the references (a re-arm): the next sample is a first sample.
        The unwrapped heading keeps its branch (the vehicle did not jump)."""
        for validity in self.validity.values():
            validity.reset()
        self.samples.reset()
        self._parts, self._parts_counter = {}, None
        self._reference = None
        self._last_delivered_counter = None
        self._candidates = {}

    def _reject(self, reason: str) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1

    def on_error(self, now_s: float, arbitration_id: int, reason: str) -> None:
        """A frame with a state message's ID failed the codec's checks."""
        name = self.ids.get(arbitration_id)
        if name in self.validity:  # not the authenticator: it has no E2E window of its own
            self.validity[name].on_error(now_s, reason)
        self._reject(reason)

    def check_timeouts(self, now_s: float) -> None:
        for validity in self.validity.values():
            validity.poll(now_s)
        self.samples.poll(now_s)

    @property
    def valid(self) -> bool:
        """The sample stream is healthy (E2E window state machine VALID)."""
        return self.samples.valid

    def on_frame(self, now_s: float, name: str, frame: Any, rx_wall_s: float,
                 msg: can.Message | None = None) -> Sample | None:
        """One decoded state message (or, authenticated, the authenticator); the
        sample when this frame completes a checked one."""
        if self._secured:
            assert msg is not None, "authenticated: the raw frame comes along (its MAC)"
            return self._on_secured(now_s, name, frame, rx_wall_s, msg)
        return self._on_checked(now_s, name, frame, rx_wall_s)

    def _on_secured(self, now_s: float, name: str, frame: Any, rx_wall_s: float,
                    msg: can.Message) -> Sample | None:
        security = self.security
        assert security is not None, "only when secured"
        counter = frame.counter
        if name != security.auth_name:
            parts = self._candidates.get(counter)
            if parts is None:
                parts = self._candidates[counter] = {}
                while len(self._candidates) > 2:  # this sample and the one before
                    del self._candidates[next(iter(self._candidates))]
            kept = parts.setdefault(name, [])
            if len(kept) >= security.config.max_candidates:
                security.refuse("candidates_full", msg, now_s)
                return None
            kept.append((frame, msg, rx_wall_s))
            return None
        parts = self._candidates.get(counter, {})
        if any(not parts.get(n) for n in self.message_names):
            self._reject("authenticator_without_sample")
            return None
        result = security.verify_sample(
            msg, [[m for _, m, _ in parts[n]] for n in self.message_names], now_s)
        if result is None:
            return None  # refused and counted; the candidates wait for a genuine one
        fv, chosen = result
        del self._candidates[counter]
        sample = None
        for part_name, part_msg in zip(self.message_names, chosen):
            part_frame, _, rx = next(c for c in parts[part_name] if c[1] is part_msg)
            sample = self._on_checked(now_s, part_name, part_frame, max(rx, rx_wall_s))
        if sample is not None:
            sample = sample._replace(fv=fv)
            security.sample_fv = fv
        return sample

    def _on_checked(self, now_s: float, name: str, frame: Any, rx_wall_s: float
                    ) -> Sample | None:
        """A state message that may be used (authenticated if the link is)."""
        status = self.validity[name].on_frame(now_s, frame.counter)
        if not usable(status):
            self._reject("counter_" + status)
            return None
        if frame.counter != self._parts_counter:
            self._parts, self._parts_counter = {}, frame.counter  # older parts are stale
        self._parts[name] = (frame, rx_wall_s)
        if len(self._parts) < len(self.message_names):
            return None
        parts, counter = self._parts, frame.counter
        self._parts, self._parts_counter = {}, None
        self.pairs += 1
        return self._check(now_s, counter, {n: f for n, (f, _) in parts.items()},
                           max(rx for _, rx in parts.values()))

    def _check(self, now_s: float, counter: int, parts: dict[str, Any],
               rx_wall_s: float) -> Sample | None:
        values = {field: getattr(parts[name], field)
                  for name in self.message_names for field in self._field_of[name]}
        wrapped = values["psi_rad"]
        if math.isfinite(wrapped):
            hint = self._last_psi if self._last_psi is not None else (
                self.initial_psi_rad if self.initial_psi_rad is not None else wrapped)
            values["psi_rad"] = unwrap_angle(hint, wrapped)
        state = StateSample(*(values[field] for field in STATE_FIELDS))
        saturated = frozenset(field for field, (low, high) in self._limits.items()
                              if values[field] <= low or values[field] >= high)
        why = static_implausibility(state, self.rules)
        if why is not None:
            self.samples.on_frame(now_s, counter, plausible=False)
            self._reject(why)
            return None
        status = self.samples.classify(counter)
        first = self._reference is None
        if status == OK:
            why = implausibility(self._reference, state, self.rules,
                                 saturated | self._reference_saturated)
        elif not (status == INITIAL and first):
            # after lost samples (or a new sequence): a reference, not delivered
            why = "sample_after_gap" if status in (OKSOMELOST, INITIAL) else "sample_" + status
            reference_counter = self.samples.reference_counter
            if status == OKSOMELOST and reference_counter is not None:
                self.lost_samples += (counter - reference_counter) % 16 - 1
        self._reference, self._reference_saturated = state, saturated
        self._last_psi = state.psi_rad
        self.samples.on_frame(now_s, counter, plausible=status != OK or why is None)
        if why is not None:
            self._reject(why)
            return None
        last = self._last_delivered_counter
        periods = 1 if last is None else (counter - last) % 16
        self._last_delivered_counter = counter
        self.delivered += 1
        return Sample(counter, periods, state, rx_wall_s)

    def summary(self) -> dict[str, Any]:
        return {"pairs": self.pairs, "delivered": self.delivered,
                "lost_samples": self.lost_samples, "rejected": dict(sorted(self.rejected.items())),
                "stream": self.samples.summary(),
                "messages": {name: v.summary() for name, v in self.validity.items()}}


class SentCommand(NamedTuple):
    command: str  # "traction" | "steering"
    value: float  # the value the frame carries (limited, on the DBC's grid) [N or rad]
    counter: int  # its alive counter


class EncodeFailed(RuntimeError):
    """A command value the DBC cannot carry (after the limits: a bug)."""


class CommandSender:
    """Limits, alive counters, encoding and sending of the command messages."""

    def __init__(self, codec: Codec, port: BusPort, limits: CommandLimits,
                 security: ControllerSecurity | None = None) -> None:
        self.port = port
        self.security = security
        port.know(codec.frame_id(name) for name in codec.message_names)
        self._message: dict[str, tuple[type, str]] = {}
        for command in COMMANDS:
            names = codec.messages_of_class(command)
            if len(names) != 1 or len(codec.spec(names[0]).fields) != 1:
                raise ValueError(f"the DBC needs exactly one message of class {command!r} "
                                 "with one value field")
            spec = codec.spec(names[0])
            self._message[command] = (spec.cls, spec.fields[0][0])
        self._grid = {command: codec.signal_spec(codec.messages_of_class(command)[0],
                                                 self._message[command][1])
                      for command in COMMANDS}
        self.limits = limits.within(
            (self._grid["traction"].minimum, self._grid["traction"].maximum),
            (self._grid["steering"].minimum, self._grid["steering"].maximum))
        self.limiter = CommandLimiter(self.limits)
        self.codec = codec
        self.counters = {command: AliveCounter() for command in COMMANDS}

    def _send(self, command: str, value: float, now_s: float) -> SentCommand | None:
        cls, field = self._message[command]
        counter = self.counters[command]
        try:
            frame = cls(**{field: value, "counter": counter.peek})
            msg = self.codec.encode(frame)
        except FrameError as exc:
            raise EncodeFailed(f"cannot encode {command}={value!r}: {exc}") from exc
        if self.security is not None and not self.security.seal_command(msg):
            return None  # no sample to bind it to (counted by the security)
        sent_counter = counter.next()  # a failed send costs a counter value: a lost frame
        if not self.port.send(msg, now_s):
            return None
        # what the frame carries (the DBC's grid), i.e. what the actuator holds
        return SentCommand(command, self._grid[command].quantise(value), sent_counter)

    def send(self, command: str, value: float, t_s: float, now_s: float,
             dt_first_s: float) -> SentCommand | None:
        """Limit and send one command value; None if the bus refused it."""
        sent = self._send(command, self.limiter.limit(command, value, t_s, dt_first_s), now_s)
        if sent is not None:
            self.limiter.commit(command, sent.value, t_s)
        return sent

    def send_neutral(self, t_s: float, now_s: float) -> SentCommand | None:
        """The last command of a stop or fault: T = 0 N, not rate-limited (δ stays held)."""
        sent = self._send("traction", 0.0, now_s)
        if sent is not None:
            self.limiter.commit("traction", sent.value, t_s)
        return sent

    def reset(self) -> None:
        """A re-arm: the limiter forgets what was sent before."""
        self.limiter.reset()

    def summary(self) -> dict[str, Any]:
        return {"saturated": dict(self.limiter.saturated),
                "rate_limited": dict(self.limiter.rate_limited)}


class HeartbeatSender:
    """ControllerHeartbeat on an absolute schedule, and at once on a mode change."""

    def __init__(self, codec: Codec, port: BusPort, period_s: float, trigger_mode: str, *,
                 bcm: bool = False, time_scale: float = 1.0,
                 security: ControllerSecurity | None = None) -> None:
        names = codec.messages_of_class("heartbeat")
        if len(names) != 1:
            raise ValueError("the DBC needs exactly one message of class 'heartbeat'")
        self.cls = codec.spec(names[0]).cls
        if bcm and security is not None and security.authenticated:
            raise ValueError("the broadcast manager repeats 16 fixed heartbeat frames: they "
                             "cannot carry fresh SecOC MACs (use the loop's heartbeat)")
        self.security = security
        self.held_back = 0  # heartbeats not sent: no SecOC session yet
        self.codec = codec
        self.port = port
        self.period_s = period_s
        self.trigger_mode = trigger_mode
        self.bcm = bcm
        self.time_scale = time_scale
        self.counter = AliveCounter()
        self.next_due_s: float | None = None
        self.sent = 0  # frames sent from the loop, or BCM updates
        self._task: Any = None

    def _frame(self, mode: str, armed: bool, counter: int) -> can.Message:
        return self.codec.encode(self.cls(mode=mode, armed=armed,
                                          trigger_mode=self.trigger_mode, counter=counter))

    def _sealed(self, mode: str, armed: bool) -> can.Message | None:
        msg = self._frame(mode, armed, self.counter.peek)
        if self.security is not None and not self.security.seal_heartbeat(msg):
            self.held_back += 1
            return None
        self.counter.next()
        return msg

    def send(self, now_s: float, mode: str, armed: bool) -> None:
        """Send now (a mode change, or a due heartbeat)."""
        if self.bcm:
            frames = [self._frame(mode, armed, counter) for counter in range(16)]
            if self._task is None:
                self._task = self.port.bus.send_periodic(frames, self.period_s / self.time_scale)
                logger.info("heartbeat via %s", type(self._task).__name__)
            else:
                self._task.modify_data(frames)
            self.sent += 1
        else:
            msg = self._sealed(mode, armed)
            if msg is not None and self.port.send(msg, now_s):
                self.sent += 1
        if self.next_due_s is None:
            self.next_due_s = now_s + self.period_s

    def tick(self, now_s: float, mode: str, armed: bool) -> None:
        """The periodic duty: send when due (the BCM sends by itself), keeping
        the absolute schedule; a long stall skips the missed slots."""
        if self.next_due_s is not None and now_s < self.next_due_s - 1e-9:
            return
        if self.next_due_s is None or not self.bcm or self._task is None:
            self.send(now_s, mode, armed)
        due = self.next_due_s
        assert due is not None, "send() schedules the next one"
        while due <= now_s + 1e-9:
            due += self.period_s
        self.next_due_s = due

    def stop(self) -> None:
        if self._task is not None:
            self._task.stop()
            self._task = None
