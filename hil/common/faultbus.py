"""A python-can bus wrapper that injects faults, seeded and reproducible.

``FaultInjectingBus(bus, spec, clock, seed)`` is a :class:`can.BusABC`: a node
uses it as its bus (``send``, ``recv``, ``send_periodic``, ``shutdown``,
``state``, ``filters``, ``channel_info``) and the wrapper lies to the node
about the bus, as the spec says. It owns the wrapped bus (``shutdown`` closes
it). Grammar, semantics and what each fault stands for: docs/reliability.md,
"Fault injection"; in short::

    spec  := item ("," item)*
    item  := [("tx"|"rx") ":"] key "=" value ("@" qualifier)*
    drop=P  corrupt=P  duplicate=P  reorder=P      P: 0.05 or 5%   (default tx:)
    delay=D  jitter=D                              D: 2ms, 0.5s, 250us (default tx:)
    enobufs=P | enobufs=T+L                        send raises ENOBUFS (tx only)
    babble=ID@SHARE                                e.g. 0x000@30% (rx only)
    busoff=T+L  passive=T+L  down=T+L              windows: start + length, e.g. 2s+0.5s
    qualifier := ID | ID-ID | T+L                  CAN ID filter, time window

Time. The wrapper's time is ``clock.now()`` read at every ``send``/``recv``
call, and at least the ``now`` of the last explicit ``pump(now)`` (for the
embedded runner, whose simulated time is a loop variable). A frame held by a
delay is released by the first send/recv/pump whose time is >= its due time
(minus 1 ns of float rounding). The clock never goes back here: a smaller
time than already seen is taken as the time already seen.

Reproducibility. Every rule draws from its own ``random.Random``, seeded with
the string ``f"faultbus/{seed}/{name}/{n}"`` where ``name`` is the rule without
its value (``FaultRule.stream_name``, e.g. ``tx:drop@0x0C8`` for
``tx:drop=0.05@0x0C8``) and ``n`` counts earlier rules of the same name:
adding a rule never changes another rule's draws, and changing only a
probability keeps the draws.
Draws, per frame that a rule matches (direction, ID filter, window):

* drop / corrupt / duplicate / reorder / enobufs: exactly one
  ``rng.random()``; the rule fires if it is < P (so the frames dropped at
  P = 0.01 are a subset of those dropped at P = 0.05, same seed). Every
  matching rule draws, whatever earlier rules did to the frame.
* corrupt, when it fires on a frame with data: one more draw from the rule's
  second stream (``.../param``): ``randrange(8 * dlc)``, the bit to flip
  (byte ``b // 8``, bit ``b % 8``). A single flipped bit always fails the E2E
  CRC-8 (any CRC detects every single-bit error).
* jitter: one ``rng.random()``, the frame waits ``u * D`` more.
* delay, babble, windows: no draws.

Frame faults are applied in the stage order drop, corrupt, duplicate,
delay/jitter, reorder. Error frames are never touched by frame faults.
Refused sends (down, bus-off, ENOBUFS) raise before the frame rules see the
frame: they consume no frame-rule draws.

Thread safety: one lock around all state (the ``send_periodic`` thread and the
node's loop may call at once); a blocking ``recv`` waits outside the lock.
With a periodic task running, the interleaving of its frames with the node's
depends on thread timing, and so do the draws: reproducibility holds for the
calls as they happened, which threads do not repeat.
"""
from __future__ import annotations

import copy
import errno
import heapq
import itertools
import logging
import math
import os
import random
import re
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from decimal import Decimal, InvalidOperation
from typing import Any

import can
from can.broadcastmanager import CyclicSendTaskABC, ThreadBasedCyclicSendTask

from hil.common import buserrors as be
from hil.common.clock import SimulatedClock
from hil.common.errors import UsageError
from hil.common.framelen import frame_length
from hil.common.ratelimit import RateLimitedLog

logger = logging.getLogger(__name__)

TX, RX = "tx", "rx"
DUE_EPS_S = 1e-9  # float rounding of sums of millisecond steps
REORDER_MAX_HOLD_S = 0.01  # a frame held for reordering waits at most this for a successor [s]
MAX_DELAY_S = 10.0  # longer "delays" are outages: use a window
MAX_BABBLE_BACKLOG = 10_000  # babble frames generated at most per pump (a node that stalls)
BABBLE_DATA = bytes(8)  # payload of a babbling node's frames
DEFAULT_BITRATE = 500_000  # [bit/s], the project's report bitrate

FRAME_KINDS = ("drop", "corrupt", "duplicate", "delay", "jitter", "reorder")  # stage order
PROBABILITY_KINDS = ("drop", "corrupt", "duplicate", "reorder", "enobufs")
DURATION_KINDS = ("delay", "jitter")
WINDOW_KINDS = ("busoff", "passive", "down")
KINDS = (*FRAME_KINDS, "enobufs", "babble", *WINDOW_KINDS)
MAX_ID = 0x1FFFFFFF
STANDARD_ID_MAX = 0x7FF


class FaultSpecError(UsageError):
    """A ``--fault`` spec that cannot be parsed (one-line message)."""


# ================================================================= the spec
@dataclass(frozen=True)
class Window:
    """``start_s <= t < start_s + length_s`` (times in the wrapper's clock) [s]."""

    start_s: float
    length_s: float

    @property
    def end_s(self) -> float:
        return self.start_s + self.length_s

    def active(self, t: float) -> bool:
        return self.start_s - DUE_EPS_S <= t < self.end_s - DUE_EPS_S

    def __str__(self) -> str:
        return f"{_format_duration(self.start_s)}+{_format_duration(self.length_s)}"


@dataclass(frozen=True)
class IdRange:
    low: int
    high: int

    def __contains__(self, arbitration_id: int) -> bool:
        return self.low <= arbitration_id <= self.high

    def __str__(self) -> str:
        text = _format_id(self.low)
        return text if self.high == self.low else f"{text}-{_format_id(self.high)}"


@dataclass(frozen=True)
class FaultRule:
    """One item of a spec. ``value``: probability, duration [s] or babble share."""

    kind: str
    direction: str | None  # "tx" / "rx"; None for the window kinds (the whole node)
    value: float
    ids: IdRange | None = None
    window: Window | None = None
    babble_id: int | None = None

    def matches(self, arbitration_id: int, t: float) -> bool:
        return ((self.ids is None or arbitration_id in self.ids)
                and (self.window is None or self.window.active(t)))

    @property
    def stream_name(self) -> str:
        """The rule without its value (``tx:drop@0x0C8``): names its random stream,
        so the same seed gives the same draws at every probability."""
        text = f"{self.direction}:{self.kind}" if self.direction is not None else self.kind
        if self.ids is not None:
            text += f"@{self.ids}"
        if self.window is not None:
            text += f"@{self.window}"
        return text

    def __str__(self) -> str:
        prefix = f"{self.direction}:" if self.direction is not None else ""
        if self.kind in WINDOW_KINDS:
            return f"{self.kind}={self.window}"
        if self.kind == "babble" and self.babble_id is not None:
            value = f"{_format_id(self.babble_id)}@{_format_percent(self.value)}"
        elif self.kind in DURATION_KINDS:
            value = _format_duration(self.value)
        else:
            value = repr(self.value)
        text = f"{prefix}{self.kind}={value}"
        if self.ids is not None:
            text += f"@{self.ids}"
        if self.window is not None:
            text += f"@{self.window}"
        return text


@dataclass(frozen=True)
class FaultSpec:
    rules: tuple[FaultRule, ...] = ()

    def __str__(self) -> str:
        return ",".join(str(rule) for rule in self.rules)

    def __bool__(self) -> bool:
        return bool(self.rules)

    def of_kind(self, *kinds: str) -> list[FaultRule]:
        return [rule for rule in self.rules if rule.kind in kinds]


_NUMBER = r"(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_NUMBER_RE = re.compile(_NUMBER)
_DURATION_RE = re.compile(rf"({_NUMBER})(s|ms|us|µs)")
_ITEM_RE = re.compile(r"(?:(tx|rx):)?([a-z_]+)=(.*)")
_UNIT_SCALE = {"s": Decimal(1), "ms": Decimal("0.001"), "us": Decimal("0.000001"),
               "µs": Decimal("0.000001")}


def parse_fault_spec(text: str | None) -> FaultSpec:
    """Parse a ``--fault`` spec; raises :class:`FaultSpecError` (one line) on a bad one.

    An empty or None spec injects nothing."""
    if text is None:
        return FaultSpec()
    if not isinstance(text, str):
        raise FaultSpecError(f"bad fault spec: a string is needed, got {type(text).__name__}")
    rules: list[FaultRule] = []
    for raw in text.split(","):
        item = raw.strip()
        if not item:
            if text.strip():
                raise FaultSpecError(f"bad fault spec {_show(text)}: empty item (two commas?)")
            continue
        try:
            rules.append(_parse_item(item))
        except FaultSpecError as exc:
            raise FaultSpecError(f"bad fault item {_show(item)}: {exc}") from None
    _check_windows_disjoint(rules)
    return FaultSpec(tuple(rules))


def fault_spec_type(text: str) -> FaultSpec:
    """``argparse`` ``type=`` for a ``--fault`` option: argparse shows the
    one-line reason (it would hide a plain ValueError's message)."""
    import argparse

    try:
        return parse_fault_spec(text)
    except FaultSpecError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _show(text: str) -> str:
    """repr, shortened, never multi-line (the error stays one line)."""
    shown = repr(text)
    return shown if len(shown) <= 80 else shown[:77] + "...'"


def _parse_item(item: str) -> FaultRule:
    match = _ITEM_RE.fullmatch(item)
    if match is None:
        raise FaultSpecError("expected [tx:|rx:]key=value, e.g. drop=0.05 or rx:delay=2ms")
    direction, kind, value = match.groups()
    if kind not in KINDS:
        raise FaultSpecError(f"unknown key {kind!r}; known: {', '.join(KINDS)}")
    if not value:
        raise FaultSpecError("missing value")
    parts = value.split("@")
    if kind in WINDOW_KINDS:
        if direction is not None:
            raise FaultSpecError(f"{kind} is a state of the whole node: no tx:/rx: prefix")
        if len(parts) > 1:
            raise FaultSpecError(f"{kind} takes a window only (start+length, e.g. 2s+0.5s), "
                                 "no ID filter")
        return FaultRule(kind, None, 1.0, window=_parse_window(parts[0]))
    if kind == "babble":
        if direction == TX:
            raise FaultSpecError("babble injects received frames: rx only")
        if len(parts) < 2:
            raise FaultSpecError("babble needs ID@SHARE, e.g. babble=0x000@30%")
        babble_id = _parse_id(parts[0])
        share = _parse_probability(parts[1], what="share")
        if share <= 0.0:
            raise FaultSpecError("babble share must be above 0")
        ids, window = _parse_qualifiers(parts[2:], allow_ids=False)
        return FaultRule(kind, RX, share, window=window, babble_id=babble_id)
    if kind == "enobufs" and direction == RX:
        raise FaultSpecError("enobufs is a send error: tx only")
    direction = direction or TX
    head, qualifiers = parts[0], parts[1:]
    if kind in DURATION_KINDS:
        amount = _parse_duration(head)
        if amount > MAX_DELAY_S:
            raise FaultSpecError(f"{kind} {head} is above {MAX_DELAY_S:g} s: use a window "
                                 "fault (down=, busoff=) for an outage")
    elif kind == "enobufs" and "+" in head:
        amount = 1.0
        qualifiers = [head, *qualifiers]
    else:
        amount = _parse_probability(head)
    ids, window = _parse_qualifiers(qualifiers, allow_ids=True)
    return FaultRule(kind, direction, amount, ids=ids, window=window)


def _parse_qualifiers(qualifiers: list[str], allow_ids: bool
                      ) -> tuple[IdRange | None, Window | None]:
    ids = window = None
    for qualifier in qualifiers:
        if "+" in qualifier:
            if window is not None:
                raise FaultSpecError("more than one time window")
            window = _parse_window(qualifier)
        else:
            if not allow_ids:
                raise FaultSpecError(f"unexpected qualifier {qualifier!r} (a window is "
                                     "start+length)")
            if ids is not None:
                raise FaultSpecError("more than one ID filter (give one rule per ID, or a "
                                     "range 0x0C8-0x0C9)")
            ids = _parse_ids(qualifier)
    return ids, window


def _parse_number(text: str, what: str) -> Decimal:
    if not _NUMBER_RE.fullmatch(text):
        raise FaultSpecError(f"bad {what} {text!r}")
    try:
        return Decimal(text)
    except InvalidOperation:  # pragma: no cover - the regex admits only numbers
        raise FaultSpecError(f"bad {what} {text!r}") from None


def _parse_probability(text: str, what: str = "probability") -> float:
    if text.endswith("%"):
        number = _parse_number(text[:-1], what)
        if number > 100:
            raise FaultSpecError(f"{what} {text} is outside [0, 100%]")
        return float(number / 100)
    number = _parse_number(text, what)
    if number > 1:
        raise FaultSpecError(f"{what} {text} is outside [0, 1] (write 5% or 0.05)")
    return float(number)


def _parse_duration(text: str) -> float:
    match = _DURATION_RE.fullmatch(text)
    if match is None:
        if _NUMBER_RE.fullmatch(text):
            raise FaultSpecError(f"duration {text!r} needs a unit (s, ms or us)")
        raise FaultSpecError(f"bad duration {text!r} (a number with unit s, ms or us)")
    number, unit = match.groups()
    return float(Decimal(number) * _UNIT_SCALE[unit])


def _parse_window(text: str) -> Window:
    pieces = text.split("+")
    if len(pieces) != 2:
        raise FaultSpecError(f"bad window {text!r}: start+length, e.g. 2s+0.5s")
    start, length = (_parse_duration(piece) for piece in pieces)
    if length <= 0.0:
        raise FaultSpecError(f"window {text!r} has no length")
    return Window(start, length)


def _parse_id(text: str) -> int:
    try:
        if re.fullmatch(r"0[xX][0-9a-fA-F]+", text):
            value = int(text, 16)
        elif re.fullmatch(r"\d+", text):
            value = int(text)
        else:
            raise ValueError
    except ValueError:
        raise FaultSpecError(f"bad CAN ID {text!r} (hex 0x0C8 or decimal 200)") from None
    if value > MAX_ID:
        raise FaultSpecError(f"CAN ID {text} is above 0x1FFFFFFF (29 bits)")
    return value


def _parse_ids(text: str) -> IdRange:
    if "-" in text:
        low_text, _, high_text = text.partition("-")
        low, high = _parse_id(low_text), _parse_id(high_text)
        if low > high:
            raise FaultSpecError(f"empty ID range {text!r}")
        return IdRange(low, high)
    value = _parse_id(text)
    return IdRange(value, value)


def _check_windows_disjoint(rules: list[FaultRule]) -> None:
    for kind in WINDOW_KINDS:
        windows = sorted((r.window for r in rules if r.kind == kind and r.window is not None),
                         key=lambda w: w.start_s)
        for first, second in itertools.pairwise(windows):
            if second.start_s < first.end_s:
                raise FaultSpecError(f"bad fault spec: {kind} windows {first} and {second} "
                                     "overlap")


def _decimal_text(value: Decimal) -> str:
    return format(value.normalize(), "f")


def _format_duration(seconds: float) -> str:
    if seconds == 0.0:
        return "0s"
    exact = Decimal(repr(seconds))
    for unit, limit in (("s", Decimal(1)), ("ms", Decimal("0.001")), ("us", Decimal(0))):
        if exact >= limit or unit == "us":
            text = _decimal_text(exact / _UNIT_SCALE[unit]) + unit
            if float(Decimal(text[:-len(unit)]) * _UNIT_SCALE[unit]) == seconds:
                return text
    return repr(seconds) + "s"


def _format_percent(share: float) -> str:
    text = _decimal_text(Decimal(repr(share)) * 100)
    return text + "%" if float(Decimal(text) / 100) == share else repr(share)


def _format_id(value: int) -> str:
    return f"0x{value:03X}" if value <= STANDARD_ID_MAX else f"0x{value:08X}"


def rng_key(seed: int, rule: FaultRule, occurrence: int = 0) -> str:
    """The seed string of a rule's decision stream (``+ "/param"``: its second stream)."""
    return f"faultbus/{seed}/{rule.stream_name}/{occurrence}"


# ================================================================= runtime pieces
class _Rule:
    """A rule with its random streams and counts."""

    __slots__ = ("fired", "kind", "matched", "param_rng", "rng", "rule", "value")

    def __init__(self, rule: FaultRule, key: str) -> None:
        self.rule = rule
        self.kind = rule.kind
        self.value = rule.value
        self.rng = random.Random(key)
        self.param_rng = random.Random(key + "/param")
        self.matched = 0
        self.fired = 0


class _Babble:
    __slots__ = (
        "arbitration_id",
        "bits",
        "generated",
        "is_extended",
        "next_k",
        "overflow",
        "period_s",
        "rule",
        "start_s",
    )

    def __init__(self, rule: FaultRule, bitrate: float, opened_s: float) -> None:
        self.rule = rule
        assert rule.babble_id is not None, "a babble rule names its ID"
        self.arbitration_id = int(rule.babble_id)
        self.is_extended = self.arbitration_id > STANDARD_ID_MAX
        self.bits = frame_length(self.arbitration_id, BABBLE_DATA, is_extended=self.is_extended)
        # frames of `bits` bits at `share` of the bitrate: one every bits/(share*bitrate) s
        self.period_s = self.bits / (rule.value * bitrate)
        self.start_s = rule.window.start_s if rule.window is not None else 0.0
        # frames due before the wrapper was opened are not generated: nobody listened
        self.next_k = max(0, math.ceil((opened_s - self.start_s) / self.period_s - 1e-9))
        self.generated = 0
        self.overflow = 0

    def due(self, now: float) -> list[float]:
        """Times of the babble frames due up to ``now`` not yet generated."""
        end = self.rule.window.end_s if self.rule.window is not None else math.inf
        last_k = math.floor((now - self.start_s) / self.period_s + 1e-9)
        if end != math.inf:
            last_k = min(last_k, math.ceil((end - self.start_s) / self.period_s - 1e-9) - 1)
        if last_k < self.next_k:
            return []
        if last_k - self.next_k + 1 > MAX_BABBLE_BACKLOG:
            skipped = last_k - self.next_k + 1 - MAX_BABBLE_BACKLOG
            self.overflow += skipped
            self.next_k += skipped
        times = [self.start_s + k * self.period_s for k in range(self.next_k, last_k + 1)]
        self.next_k = last_k + 1
        self.generated += len(times)
        return times


class _Held:
    __slots__ = ("arrival_s", "msg", "release_s", "reorder", "seq")

    def __init__(self, release_s: float, seq: int, arrival_s: float, msg: can.Message,
                 reorder: bool) -> None:
        self.release_s = release_s
        self.seq = seq
        self.arrival_s = arrival_s
        self.msg = msg
        self.reorder = reorder

    def __lt__(self, other: _Held) -> bool:
        return (self.release_s, self.seq) < (other.release_s, other.seq)


def _clone(msg: can.Message) -> can.Message:
    clone = copy.copy(msg)
    clone.data = bytearray(msg.data)  # copy.copy shares the bytearray
    return clone


def error_frame(classes: int, data: bytes = bytes(8), timestamp: float = 0.0,
                channel: Any = None) -> can.Message:
    """A SocketCAN-style error frame as python-can delivers it (class bits in the ID)."""
    return can.Message(timestamp=timestamp, arbitration_id=classes, is_extended_id=False,
                       is_error_frame=True, dlc=be.CAN_ERR_DLC, data=data, channel=channel,
                       is_rx=True)


def _controller_frame(status: int, error_count: int, timestamp: float,
                      channel: Any) -> can.Message:
    """CAN_ERR_CRTL | CAN_ERR_CNT: controller status in data[1], both error
    counters (data[6] TX, data[7] RX) at ``error_count``."""
    data = bytes([0, status, 0, 0, 0, 0, error_count, error_count])
    return error_frame(be.CAN_ERR_CRTL | be.CAN_ERR_CNT, data, timestamp, channel)


def _os_error(prefix: str, code: int) -> can.CanOperationError:
    # the exact exception python-can's socketcan raises for this errno
    return can.CanOperationError(f"{prefix}: {os.strerror(code)}", code)


# what the node receives at a window's edges (the kernel's frames for these events)
_WINDOW_EDGE_FRAMES: dict[tuple[str, str], tuple[str, Callable[[float, Any], can.Message]]] = {
    ("busoff", "start"): ("bus_off", lambda t, channel: error_frame(
        be.CAN_ERR_BUSOFF, timestamp=t, channel=channel)),
    ("busoff", "end"): ("restarted", lambda t, channel: error_frame(
        be.CAN_ERR_RESTARTED, timestamp=t, channel=channel)),
    ("passive", "start"): ("error_passive", lambda t, channel: _controller_frame(
        be.CAN_ERR_CRTL_RX_PASSIVE | be.CAN_ERR_CRTL_TX_PASSIVE,
        be.CAN_ERROR_PASSIVE_THRESHOLD, t, channel)),
    ("passive", "end"): ("active", lambda t, channel: _controller_frame(
        be.CAN_ERR_CRTL_ACTIVE, 0, t, channel)),
}


class _PeriodicSender:
    """What the periodic thread sends through: errors are counted, never stop the
    task (the kernel's broadcast manager keeps cycling through bus errors too)."""

    def __init__(self, bus: FaultInjectingBus) -> None:
        self._bus = bus

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        try:
            self._bus.send(msg, timeout=0.0)
        except can.CanError as exc:
            self._bus._periodic_error(exc)


# ================================================================= the bus
class FaultInjectingBus(can.BusABC):
    """Wraps ``bus``; injects the faults of ``spec`` (a string or FaultSpec).

    ``clock``: anything with ``now()`` (hil.common.clock); None means time comes
    from :meth:`pump` only. ``bitrate`` [bit/s] sets the babble rate.
    ``periodic``: ``"wrapper"`` (default) sends ``send_periodic`` frames from a
    thread through the wrapper, so they see the faults; ``"inner"`` hands them
    to the wrapped bus's own mechanism (the kernel BCM on socketcan), which
    bypasses the faults."""

    def __init__(self, bus: can.BusABC, spec: FaultSpec | str | None = None,
                 clock: Any = None, seed: int = 0, *, bitrate: float = DEFAULT_BITRATE,
                 periodic: str = "wrapper") -> None:
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise ValueError(f"seed must be an integer, got {seed!r}")
        if not (isinstance(bitrate, (int, float)) and math.isfinite(bitrate) and bitrate > 0):
            raise ValueError(f"bitrate must be a positive number of bit/s, got {bitrate!r}")
        if periodic not in ("wrapper", "inner"):
            raise ValueError(f"periodic must be 'wrapper' or 'inner', got {periodic!r}")
        self.wrapped = bus
        self.spec = spec if isinstance(spec, FaultSpec) else parse_fault_spec(spec)
        self.seed = seed
        self.clock = clock
        self.bitrate = bitrate
        self.periodic = periodic
        self._lock = threading.RLock()
        self._seq = itertools.count()
        self._now = float(clock.now()) if clock is not None else 0.0
        # a blocking recv wakes for a held frame's due time only on a clock that
        # moves by itself (a SimulatedClock does not while we wait)
        self._clock_moves = (clock is not None and not isinstance(clock, SimulatedClock)
                             and hasattr(clock, "wall_seconds"))
        occurrences: dict[str, int] = {}
        self._rules: dict[str, list[_Rule]] = {TX: [], RX: []}
        self._enobufs: list[_Rule] = []
        for rule in self.spec.rules:
            if rule.kind in WINDOW_KINDS or rule.kind == "babble":
                continue
            text = rule.stream_name
            n = occurrences.get(text, 0)
            occurrences[text] = n + 1
            runtime = _Rule(rule, rng_key(seed, rule, n))
            if rule.kind == "enobufs":
                self._enobufs.append(runtime)
            else:
                assert rule.direction is not None, "a frame rule has its direction"
                self._rules[rule.direction].append(runtime)
        for direction in (TX, RX):
            self._rules[direction].sort(key=lambda r: FRAME_KINDS.index(r.kind))  # stable
        self._babble = [_Babble(rule, bitrate, self._now) for rule in self.spec.of_kind("babble")]
        # [rule, entered, exited] per scheduled window (a window kind's rule has its window)
        self._windows: list[list[Any]] = [[rule, False, False]
                                          for rule in self.spec.of_kind(*WINDOW_KINDS)]
        self._held: dict[str, list[_Held]] = {TX: [], RX: []}
        self._fifo_tail = {TX: -math.inf, RX: -math.inf}
        self._parked: dict[str, tuple[float, float, can.Message] | None] = {TX: None, RX: None}
        self._ready: deque[can.Message] = deque()
        self._pending_recv_error: can.CanError | None = None
        self._rlog = RateLimitedLog(logger, 1.0)
        self.counts: dict[str, dict[str, int]] = {
            TX: dict.fromkeys(("frames_in", "frames_out", "dropped", "corrupted",
                               "duplicated", "delayed", "reordered", "reorder_timeouts",
                               "refused_down", "refused_busoff", "enobufs",
                               "lost_in_window", "release_errors", "periodic_errors"), 0),
            RX: dict.fromkeys(("frames_in", "frames_out", "dropped", "corrupted",
                               "duplicated", "delayed", "reordered", "reorder_timeouts",
                               "lost_in_window", "error_frames_passed", "babble",
                               "babble_overflow"), 0),
            "injected": dict.fromkeys(("bus_off", "restarted", "error_passive", "active",
                                       "recv_down_errors"), 0),
        }
        self.channel = getattr(bus, "channel", None)
        if hasattr(bus, "channel_id"):
            self.channel_id = bus.channel_id
        # the channel the injected frames say they came from, as the wrapped bus labels its own
        self._frame_channel = getattr(bus, "channel_id", None) if hasattr(bus, "channel_id") \
            else (self.channel if isinstance(self.channel, str) else None)
        self.channel_info = f"{bus.channel_info} + faults [{self.spec or 'none'}]"
        self._can_protocol = getattr(bus, "_can_protocol", can.CanProtocol.CAN_20)
        # python-can's stub wants a channel; BusABC takes None (a bus without one) as well
        super().__init__(channel=self.channel, can_filters=bus.filters)  # type: ignore[arg-type]

    # ------------------------------------------------------------ time
    def _time(self) -> float:
        if self.clock is not None:
            now = float(self.clock.now())
            if now > self._now:
                self._now = now
        return self._now

    def pump(self, now: float | None = None) -> int:
        """Advance to ``now`` (or the clock's time): release due frames, inject
        scheduled error frames and babble, drain the wrapped bus. A receive error
        of the wrapped bus is kept and raised by the next ``recv``. Returns the
        number of frames waiting for ``recv``."""
        with self._lock:
            if now is not None and now > self._now:
                self._now = float(now)
            self._advance(self._time(), drain=True)
            return len(self._ready)

    def window_active(self, kind: str, t: float | None = None) -> bool:
        """True while a ``busoff`` / ``passive`` / ``down`` window covers ``t``."""
        if not self._windows:
            return False
        t = self._time() if t is None else t
        return any(rule.kind == kind and rule.window.active(t) for rule, _, _ in self._windows)

    # ------------------------------------------------------------ send
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        with self._lock:
            now = self._time()
            self._advance(now, drain=False)
            counts = self.counts[TX]
            if self.window_active("down", now):
                counts["refused_down"] += 1
                raise _os_error("Failed to transmit", errno.ENETDOWN)
            if self.window_active("busoff", now):
                counts["refused_busoff"] += 1
                raise can.CanOperationError(
                    f"Failed to transmit: {os.strerror(errno.ENOBUFS)} (controller bus-off, "
                    "injected)", errno.ENOBUFS)
            for rule in self._enobufs:
                if rule.rule.matches(msg.arbitration_id, now):
                    rule.matched += 1
                    if rule.rng.random() < rule.value:
                        rule.fired += 1
                        counts["enobufs"] += 1
                        raise _os_error("Failed to transmit", errno.ENOBUFS)
            outputs = self._pipeline(TX, msg, now)
            for out in outputs:
                self.wrapped.send(out, timeout)
                counts["frames_out"] += 1

    # ------------------------------------------------------------ receive
    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        deadline = None if timeout is None else time.monotonic() + max(0.0, timeout)
        while True:
            with self._lock:
                now = self._time()
                self._advance(now, drain=True)
                if self._pending_recv_error is not None:
                    error, self._pending_recv_error = self._pending_recv_error, None
                    raise error
                if self._ready:
                    return self._ready.popleft(), True
                if deadline is None:
                    wait = None
                else:
                    wait = deadline - time.monotonic()
                    if wait <= 0.0:
                        return None, True
                next_due = self._next_due() if self._clock_moves else None
                if next_due is not None:
                    until = max(0.0, self.clock.wall_seconds(next_due - now))
                    wait = until if wait is None else min(wait, until)
            msg = self.wrapped.recv(timeout=wait)  # outside the lock: senders go on
            if msg is not None:
                with self._lock:
                    self._ingest(msg, self._time())

    def _next_due(self) -> float | None:
        candidates = [heap[0].release_s for heap in self._held.values() if heap]
        candidates += [parked[0] for parked in self._parked.values() if parked is not None]
        for babble in self._babble:
            t = babble.start_s + babble.next_k * babble.period_s
            if babble.rule.window is None or t < babble.rule.window.end_s:
                candidates.append(t)  # (none after its window: no wake-ups for nothing)
        for rule, entered, exited in self._windows:
            if not entered:
                candidates.append(rule.window.start_s)
            elif not exited:
                candidates.append(rule.window.end_s)
        return min(candidates) if candidates else None

    def _ingest(self, msg: can.Message, now: float) -> None:
        counts = self.counts[RX]
        if msg.is_error_frame:
            counts["error_frames_passed"] += 1
            self._ready.append(msg)
            return
        if self.window_active("down", now) or self.window_active("busoff", now):
            counts["lost_in_window"] += 1  # a controller off the bus receives nothing
            return
        outputs = self._pipeline(RX, msg, now)
        self._ready.extend(outputs)
        counts["frames_out"] += len(outputs)

    def _drain(self, now: float) -> None:
        while True:
            try:
                msg = self.wrapped.recv(timeout=0.0)
            except can.CanError as exc:
                if self._pending_recv_error is None:
                    self._pending_recv_error = exc
                return
            if msg is None:
                return
            self._ingest(msg, now)

    # ------------------------------------------------------------ the frame pipeline
    def _pipeline(self, direction: str, msg: can.Message, now: float) -> list[can.Message]:
        """Apply the frame faults of ``direction`` to one frame arriving at ``now``;
        returns the frames that leave at once (others are held)."""
        counts = self.counts[direction]
        counts["frames_in"] += 1
        rules = self._rules[direction]
        if not rules or msg.is_error_frame:
            return self._emit(direction, [msg], False, now, now)
        dropped = duplicate = reorder = False
        flips: list[int] = []
        hold = 0.0
        arbitration_id = msg.arbitration_id
        for rule in rules:
            if not rule.rule.matches(arbitration_id, now):
                continue
            rule.matched += 1
            kind = rule.kind
            if kind == "delay":
                rule.fired += 1
                hold += rule.value
                continue
            u = rule.rng.random()
            if kind == "jitter":
                rule.fired += 1
                hold += u * rule.value
                continue
            if u >= rule.value:
                continue
            rule.fired += 1
            if kind == "drop":
                dropped = True
            elif kind == "corrupt":
                if msg.dlc > 0 and not msg.is_remote_frame:
                    flips.append(rule.param_rng.randrange(8 * len(msg.data)))
            elif kind == "duplicate":
                duplicate = True
            else:  # reorder
                reorder = True
        if dropped:
            counts["dropped"] += 1
            return []
        out = msg
        if flips:
            out = _clone(msg)
            for bit in flips:
                out.data[bit // 8] ^= 1 << (bit % 8)
            counts["corrupted"] += 1
        copies = [out]
        if duplicate:
            copies.append(_clone(out))
            counts["duplicated"] += 1
        if hold > 0.0:
            counts["delayed"] += 1
            # one link, first in first out: jitter varies the latency, never the order
            release = max(now + hold, self._fifo_tail[direction])
            self._fifo_tail[direction] = release
            for i, frame in enumerate(copies):
                held = frame if frame is not msg else _clone(msg)
                heapq.heappush(self._held[direction],
                               _Held(release, next(self._seq), now, held, reorder and i == 0))
            return []
        return self._emit(direction, copies, reorder, now, now)

    def _emit(self, direction: str, frames: list[can.Message], reorder: bool, now: float,
              arrival: float) -> list[can.Message]:
        """Frames leaving the pipeline at ``now``, in order. The first frame, if
        marked for reordering and no frame is parked yet, is parked: it leaves
        right after the next frame out (or alone after REORDER_MAX_HOLD_S)."""
        out: list[can.Message] = []
        for i, frame in enumerate(frames):
            if arrival != now:
                frame.timestamp += now - arrival
            parked = self._parked[direction]
            if reorder and i == 0 and parked is None:
                self._parked[direction] = (now + REORDER_MAX_HOLD_S, now, _clone(frame))
                continue
            out.append(frame)
            if parked is not None:
                self._parked[direction] = None
                _, parked_at, parked_msg = parked
                parked_msg.timestamp += now - parked_at
                self.counts[direction]["reordered"] += 1
                out.append(parked_msg)
        return out

    # ------------------------------------------------------------ advancing time
    def _advance(self, now: float, drain: bool) -> None:
        batch: list[tuple[float, int, can.Message]] = []
        if self._windows:
            self._window_events(now, batch)
        self._release(TX, now, None)
        self._release(RX, now, batch)
        for babble in self._babble:
            before = babble.overflow
            for t in babble.due(now):
                frame = can.Message(timestamp=t, arbitration_id=babble.arbitration_id,
                                    is_extended_id=babble.is_extended, data=BABBLE_DATA,
                                    channel=self._frame_channel, is_rx=True)
                if self._matches_filters(frame):
                    batch.append((t, next(self._seq), frame))
                    self.counts[RX]["babble"] += 1
            self.counts[RX]["babble_overflow"] += babble.overflow - before
        if batch:
            batch.sort(key=lambda item: (item[0], item[1]))
            self._ready.extend(frame for _, _, frame in batch)
        if drain:
            self._drain(now)

    def _release(self, direction: str, now: float,
                 batch: list[tuple[float, int, can.Message]] | None) -> None:
        """Release the held frames due at ``now``. A transmitted frame leaves at
        ``now`` (the pump that sends it; its timestamp moves by the time it was
        held); a received one is delivered as if it had arrived at its due time."""
        heap = self._held[direction]
        if not heap and self._parked[direction] is None:
            return
        out: list[tuple[float, can.Message]] = []
        while heap and heap[0].release_s <= now + DUE_EPS_S:
            held = heapq.heappop(heap)
            at = now if direction == TX else held.release_s
            for frame in self._emit(direction, [held.msg], held.reorder, at, held.arrival_s):
                out.append((at, frame))
        parked = self._parked[direction]
        if parked is not None and parked[0] <= now + DUE_EPS_S:
            deadline, parked_at, parked_msg = parked
            self._parked[direction] = None
            at = now if direction == TX else deadline
            parked_msg.timestamp += at - parked_at
            self.counts[direction]["reorder_timeouts"] += 1
            out.append((at, parked_msg))
        counts = self.counts[direction]
        for at, frame in out:
            if self.window_active("down", at) or self.window_active("busoff", at):
                counts["lost_in_window"] += 1  # off the bus: never sent stale afterwards
                continue
            if direction == RX:
                assert batch is not None, "received frames are released into a batch"
                batch.append((at, next(self._seq), frame))
                counts["frames_out"] += 1
                continue
            try:
                self.wrapped.send(frame, timeout=0.0)
                counts["frames_out"] += 1
            except can.CanError as exc:
                counts["release_errors"] += 1
                self._rlog.warning("release", now, "delayed frame 0x%03X not sent: %s",
                                   frame.arbitration_id, exc)

    def _window_events(self, now: float, batch: list[tuple[float, int, can.Message]]) -> None:
        """The edges of the scheduled windows passed by ``now``, each once, at
        the edge's own time (a window shorter than a step still has both)."""
        for entry in self._windows:
            rule, entered, exited = entry
            edges = []
            if not entered and now >= rule.window.start_s - DUE_EPS_S:
                entry[1] = entered = True
                edges.append(("start", rule.window.start_s))
            if entered and not exited and now >= rule.window.end_s - DUE_EPS_S:
                entry[2] = True
                edges.append(("end", rule.window.end_s))
            for edge, t in edges:
                if (rule.kind, edge) == ("down", "start"):
                    if self._pending_recv_error is None:  # the socket error, reported once
                        self._pending_recv_error = _os_error("Error receiving", errno.ENETDOWN)
                        self.counts["injected"]["recv_down_errors"] += 1
                    continue
                made = _WINDOW_EDGE_FRAMES.get((rule.kind, edge))
                if made is not None:
                    name, make = made
                    batch.append((t, next(self._seq), make(t, self._frame_channel)))
                    self.counts["injected"][name] += 1

    # ------------------------------------------------------------ BusABC plumbing
    @property
    def state(self) -> can.BusState:
        """ERROR inside a busoff window, PASSIVE inside a passive window, else the
        wrapped bus's state (python-can's socketcan and virtual say ACTIVE)."""
        now = self._time()
        if self.window_active("busoff", now):
            return can.BusState.ERROR
        if self.window_active("passive", now):
            return can.BusState.PASSIVE
        return self.wrapped.state

    @state.setter
    def state(self, new_state: can.BusState) -> None:
        self.wrapped.state = new_state

    def _apply_filters(self, filters: Any) -> None:
        self.wrapped.set_filters(filters)

    def flush_tx_buffer(self) -> None:
        """Discard the frames held for delay/reorder (counted as lost), then the
        wrapped bus's buffer if it has one."""
        with self._lock:
            lost = len(self._held[TX]) + (self._parked[TX] is not None)
            self._held[TX].clear()
            self._parked[TX] = None
            self.counts[TX]["lost_in_window"] += lost
        try:
            self.wrapped.flush_tx_buffer()
        except NotImplementedError:
            pass

    def _send_periodic_internal(self, msgs: Sequence[can.Message] | can.Message,
                                period: float, duration: float | None = None,
                                autostart: bool = True,
                                modifier_callback: Callable[[can.Message], None] | None = None
                                ) -> CyclicSendTaskABC:
        if self.periodic == "inner":
            return self.wrapped.send_periodic(msgs, period, duration, store_task=False,
                                              autostart=autostart,
                                              modifier_callback=modifier_callback)
        return ThreadBasedCyclicSendTask(
            # the task only calls bus.send(): the sender is that much of a bus
            bus=_PeriodicSender(self),  # type: ignore[arg-type]
            lock=threading.Lock(), messages=msgs, period=period,
            duration=duration, on_error=lambda exc: True, autostart=autostart,
            modifier_callback=modifier_callback)

    def _periodic_error(self, exc: can.CanError) -> None:
        with self._lock:
            self.counts[TX]["periodic_errors"] += 1

    def shutdown(self) -> None:
        """Stop periodic tasks, count the frames still held, close the wrapped bus."""
        if self._is_shutdown:
            return
        super().shutdown()
        with self._lock:
            for direction in (TX, RX):
                held = len(self._held[direction]) + (self._parked[direction] is not None)
                self.counts[direction]["lost_in_window"] += held
                self._held[direction].clear()
                self._parked[direction] = None
        self.wrapped.shutdown()

    # ------------------------------------------------------------ report
    def summary(self) -> dict[str, Any]:
        """Everything injected so far, exactly (for a run's report)."""
        with self._lock:
            rules = [{"rule": str(r.rule), "matched": r.matched, "fired": r.fired}
                     for direction in (TX, RX) for r in self._rules[direction]]
            rules += [{"rule": str(r.rule), "matched": r.matched, "fired": r.fired}
                      for r in self._enobufs]
            rules += [{"rule": str(b.rule), "generated": b.generated, "overflow": b.overflow,
                       "frame_bits": b.bits, "period_s": b.period_s} for b in self._babble]
            rules += [{"rule": str(rule), "entered": entered, "exited": exited}
                      for rule, entered, exited in self._windows]
            return {
                "spec": str(self.spec),
                "seed": self.seed,
                "time_s": self._now,
                "tx": dict(self.counts[TX]),
                "rx": dict(self.counts[RX]),
                "injected": dict(self.counts["injected"]),
                "held": {d: len(self._held[d]) + (self._parked[d] is not None)
                         for d in (TX, RX)},
                "rules": rules,
            }
