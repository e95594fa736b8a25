"""Receiver-side validity of E2E-protected messages (pure; time passed in).

One :class:`MessageValidity` per received message (per CAN ID) tells, for each
frame, whether its content may be used, and for the stream whether it is
healthy. It follows AUTOSAR E2E Profile 1's receiver check (``E2E_P01Check``)
and the E2E state machine (``E2E_SM``), and opendbc's ``CANParser`` (a timeout
of N cycle periods, a counter-fail hysteresis, one ``valid`` flag):

Per frame, a **status** (what ``E2E_P01Check`` calls ``Status``):

``INITIAL``        the first frame after start, timeout or :meth:`reset`: usable,
                   its counter becomes the reference;
``OK``             counter = reference + 1 (mod 16): usable;
``OKSOMELOST``     counter = reference + 2 .. + ``max_delta_counter``: usable,
                   ``delta - 1`` frames were lost (counted);
``REPEATED``       counter = reference: the same data again (a replay, a stuck
                   sender); not used, not an error;
``WRONGSEQUENCE``  any other counter step: not used, an error; the reference
                   does *not* move, so one injected frame costs no genuine one.
                   ``resync_frames`` consecutive frames that continue each
                   other's counter adopt the new sequence (a restarted sender);
``ERROR``          the frame failed the CRC, DLC or range check (P01's
                   ``WRONGCRC``); not used, an error;
``IMPLAUSIBLE``    the counter was usable but the caller's content check
                   (physics) refused the frame: not used, an error; its counter
                   still becomes the reference;
``NONEWDATA``      (from :meth:`poll`) no usable frame for ``timeout_periods``
                   cycle periods: the stream timed out; the reference counter is
                   forgotten, so the next frame is ``INITIAL`` (a sender that
                   restarted during the gap is accepted).

Per stream, a **state** over a window of the last ``window_size`` statuses
(``E2E_SM``): ``NODATA`` (nothing yet, or timed out) -> ``INIT`` (data, not yet
``min_ok_init`` usable frames) -> ``VALID`` -> ``INVALID`` (more than
``max_error_valid`` errors in the window) -> ``VALID`` again after at least
``min_ok_invalid`` usable frames and at most ``max_error_invalid`` errors in
the window. ``valid`` is the one flag a node acts on.

Differences from Profile 1, on purpose: the counter runs 0..15 (the project's
DBC), not 0..14; ``WRONGSEQUENCE`` counts as an error in the window (stricter);
the timeout is in time (cycle periods from the DBC), not in check calls.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from hil.common.e2e import COUNTER_MODULO

INITIAL = "initial"
OK = "ok"
OKSOMELOST = "oksomelost"
REPEATED = "repeated"
WRONGSEQUENCE = "wrongsequence"
ERROR = "error"
IMPLAUSIBLE = "implausible"
NONEWDATA = "nonewdata"
STATUSES = (INITIAL, OK, OKSOMELOST, REPEATED, WRONGSEQUENCE, ERROR, IMPLAUSIBLE, NONEWDATA)
USABLE = frozenset({INITIAL, OK, OKSOMELOST})
ERRORS = frozenset({WRONGSEQUENCE, ERROR, IMPLAUSIBLE})

NODATA = "nodata"
INIT = "init"
VALID = "valid"
INVALID = "invalid"


@dataclass(frozen=True)
class ValidityConfig:
    max_delta_counter: int = 2  # largest counter step still usable (OKSOMELOST) [-]
    resync_frames: int = 2  # consecutive frames of a new sequence that adopt it [-]
    # no usable frame for this many cycle periods: NONEWDATA, reference forgotten
    # (None: no timeout, e.g. for event-sent messages) [-]
    timeout_periods: float | None = 10.0
    window_size: int = 10  # statuses the state machine looks back on [-]
    min_ok_init: int = 1  # usable frames in the window to leave INIT [-]
    max_error_init: int = 0  # errors tolerated in the window while in INIT [-]
    max_error_valid: int = 2  # more errors in the window: VALID -> INVALID [-]
    min_ok_invalid: int = 5  # usable frames in the window to leave INVALID ... [-]
    max_error_invalid: int = 0  # ... with at most this many errors in it [-]

    def __post_init__(self) -> None:
        if not 1 <= self.max_delta_counter < COUNTER_MODULO:
            raise ValueError(f"max_delta_counter must be in 1..15, got {self.max_delta_counter!r}")
        if self.resync_frames < 1 or self.window_size < 1:
            raise ValueError("resync_frames and window_size must be >= 1")
        if self.timeout_periods is not None and not self.timeout_periods > 0:
            raise ValueError(f"timeout_periods must be > 0 or None, got {self.timeout_periods!r}")
        for name in ("min_ok_init", "min_ok_invalid"):
            if not 1 <= getattr(self, name) <= self.window_size:
                raise ValueError(f"{name} must be in 1..window_size")
        for name in ("max_error_init", "max_error_valid", "max_error_invalid"):
            if not 0 <= getattr(self, name) < self.window_size:
                raise ValueError(f"{name} must be in 0..window_size-1")


class MessageValidity:
    """E2E receiver check + state machine + timeout for one message stream."""

    def __init__(self, name: str, cycle_s: float | None,
                 config: ValidityConfig | None = None) -> None:
        self.name = name
        self.config = config or ValidityConfig()
        periods = self.config.timeout_periods
        self.timeout_s = None if (cycle_s is None or periods is None) else cycle_s * periods  # [s]
        self.counts: dict[str, int] = dict.fromkeys(STATUSES, 0)
        self.lost_frames = 0  # frames the counter says were never received [-]
        self.resyncs = 0  # new sequences adopted (sender restarts) [-]
        self.timeouts = 0
        self.state = NODATA
        self.last_usable_s: float | None = None
        self._reference: int | None = None
        self._candidate: int | None = None  # last counter of a possible new sequence
        self._candidate_run = 0
        self._window: deque[str] = deque(maxlen=self.config.window_size)
        self._timed_out = False

    # ------------------------------------------------------------ frames
    def classify(self, counter: int) -> str:
        """The status a frame with this counter would get (no side effects)."""
        if not 0 <= counter < COUNTER_MODULO:
            raise ValueError(f"alive counter {counter!r} is outside 0..15")
        reference = self._reference
        if reference is None:
            return INITIAL
        delta = (counter - reference) % COUNTER_MODULO
        if delta == 0:
            return REPEATED
        if delta == 1:
            return OK
        if delta <= self.config.max_delta_counter:
            return OKSOMELOST
        if self._candidate is not None and counter == (self._candidate + 1) % COUNTER_MODULO \
                and self._candidate_run + 1 >= self.config.resync_frames:
            return INITIAL  # the new sequence is adopted
        return WRONGSEQUENCE

    def on_frame(self, now_s: float, counter: int, plausible: bool = True) -> str:
        """A frame that passed the CRC, DLC and range checks, with its alive
        counter. ``plausible=False`` (a content check of the caller refused it):
        a frame whose counter was usable is recorded as ``IMPLAUSIBLE`` -- an
        error, not usable -- while its counter still becomes the reference (the
        sender's sequence goes on; the next frame is judged against this one)."""
        status = self.classify(counter)
        if status == OKSOMELOST and self._reference is not None:  # (a reference: classify)
            self.lost_frames += (counter - self._reference) % COUNTER_MODULO - 1
        elif status == WRONGSEQUENCE:
            if self._candidate is not None and counter == (self._candidate + 1) % COUNTER_MODULO:
                self._candidate_run += 1
            else:
                self._candidate_run = 1
            self._candidate = counter
        elif status == INITIAL and self._reference is not None:
            self.resyncs += 1
        if status in USABLE:
            self._reference = counter
            self._candidate, self._candidate_run = None, 0
            self._timed_out = False
            if plausible:
                self.last_usable_s = now_s
            else:
                status = IMPLAUSIBLE
        return self._record(status)

    def on_error(self, now_s: float, reason: str = "") -> str:
        """A frame of this stream that failed the CRC, DLC or range check."""
        return self._record(ERROR)

    def poll(self, now_s: float) -> str | None:
        """Time-driven check: NONEWDATA once, when the stream times out."""
        if self.timeout_s is None or self._timed_out or self.last_usable_s is None:
            return None
        if now_s - self.last_usable_s > self.timeout_s:
            self._timed_out = True
            self.timeouts += 1
            self._reference = None
            self._candidate, self._candidate_run = None, 0
            self._window.clear()
            self.counts[NONEWDATA] += 1
            self.state = NODATA
            return NONEWDATA
        return None

    def reset(self) -> None:
        """Forget the counter reference and the window (a re-arm handshake): the
        next frame is INITIAL."""
        self._reference = None
        self._candidate, self._candidate_run = None, 0
        self._window.clear()
        self._timed_out = False
        self.state = NODATA

    # ------------------------------------------------------------- state
    def _record(self, status: str) -> str:
        self.counts[status] += 1
        if status != REPEATED:  # a repetition is neither good nor bad news
            self._window.append(status)
        self._update_state()
        return status

    def _update_state(self) -> None:
        window = self._window
        ok = sum(1 for s in window if s in USABLE)
        errors = sum(1 for s in window if s in ERRORS)
        cfg = self.config
        if self.state == NODATA:
            if not window:
                return
            self.state = INIT
        if self.state == INIT:
            if errors > cfg.max_error_init:
                self.state = INVALID
            elif ok >= cfg.min_ok_init:
                self.state = VALID
        elif self.state == VALID:
            if errors > cfg.max_error_valid:
                self.state = INVALID
        elif self.state == INVALID:
            if ok >= cfg.min_ok_invalid and errors <= cfg.max_error_invalid:
                self.state = VALID

    @property
    def valid(self) -> bool:
        """The stream is healthy: state VALID and not timed out."""
        return self.state == VALID and not self._timed_out

    @property
    def timed_out(self) -> bool:
        return self._timed_out

    @property
    def reference_counter(self) -> int | None:
        return self._reference

    def summary(self) -> dict[str, object]:
        return {"state": self.state, "counts": {k: v for k, v in self.counts.items() if v},
                "lost_frames": self.lost_frames, "resyncs": self.resyncs,
                "timeouts": self.timeouts}


def usable(status: str) -> bool:
    """May the content of a frame with this status be used?"""
    return status in USABLE
