"""Bus recorder: python-can's ``can.Logger`` behind a receive loop.

``can.Logger(path)`` picks the format from the suffix (``.log`` = candump
``-l`` format, ``.blf``, ``.asc``, ``.csv``, ``.mf4``, ...); every format it
writes is read back by ``can.LogReader``. Two ways to drive it:

* :meth:`BusRecorder.poll` drains the bus without blocking (the embedded
  ``hil run``: stepped with plant and controller on one simulated clock;
  the frames carry simulated timestamps there, see ``preserve_timestamps``,
  and are logged at :func:`log_time_offset` + t, real epoch times);
* :func:`record_until` / ``hil record``: a ``can.Notifier`` thread writes
  every frame as it arrives (its own process on SocketCAN), until stopped.

The recorder only listens; it never sends.

MF4 (ASAM MDF 4, through python-can's ``MF4Writer`` and the ``asammdf``
package): :func:`open_log_writer` returns a writer that differs from
``can.Logger("x.mf4")`` in two ways. The file's start time is the whole
second at or before the first frame, not the moment the writer was made:
MF4 stores times relative to the start time, so an embedded run's frames on
the simulated clock (0 .. 50 s) would otherwise be stored as about −1.8e9 s
(rounded to 2.4e-7 s, and shown so by MDF tools); from a whole second at or
before the frame, ``t − start`` and back are exact in float64 for both
clocks. And classical data frames are handed to asammdf in blocks of
``MF4_BLOCK`` frames instead of one by one (asammdf's per-call cost is
about 0.2-0.6 ms a frame here).
"""
from __future__ import annotations

import copy
import functools
import logging
import math
import time
from collections.abc import Callable
from datetime import UTC
from pathlib import Path
from typing import Any

import can

from hil.common.errors import UsageError
from hil.common.idcounts import IdCounts

logger = logging.getLogger(__name__)


MF4_BLOCK = 4096  # classical data frames per asammdf append


class LogFormatError(UsageError):
    """A log format this installation cannot write (e.g. MF4 without asammdf)."""


def open_log_writer(path: str | Path) -> can.Listener:
    """``can.Logger(path)``; for ``.mf4`` the writer described in the module doc."""
    path = Path(path)
    if path.suffix.lower() != ".mf4":
        return can.Logger(str(path))
    try:
        return _mf4_writer_class()(str(path))
    except NotImplementedError as exc:  # python-can: asammdf not installed
        raise LogFormatError(f"{path}: writing MF4 needs the asammdf package "
                             f"(pip install asammdf): {exc}") from None


def _bus_channel(channel: Any) -> int | None:
    """MF4's BusChannel (uint8) of a python-can channel: the trailing number of
    its name (``can1`` -> 1, as python-can), None (stored as 0) when there is
    none or it does not fit (a virtual channel named ``run-3f2a9187``)."""
    number = can.util.channel2int(channel)
    return number if number is not None and 0 <= number <= 255 else None


@functools.lru_cache(maxsize=1)
def _mf4_writer_class() -> type:
    import numpy as np
    from can.io import mf4

    class BlockMF4Writer(mf4.MF4Writer):
        """python-can's MF4 writer with the start time at the first frame's whole
        second and classical data frames appended in blocks (module doc)."""

        def __init__(self, *args, **kwargs) -> None:
            super().__init__(*args, **kwargs)
            self._origin_set = False
            self._stopped = False
            self._pending: list[can.Message] = []

        def _set_origin(self, timestamp: float | None) -> None:
            from datetime import datetime

            origin = math.floor(timestamp) if timestamp is not None \
                and math.isfinite(timestamp) else 0
            self._mdf.header.start_time = datetime.fromtimestamp(origin, UTC)
            self._start_time = float(origin)
            self.last_timestamp = float(origin)
            self._origin_set = True

        def on_message_received(self, msg: can.Message) -> None:
            if not self._origin_set:
                self._set_origin(msg.timestamp)
            if msg.is_remote_frame or msg.is_error_frame or msg.is_fd:
                self._flush()  # FD data frames share the data-frame group: keep the order
                if _bus_channel(msg.channel) is None and msg.channel is not None:
                    msg = copy.copy(msg)
                    msg.channel = None
                super().on_message_received(msg)
                return
            self._pending.append(msg)
            if len(self._pending) >= MF4_BLOCK:
                self._flush()

        def _flush(self) -> None:
            pending, self._pending = self._pending, []
            if not pending:
                return
            n = len(pending)
            rows = np.zeros(n, dtype=mf4.STD_DTYPE)
            stamps = np.empty(n, dtype="<f8")
            channel = rows["CAN_DataFrame.BusChannel"]
            ids = rows["CAN_DataFrame.ID"]
            ide = rows["CAN_DataFrame.IDE"]
            dlc = rows["CAN_DataFrame.DLC"]
            length = rows["CAN_DataFrame.DataLength"]
            data = rows["CAN_DataFrame.DataBytes"]
            direction = rows["CAN_DataFrame.Dir"]
            for i, msg in enumerate(pending):
                timestamp = msg.timestamp
                if timestamp is None:  # as python-can: the last timestamp written
                    timestamp = self.last_timestamp
                else:
                    self.last_timestamp = max(self.last_timestamp, timestamp)
                stamps[i] = timestamp - self._start_time
                number = _bus_channel(msg.channel)
                if number is not None:
                    channel[i] = number
                ids[i] = msg.arbitration_id
                ide[i] = msg.is_extended_id
                dlc[i] = msg.dlc
                size = len(msg.data)
                length[i] = size
                data[i, :size] = msg.data
                direction[i] = 0 if msg.is_rx else 1
            self._mdf.extend(0, [(stamps, None), (rows, None)])

        def stop(self) -> None:
            # a can.Notifier stops its listeners, then BusRecorder.stop stops its own
            # once more: saving twice would fail on the closed file
            if self._stopped:
                return
            self._stopped = True
            self._flush()
            super().stop()

    return BlockMF4Writer


def log_time_offset(wall_s: float | None = None) -> float:
    """The epoch time a run's simulated t = 0 is logged at: the run's start wall
    time, floored to the whole second. Whole seconds keep the simulated time's
    decimals exact in the log (candump's "%f": 1766543807.010000 is t = 0.01 s),
    and ``t = timestamp - offset`` reads back exactly to the microsecond."""
    return float(math.floor(time.time() if wall_s is None else wall_s))


def run_time_s(timestamp: float, log_time_offset_s: float | None) -> float:
    """A logged timestamp back on the run's own clock: minus the log's offset
    (run.json ``log_time_offset_s``; None or 0: the log is on that clock
    already), to the microsecond (the resolution of a candump log: with a whole
    second offset the result is the run's time exactly as it was logged)."""
    if not log_time_offset_s:
        return timestamp
    return round((timestamp - log_time_offset_s) * 1e6) / 1e6


class _CountingListener(can.Listener):
    def __init__(self, writer: can.Listener, channel_label: str | int | None = None,
                 time_offset_s: float = 0.0) -> None:
        self.writer = writer
        self.channel_label = channel_label
        self.time_offset_s = time_offset_s
        self.counts = IdCounts()  # bounded: a flood of IDs is one bucket
        self.error_frames = 0
        self.errors: list[str] = []

    def on_message_received(self, msg: can.Message) -> None:
        if msg.is_error_frame:
            self.error_frames += 1
        else:
            self.counts.add(msg.arbitration_id)
        if self.channel_label is not None:
            msg.channel = self.channel_label
        if self.time_offset_s and msg.timestamp is not None:
            msg.timestamp += self.time_offset_s  # the recorder's own copy of the frame
        self.writer.on_message_received(msg)

    def on_error(self, exc: Exception) -> None:
        self.errors.append(repr(exc))
        logger.error("recorder: bus error: %s", exc)

    def stop(self) -> None:
        self.writer.stop()


class _Forwarder(can.Listener):
    """The notifier's listener: hands frames on, leaves closing the log to
    :meth:`BusRecorder.stop` (a notifier stops its listeners when it stops,
    before the frames still queued on the bus are read)."""

    def __init__(self, target: can.Listener) -> None:
        self.target = target

    def on_message_received(self, msg: can.Message) -> None:
        self.target.on_message_received(msg)

    def on_error(self, exc: Exception) -> None:
        self.target.on_error(exc)

    def stop(self) -> None:
        pass


class BusRecorder:
    """Writes every frame received on ``bus`` to ``path`` (format by suffix)."""

    def __init__(self, bus: can.BusABC, path: str | Path,
                 channel_label: str | int | None = None, time_offset_s: float = 0.0) -> None:
        """``channel_label`` replaces the frames' channel in the log (the embedded
        run's private virtual channel names mean nothing outside the run; BLF
        needs a small channel number). ``time_offset_s`` is added to every
        timestamp written (:func:`log_time_offset`: a run on the simulated clock
        logs epoch times that CAN tools read; the frames in the run keep theirs)."""
        self.bus = bus
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.time_offset_s = float(time_offset_s)
        self._listener = _CountingListener(open_log_writer(self.path), channel_label,
                                           self.time_offset_s)
        self._notifier: can.Notifier | None = None
        self.started_wall_s = time.time()

    def poll(self, now_s: float | None = None) -> int:
        count = 0
        while True:
            msg = self.bus.recv(timeout=0.0)
            if msg is None:
                return count
            self._listener.on_message_received(msg)
            count += 1

    def start_notifier(self) -> None:
        """Record from a background thread (``can.Notifier``)."""
        self._notifier = can.Notifier(self.bus, [_Forwarder(self._listener)], timeout=0.1)

    def stop(self) -> None:
        """Every frame received until now is in the log, then the log is closed:
        the notifier's thread is stopped first and what it had not yet read
        (frames queued while it stopped) is drained here."""
        if self._notifier is not None:
            self._notifier.stop(timeout=1.0)  # joins its thread; our forwarder ignores stop
            self._notifier = None
        try:
            self.poll()
        except (can.CanError, OSError, ValueError) as exc:  # the bus went away: keep the log
            self._listener.on_error(exc)
        self._listener.stop()  # once: a second stop fails on BLF's closed file

    def summary(self) -> dict[str, Any]:
        counts = self._listener.counts
        return {
            "node": "recorder",
            "path": self.path.name,
            "frames": counts.total,
            "frames_by_id": {f"0x{key:03X}": value for key, value in sorted(counts.items())},
            **({"frames_other": counts.other_summary()} if counts.other_frames else {}),
            "error_frames": self._listener.error_frames,
            "errors": self._listener.errors[:20],
            "time_offset_s": self.time_offset_s,
        }


def record_until(bus: can.BusABC, path: str | Path, should_stop: Callable[[], bool],
                 poll_s: float = 0.05) -> dict[str, Any]:
    """Record with a ``can.Notifier`` until ``should_stop()``; returns the summary."""
    recorder = BusRecorder(bus, path)
    recorder.start_notifier()
    try:
        while not should_stop():
            time.sleep(poll_s)
    finally:
        recorder.stop()
    return recorder.summary()
