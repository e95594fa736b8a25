"""Bus conditions: classify SocketCAN error frames and send/recv errors, and a
bus-health state machine with hysteresis (pure: time is passed in, no I/O).

Where the conditions come from
------------------------------
* **Error frames** (``can.Message`` with ``is_error_frame=True``), in the layout
  of ``linux/can/error.h``: the error *classes* are bits of ``arbitration_id``
  (``CAN_ERR_TX_TIMEOUT`` ... ``CAN_ERR_CNT``), the details are in the 8 data
  bytes (data[0] lost-arbitration bit, data[1] controller status, data[2..3]
  protocol error type/location, data[4] transceiver status, data[6]/data[7]
  TX/RX error counters when ``CAN_ERR_CNT`` is set). python-can's
  ``SocketcanBus`` asks the kernel for *every* error class by default
  (``setsockopt(SOL_CAN_RAW, CAN_RAW_ERR_FILTER, 0x1FFFFFFF)`` unless
  ``ignore_rx_error_frames=True``); see docs/reliability.md for how to set a
  narrower ``can_err_mask``. Error frames come only from real CAN controllers:
  ``vcan`` and python-can's ``virtual`` bus never produce one (the fault
  injecting wrapper, :mod:`hil.common.faultbus`, does).
* **Exceptions** of ``send``/``recv``: python-can's socketcan backend raises
  ``can.CanOperationError`` with ``error_code`` = the ``errno`` of the failed
  system call (``ENOBUFS`` when the interface's transmit queue is full,
  ``ENETDOWN`` when the interface is down, ``ENXIO``/``ENODEV`` when it has
  vanished), and ``CanOperationError("Transmit buffer full")`` without a code
  when ``send(timeout=...)`` found the socket not writable in time.

:func:`classify_error_frame` and :func:`classify_exception` map both onto the
small set of condition names below; :class:`BusHealth` turns a stream of
``(time, condition)`` into one bus state.

The BusHealth machine
---------------------
States (``BusHealth.state``)::

    ok           no fault seen, or the last one was acknowledged
    warning      error counters at the warning level (CAN_ERR_CRTL_*_WARNING), or a
                 transient fault (tx queue full, overflow, protocol/ACK/transceiver
                 error, tx timeout) less than ``warning_hold_s`` ago
    error_passive  the controller reported error-passive (CAN_ERR_CRTL_*_PASSIVE)
    bus_off      the controller reported bus-off (CAN_ERR_BUSOFF)
    down         send/recv failed with ENETDOWN, ENXIO or ENODEV
    recovering   the bus works again after error_passive / bus_off / down, but
                 successful traffic has not yet spanned ``recovery_s`` without a fault
    recovered    it has: the bus is usable again; stays until ``acknowledge()``
                 (so a node knows a bus fault happened and can require re-arming)

Bad news acts at once, good news is believed slowly (the hysteresis):

1. Any fault event moves to its state immediately (worst first: down >
   bus_off > error_passive > recovering > warning > recovered > ok).
2. ``bus_off`` ends on restart evidence: an error frame with
   ``CAN_ERR_RESTARTED`` (the kernel sends one after ``restart-ms`` or
   ``ip link set canX type can restart``), a controller status report
   (CAN_ERR_CRTL), or a genuine received frame (a bus-off controller receives
   nothing). A successful *send* is not evidence: SocketCAN may queue frames of
   a bus-off controller without error.
3. ``error_passive`` ends when the controller reports a lower level
   (``CAN_ERR_CRTL_ACTIVE`` or a warning report) or restarts.
4. ``down`` ends on any successful send or receive.
5. Then ``recovering``: the recovery clock starts at the first successful
   traffic event after the last fault event; the state becomes ``recovered``
   at the first successful traffic event at least ``recovery_s`` later. Any
   fault event (including a transient one) restarts the clock.
   (Durations are compared with 1 ns of slack for float rounding.)
6. ``warning`` clears ``warning_hold_s`` after the last transient fault (seen at
   the next event or ``tick``), and a controller-reported warning level clears
   on ``CAN_ERR_CRTL_ACTIVE`` or a restart.

``usable`` is True in ok / warning / recovered: the states in which a node may
send commands (a node's own policy may still demand re-arming after
``recovered``).
"""
from __future__ import annotations

import errno
import math
from dataclasses import dataclass
from typing import Any

# ----------------------------------------------------------------- linux/can/error.h
CAN_ERR_FLAG = 0x20000000  # in the raw can_id; python-can turns it into is_error_frame
CAN_ERR_DLC = 8
CAN_ERR_TX_TIMEOUT = 0x001  # TX timeout (by netdevice driver)
CAN_ERR_LOSTARB = 0x002  # lost arbitration / data[0]
CAN_ERR_CRTL = 0x004  # controller problems / data[1]
CAN_ERR_PROT = 0x008  # protocol violations / data[2..3]
CAN_ERR_TRX = 0x010  # transceiver status / data[4]
CAN_ERR_ACK = 0x020  # received no ACK on transmission
CAN_ERR_BUSOFF = 0x040  # bus off
CAN_ERR_BUSERROR = 0x080  # bus error (may flood!)
CAN_ERR_RESTARTED = 0x100  # controller restarted
CAN_ERR_CNT = 0x200  # TX error counter / data[6], RX error counter / data[7]
CAN_ERR_CLASS_MASK = 0x3FF

# data[1]: controller status
CAN_ERR_CRTL_UNSPEC = 0x00
CAN_ERR_CRTL_RX_OVERFLOW = 0x01
CAN_ERR_CRTL_TX_OVERFLOW = 0x02
CAN_ERR_CRTL_RX_WARNING = 0x04
CAN_ERR_CRTL_TX_WARNING = 0x08
CAN_ERR_CRTL_RX_PASSIVE = 0x10
CAN_ERR_CRTL_TX_PASSIVE = 0x20
CAN_ERR_CRTL_ACTIVE = 0x40

# error counter thresholds (ISO 11898-1, as in error.h)
CAN_ERROR_WARNING_THRESHOLD = 96
CAN_ERROR_PASSIVE_THRESHOLD = 128
CAN_BUS_OFF_THRESHOLD = 256

# ----------------------------------------------------------------- conditions
RX_OK = "rx_ok"  # a genuine frame was received
TX_OK = "tx_ok"  # a send call succeeded
WARNING = "warning"  # controller: error counter(s) >= 96
ERROR_PASSIVE = "error_passive"  # controller: error counter(s) >= 128
ACTIVE = "active"  # controller: back to error-active (< 96)
BUS_OFF = "bus_off"  # controller: TX error counter >= 256, off the bus
RESTARTED = "restarted"  # controller restarted after bus-off
RX_OVERFLOW = "rx_overflow"  # controller/driver receive buffer overflow (frames lost)
TX_OVERFLOW = "tx_overflow"  # controller transmit buffer overflow
PROTOCOL_ERROR = "protocol_error"  # bit/stuff/form/CRC error seen (CAN_ERR_PROT, _BUSERROR)
NO_ACK = "no_ack"  # nobody acknowledged our frame (alone on the bus, or wiring)
TX_TIMEOUT = "tx_timeout"  # the driver gave up on a transmission
TRANSCEIVER = "transceiver"  # CAN_H/CAN_L wiring fault reported
CONTROLLER = "controller_error"  # CAN_ERR_CRTL without any status bit
LOST_ARBITRATION = "lost_arbitration"  # normal CAN operation: counted only
TX_QUEUE_FULL = "tx_queue_full"  # ENOBUFS / "Transmit buffer full"
DOWN = "down"  # ENETDOWN: interface down
GONE = "gone"  # ENXIO / ENODEV: interface vanished (the socket must be reopened)
OTHER = "other_error"  # any other bus error

CONDITIONS = (RX_OK, TX_OK, WARNING, ERROR_PASSIVE, ACTIVE, BUS_OFF, RESTARTED, RX_OVERFLOW,
              TX_OVERFLOW, PROTOCOL_ERROR, NO_ACK, TX_TIMEOUT, TRANSCEIVER, CONTROLLER,
              LOST_ARBITRATION, TX_QUEUE_FULL, DOWN, GONE, OTHER)
#: faults that put the bus in ``warning`` for ``warning_hold_s``
TRANSIENT = frozenset({RX_OVERFLOW, TX_OVERFLOW, PROTOCOL_ERROR, NO_ACK, TX_TIMEOUT,
                       TRANSCEIVER, CONTROLLER, TX_QUEUE_FULL, OTHER})
#: the only condition worth retrying a send for (see hil.common.txguard)
RETRIABLE = frozenset({TX_QUEUE_FULL})
_TRAFFIC = frozenset({RX_OK, TX_OK})
_NOT_FAULTS = _TRAFFIC | {RESTARTED, ACTIVE, LOST_ARBITRATION}

# states
OK = "ok"
RECOVERING = "recovering"
RECOVERED = "recovered"
STATES = (OK, WARNING, ERROR_PASSIVE, BUS_OFF, DOWN, RECOVERING, RECOVERED)
USABLE_STATES = frozenset({OK, WARNING, RECOVERED})

_ERRNO_CONDITION = {
    errno.ENOBUFS: TX_QUEUE_FULL,
    errno.EAGAIN: TX_QUEUE_FULL,  # a non-blocking socket whose send buffer is full
    errno.ENETDOWN: DOWN,
    errno.ENXIO: GONE,  # send on a socket whose interface was unregistered
    errno.ENODEV: GONE,  # the socket error reported when the interface is unregistered
}

TIME_EPS_S = 1e-9  # float rounding of differences of millisecond steps [s]

# controller levels, worst last
_LEVELS = ("active", "warning", "passive", "bus_off")


# ----------------------------------------------------------------- classification
@dataclass(frozen=True)
class ErrorFrameReport:
    """What one SocketCAN error frame says (missing data bytes read as 0)."""

    conditions: tuple[str, ...]  # in the order a BusHealth should be fed (worst last)
    classes: int  # error class bits (arbitration_id & 0x3FF)
    lost_arbitration_bit: int  # data[0]
    controller: int  # data[1], CAN_ERR_CRTL_*
    protocol_type: int  # data[2], CAN_ERR_PROT_*
    protocol_location: int  # data[3], CAN_ERR_PROT_LOC_*
    transceiver: int  # data[4], CAN_ERR_TRX_*
    tx_error_count: int | None  # data[6] if CAN_ERR_CNT, else None
    rx_error_count: int | None  # data[7] if CAN_ERR_CNT, else None

    def describe(self) -> str:
        """One line for a log or a report."""
        text = f"error frame 0x{self.classes:03X}: {', '.join(self.conditions) or 'no class'}"
        if self.tx_error_count is not None:
            text += f" (TEC {self.tx_error_count}, REC {self.rx_error_count})"
        return text


def classify_error_frame(msg: Any) -> ErrorFrameReport:
    """Conditions of an error frame (``msg.is_error_frame`` must be True).

    A controller status byte (data[1]) gives one level condition, the worst
    of its bits (passive > warning > active), plus ``rx_overflow`` /
    ``tx_overflow``; a CAN_ERR_CRTL frame with no status bit is
    ``controller_error``. Raises ValueError for a frame that is not an error
    frame (a caller's mistake, not bus input)."""
    if not getattr(msg, "is_error_frame", False):
        raise ValueError("not an error frame: classify data frames with the codec")
    classes = int(msg.arbitration_id) & CAN_ERR_CLASS_MASK
    raw = bytes(msg.data)
    data = raw + bytes(max(0, CAN_ERR_DLC - len(raw)))
    conditions: list[str] = []
    # not faults first, then by severity, so that feeding them in order leaves
    # the worst state standing (a frame with BUSOFF and RESTARTED stays bus_off)
    if classes & CAN_ERR_RESTARTED:
        conditions.append(RESTARTED)
    if classes & CAN_ERR_LOSTARB:
        conditions.append(LOST_ARBITRATION)
    if classes & CAN_ERR_CRTL:
        status = data[1]
        if status & CAN_ERR_CRTL_RX_OVERFLOW:
            conditions.append(RX_OVERFLOW)
        if status & CAN_ERR_CRTL_TX_OVERFLOW:
            conditions.append(TX_OVERFLOW)
        if status & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE):
            conditions.append(ERROR_PASSIVE)
        elif status & (CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING):
            conditions.append(WARNING)
        elif status & CAN_ERR_CRTL_ACTIVE:
            conditions.append(ACTIVE)
        elif not status & (CAN_ERR_CRTL_RX_OVERFLOW | CAN_ERR_CRTL_TX_OVERFLOW):
            conditions.append(CONTROLLER)
    if classes & (CAN_ERR_PROT | CAN_ERR_BUSERROR):
        conditions.append(PROTOCOL_ERROR)
    if classes & CAN_ERR_ACK:
        conditions.append(NO_ACK)
    if classes & CAN_ERR_TX_TIMEOUT:
        conditions.append(TX_TIMEOUT)
    if classes & CAN_ERR_TRX:
        conditions.append(TRANSCEIVER)
    if classes & CAN_ERR_BUSOFF:
        conditions.append(BUS_OFF)
    counted = bool(classes & CAN_ERR_CNT)
    return ErrorFrameReport(tuple(conditions), classes, data[0], data[1], data[2], data[3],
                            data[4], data[6] if counted else None, data[7] if counted else None)


def exception_errno(exc: BaseException) -> int | None:
    """The errno behind a send/recv exception: ``error_code`` of a python-can
    error, ``errno`` of an OSError, or of the OSError it was raised from."""
    for candidate in (exc, exc.__cause__, exc.__context__):
        if candidate is None:
            continue
        code = getattr(candidate, "error_code", None)
        if isinstance(code, int):
            return code
        code = getattr(candidate, "errno", None)
        if isinstance(code, int):
            return code
    return None


def classify_exception(exc: BaseException) -> str:
    """Condition of an exception raised by ``bus.send`` / ``bus.recv``."""
    code = exception_errno(exc)
    if code in _ERRNO_CONDITION:
        return _ERRNO_CONDITION[code]
    if isinstance(exc, TimeoutError):  # can.CanTimeoutError: could not queue in time
        return TX_QUEUE_FULL
    if "Transmit buffer full" in str(exc):  # socketcan send(timeout) found no room
        return TX_QUEUE_FULL
    return OTHER


# ----------------------------------------------------------------- the state machine
@dataclass
class Transition:
    t_s: float
    old: str
    new: str
    cause: str


class BusHealth:
    """One bus's health from ``(time, condition)`` events (see module doc).

    >>> health = BusHealth(recovery_s=1.0)
    >>> health.on_error_frame(now, msg)   # an error frame received
    >>> health.on_exception(now, exc)     # a send/recv error
    >>> health.feed(now, "rx_ok")         # a genuine frame received / "tx_ok" sent
    >>> health.tick(now)                  # time-based transitions (warning hold)
    >>> health.state, health.usable, health.counts
    """

    def __init__(self, recovery_s: float = 1.0, warning_hold_s: float = 1.0,
                 max_transitions: int = 1000) -> None:
        for name, value in (("recovery_s", recovery_s), ("warning_hold_s", warning_hold_s)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number of seconds >= 0, got {value!r}")
        self.recovery_s = float(recovery_s)  # [s] of clean traffic before "recovered"
        self.warning_hold_s = float(warning_hold_s)  # [s] a transient fault keeps "warning"
        self.max_transitions = int(max_transitions)
        self.counts: dict[str, int] = {}
        self.transitions: list[Transition] = []
        self.transitions_dropped = 0
        self.episodes: list[dict[str, Any]] = []  # serious faults: kind, start_s, end_s
        self.tx_error_count: int | None = None  # last reported TEC
        self.rx_error_count: int | None = None  # last reported REC
        self.state = OK
        self._level = "active"
        self._link_down = False
        self._episode: dict[str, Any] | None = None
        self._clean_since: float | None = None
        self._last_transient = -math.inf
        self._recovered = False
        self._now = -math.inf

    # ------------------------------------------------------------ input
    def feed(self, now_s: float, condition: str) -> str:
        """One event; returns the state after it."""
        if condition not in CONDITIONS:
            raise ValueError(f"unknown bus condition {condition!r}")
        self._clock(now_s)
        self.counts[condition] = self.counts.get(condition, 0) + 1
        if condition in _TRAFFIC:
            self._on_traffic(now_s, condition)
        elif condition == RESTARTED:
            if self._level in ("bus_off", "passive", "warning"):
                self._level = "active"
        elif condition == ACTIVE:
            self._level = "active"
        elif condition == WARNING:
            self._level = "warning"
        elif condition == ERROR_PASSIVE:
            self._level = "passive"
            self._start_episode(now_s, ERROR_PASSIVE)
        elif condition == BUS_OFF:
            self._level = "bus_off"
            self._start_episode(now_s, BUS_OFF)
        elif condition in (DOWN, GONE):
            self._link_down = True
            self._start_episode(now_s, DOWN)
        elif condition in TRANSIENT:
            self._last_transient = now_s
        if condition not in _NOT_FAULTS:
            self._clean_since = None  # any fault restarts the recovery clock
        return self._update(now_s, condition)

    def on_error_frame(self, now_s: float, msg: Any) -> ErrorFrameReport:
        """Classify an error frame and feed its conditions in order."""
        report = classify_error_frame(msg)
        if report.tx_error_count is not None:
            self.tx_error_count, self.rx_error_count = report.tx_error_count, report.rx_error_count
        for condition in report.conditions:
            self.feed(now_s, condition)
        if not report.conditions:
            self.feed(now_s, OTHER)
        return report

    def on_exception(self, now_s: float, exc: BaseException) -> str:
        """Classify a send/recv exception and feed it; returns the condition."""
        condition = classify_exception(exc)
        self.feed(now_s, condition)
        return condition

    def on_bus_state(self, now_s: float, bus_state: Any) -> str:
        """Feed a ``can.BusState`` read from a bus: escalates only.

        python-can's socketcan and virtual buses always report ACTIVE (they do
        not implement ``state``), so ACTIVE is never taken as good news here;
        ERROR counts as bus-off, PASSIVE as error-passive."""
        name = getattr(bus_state, "name", str(bus_state))
        if name == "ERROR" and self._level != "bus_off":
            return self.feed(now_s, BUS_OFF)
        if name == "PASSIVE" and self._level in ("active", "warning"):
            return self.feed(now_s, ERROR_PASSIVE)
        return self.tick(now_s)

    def tick(self, now_s: float) -> str:
        """Time-based transitions only (the warning hold); returns the state."""
        self._clock(now_s)
        return self._update(now_s, "time")

    def acknowledge(self, now_s: float) -> bool:
        """``recovered`` -> ``ok`` (a node has handled the fault). True if it did."""
        self._clock(now_s)
        if self.state != RECOVERED:
            return False
        self._recovered = False
        self._update(now_s, "acknowledged")
        return True

    # ------------------------------------------------------------ queries
    @property
    def usable(self) -> bool:
        """True in ok / warning / recovered: a node may send commands."""
        return self.state in USABLE_STATES

    def summary(self) -> dict[str, Any]:
        return {
            "state": self.state,
            "usable": self.usable,
            "counts": dict(sorted(self.counts.items())),
            "episodes": [dict(e) for e in self.episodes],
            "transitions": [{"t_s": t.t_s, "from": t.old, "to": t.new, "cause": t.cause}
                            for t in self.transitions],
            "transitions_dropped": self.transitions_dropped,
            "tx_error_count": self.tx_error_count,
            "rx_error_count": self.rx_error_count,
            "recovery_s": self.recovery_s,
            "warning_hold_s": self.warning_hold_s,
        }

    # ------------------------------------------------------------ internals
    def _clock(self, now_s: float) -> None:
        if not (isinstance(now_s, (int, float)) and math.isfinite(now_s)):
            raise ValueError(f"time must be finite seconds, got {now_s!r}")
        if now_s < self._now:
            raise ValueError(f"time went back ({now_s} < {self._now})")
        self._now = float(now_s)

    def _start_episode(self, now_s: float, kind: str) -> None:
        self._recovered = False
        if self._episode is None:
            self._episode = {"kind": kind, "start_s": now_s, "end_s": None}
            self.episodes.append(self._episode)
        elif _severity(kind) > _severity(self._episode["kind"]):
            self._episode["kind"] = kind  # the worst state of the episode names it

    def _on_traffic(self, now_s: float, condition: str) -> None:
        self._link_down = False
        if condition == RX_OK and self._level == "bus_off":
            self._level = "active"  # received a frame: the controller is on the bus again
        if self._episode is None or self._level in ("bus_off", "passive"):
            return
        if self._clean_since is None:
            self._clean_since = now_s
        elif now_s - self._clean_since >= self.recovery_s - TIME_EPS_S:
            self._episode["end_s"] = now_s
            self._episode = None
            self._clean_since = None
            self._recovered = True

    def _compute(self, now_s: float) -> str:
        if self._link_down:
            return DOWN
        if self._level == "bus_off":
            return BUS_OFF
        if self._level == "passive":
            return ERROR_PASSIVE
        if self._episode is not None:
            return RECOVERING
        if self._level == "warning" or \
                now_s - self._last_transient < self.warning_hold_s - TIME_EPS_S:
            return WARNING
        return RECOVERED if self._recovered else OK

    def _update(self, now_s: float, cause: str) -> str:
        new = self._compute(now_s)
        if new != self.state:
            if len(self.transitions) < self.max_transitions:
                self.transitions.append(Transition(now_s, self.state, new, cause))
            else:
                self.transitions_dropped += 1
            self.state = new
        return new


def _severity(kind: str) -> int:
    return {ERROR_PASSIVE: 1, BUS_OFF: 2, DOWN: 3}[kind]
