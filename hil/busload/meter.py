"""Windowed bus-load accumulator, one frame at a time.

Shared by the live listener and the Zenoh bridge (``hil/<vehicle>/busload``);
the offline analysis computes the same windows vectorised (and is tested to
agree with this meter).

Windows of each length ``w`` are ``[origin + k*w, origin + (k+1)*w)`` in the
frames' timestamps (default origin 0: aligned to whole multiples of ``w``, so
two processes on one clock agree; a timestamp less than 1 µs before a
boundary counts in the later window, see ``BOUNDARY_EPS_S``). A summary is emitted when a frame, or
``advance(now_s)``, falls past the end of a window; ``flush()`` emits the
open windows marked ``"partial": true``. Load = bits / (bitrate * w), over the
nominal window length even for a partial window.

Frames with a timestamp before the open window (out of order) are counted in
the open window and in ``out_of_order``. Error frames count as
``error_frames`` (no bits); CAN FD and otherwise unmeasurable frames as
``unsupported_frames`` (no bits, warning rate-limited): a live meter must not
die on a foreign frame, and the summary says what it could not count.
"""
from __future__ import annotations

import logging
import math
import time
from typing import Any, cast

from hil.common.framelen import FRAME_LENGTH_MODES, FrameLengthError, message_length

from .classes import MESSAGE_CLASSES, CachedClassifier, Classifier, id_key

logger = logging.getLogger(__name__)

WindowSummary = dict[str, Any]

# A timestamp within 1 µs before a window boundary counts in the later window.
# Simulated clocks put frames exactly on the 10 ms grid, i.e. on the window
# boundaries, and float rounding of (t - origin) / w (epoch timestamps carry
# ~0.24 µs of float resolution) would otherwise split them between windows at
# random. 1 µs is far below one frame time (>= 47 µs at 1 Mbit/s).
BOUNDARY_EPS_S = 1e-6
MAX_IDS_PER_WINDOW = 256  # IDs of class "other" beyond this in one window: one bucket
OTHER_IDS_KEY = "other"  # the bucket's key in a window's by_id


class _Window:
    __slots__ = (
        "bits",
        "by_class",
        "by_id",
        "error_frames",
        "frames",
        "index",
        "unsupported_frames",
    )

    def __init__(self, index: int) -> None:
        self.index = index
        self.frames = 0
        self.bits = 0
        self.by_id: dict[str, list[int]] = {}
        self.by_class: dict[str, list[int]] = {}
        self.error_frames = 0
        self.unsupported_frames = 0


class BusLoadMeter:
    """Bus load per window (total, per ID, per message class).

    >>> meter = BusLoadMeter(500_000)
    >>> closed = meter.add(msg.timestamp, msg)   # list of window summaries
    """

    def __init__(self, bitrate: int, windows: tuple[float, ...] = (0.1, 1.0),
                 classify: Classifier | None = None, mode: str = "exact",
                 origin_s: float = 0.0, max_gap_windows: int = 10_000) -> None:
        if not (isinstance(bitrate, (int, float)) and bitrate > 0 and math.isfinite(bitrate)):
            raise ValueError(f"bitrate must be a positive number of bit/s, got {bitrate!r}")
        if mode not in FRAME_LENGTH_MODES:
            raise ValueError(f"unknown mode {mode!r}; choose one of "
                             f"{', '.join(FRAME_LENGTH_MODES)}")
        if not windows or any(not (w > 0 and math.isfinite(w)) for w in windows):
            raise ValueError(f"window lengths must be positive seconds, got {windows!r}")
        self.bitrate = bitrate
        self.mode = mode
        self.windows = tuple(float(w) for w in windows)
        self.origin_s = float(origin_s)
        self.max_gap_windows = int(max_gap_windows)
        self._classify = classify if isinstance(classify, CachedClassifier) \
            else CachedClassifier(classify)
        self._open: list[_Window | None] = [None] * len(self.windows)
        # running totals since construction
        self.frames = 0
        self.bits = 0
        self.error_frames = 0
        self.unsupported_frames = 0
        self.out_of_order = 0
        self.skipped_windows = 0
        self._last_warning = -math.inf

    # ------------------------------------------------------------------ input

    def add(self, timestamp_s: float, msg) -> list[WindowSummary]:
        """Count one ``can.Message`` received at ``timestamp_s``; return closed windows."""
        if getattr(msg, "is_error_frame", False):
            closed = self._roll(timestamp_s)
            self.error_frames += 1
            for window in self._opened():
                window.error_frames += 1
            return closed
        try:
            bits = message_length(msg, self.mode)
        except FrameLengthError as exc:
            closed = self._roll(timestamp_s)
            self.unsupported_frames += 1
            for window in self._opened():
                window.unsupported_frames += 1
            self._warn("frame not counted: %s", exc)
            return closed
        return self.add_frame(timestamp_s, msg.arbitration_id, msg.is_extended_id, bits)

    def add_frame(self, timestamp_s: float, arbitration_id: int, is_extended: bool,
                  bits: int) -> list[WindowSummary]:
        """Count a frame whose length in bits is already known."""
        closed = self._roll(timestamp_s)
        key = id_key(arbitration_id, is_extended)
        message_class = self._classify(arbitration_id, is_extended)
        self.frames += 1
        self.bits += bits
        for window in self._opened():
            window.frames += 1
            window.bits += bits
            per_id = window.by_id.get(key)
            if per_id is None:
                if len(window.by_id) >= MAX_IDS_PER_WINDOW and message_class == "other":
                    key = OTHER_IDS_KEY  # a flood of IDs: one bucket per window
                    per_id = window.by_id.get(key)
            if per_id is None:
                window.by_id[key] = [1, bits]
            else:
                per_id[0] += 1
                per_id[1] += bits
            per_class = window.by_class.get(message_class)
            if per_class is None:
                window.by_class[message_class] = [1, bits]
            else:
                per_class[0] += 1
                per_class[1] += bits
        return closed

    def advance(self, now_s: float) -> list[WindowSummary]:
        """Close the windows that ended before ``now_s`` (a silent bus still reports)."""
        return self._roll(now_s, opening=False)

    def flush(self) -> list[WindowSummary]:
        """Emit the open windows as partial summaries and start afresh."""
        closed = []
        for i, window in enumerate(self._open):
            if window is not None:
                closed.append(self._summary(i, window, partial=True))
                self._open[i] = None
        return closed

    # ------------------------------------------------------------------ internals

    def _opened(self) -> list[_Window]:
        # after _roll(opening=True) every slot holds its running window
        return cast("list[_Window]", self._open)

    def _roll(self, timestamp_s: float, opening: bool = True) -> list[WindowSummary]:
        if not math.isfinite(timestamp_s):
            raise ValueError(f"frame timestamp must be finite seconds, got {timestamp_s!r}")
        closed: list[WindowSummary] = []
        for i, length in enumerate(self.windows):
            index = math.floor((timestamp_s - self.origin_s + BOUNDARY_EPS_S) / length)
            window = self._open[i]
            if window is None:
                if opening:
                    self._open[i] = _Window(index)
                continue
            if index < window.index:
                if opening:
                    self.out_of_order += 1
                continue
            if index == window.index:
                continue
            closed.append(self._summary(i, window, partial=False))
            gap = index - window.index - 1
            empties = min(gap, self.max_gap_windows)
            if gap > empties:
                self.skipped_windows += gap - empties
                self._warn("timestamps jumped %.3f s: %d empty %.3f s windows not reported",
                           gap * length, gap - empties, length)
            for k in range(index - empties, index):
                closed.append(self._summary(i, _Window(k), partial=False))
            # the window now running (also after ``advance``: a silent bus keeps reporting)
            self._open[i] = _Window(index)
        closed.sort(key=lambda s: (s["end_s"], s["window_s"]))
        return closed

    def _summary(self, i: int, window: _Window, partial: bool) -> WindowSummary:
        length = self.windows[i]
        capacity = self.bitrate * length  # bits the bus could carry in the window
        start = self.origin_s + window.index * length
        by_class = {}
        for ch in MESSAGE_CLASSES:
            frames, bits = window.by_class.get(ch, (0, 0))
            by_class[ch] = _entry(frames, bits, capacity)
        return {
            "window_s": length,
            "start_s": start,
            "end_s": start + length,
            "bitrate": self.bitrate,
            "mode": self.mode,
            "partial": partial,
            "frames": window.frames,
            "bits": window.bits,
            "load": window.bits / capacity,
            "by_class": by_class,
            "by_id": {key: _entry(f, b, capacity) for key, (f, b) in sorted(window.by_id.items())},
            "error_frames": window.error_frames,
            "unsupported_frames": window.unsupported_frames,
        }

    def _warn(self, fmt: str, *args: Any) -> None:
        now = time.monotonic()  # rate limit only: never used for measurement
        if now - self._last_warning >= 5.0:
            self._last_warning = now
            logger.warning(fmt, *args)

    def totals(self) -> dict[str, int]:
        return {"frames": self.frames, "bits": self.bits, "error_frames": self.error_frames,
                "unsupported_frames": self.unsupported_frames,
                "out_of_order": self.out_of_order, "skipped_windows": self.skipped_windows}


def _entry(frames: int, bits: int, capacity: float) -> dict[str, Any]:
    return {"frames": frames, "bits": bits, "load": bits / capacity}
