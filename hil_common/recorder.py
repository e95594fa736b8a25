"""Bus recorder: python-can's ``can.Logger`` behind a receive loop.

``can.Logger(path)`` picks the format from the suffix (``.log`` = candump
``-l`` format, ``.blf``, ``.asc``, ``.csv``, ...); every format it writes is
read back by ``can.LogReader``. Two ways to drive it:

* :meth:`BusRecorder.poll` drains the bus without blocking (the embedded
  ``hil run``: stepped with plant and controller on one simulated clock;
  the frames carry simulated timestamps there, see ``preserve_timestamps``);
* :func:`record_until` / ``hil record``: a ``can.Notifier`` thread writes
  every frame as it arrives (its own process on SocketCAN), until stopped.

The recorder only listens; it never sends.
"""
from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any, Callable

import can

logger = logging.getLogger(__name__)


class _CountingListener(can.Listener):
    def __init__(self, writer: can.Listener, channel_label: str | int | None = None) -> None:
        self.writer = writer
        self.channel_label = channel_label
        self.counts: dict[int, int] = {}
        self.error_frames = 0
        self.errors: list[str] = []

    def on_message_received(self, msg: can.Message) -> None:
        if msg.is_error_frame:
            self.error_frames += 1
        else:
            self.counts[msg.arbitration_id] = self.counts.get(msg.arbitration_id, 0) + 1
        if self.channel_label is not None:
            msg.channel = self.channel_label
        self.writer.on_message_received(msg)

    def on_error(self, exc: Exception) -> None:
        self.errors.append(repr(exc))
        logger.error("recorder: bus error: %s", exc)

    def stop(self) -> None:
        self.writer.stop()


class BusRecorder:
    """Writes every frame received on ``bus`` to ``path`` (format by suffix)."""

    def __init__(self, bus: can.BusABC, path: str | Path,
                 channel_label: str | int | None = None) -> None:
        """``channel_label`` replaces the frames' channel in the log (the embedded
        run's private virtual channel names mean nothing outside the run; BLF
        needs a small channel number)."""
        self.bus = bus
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._listener = _CountingListener(can.Logger(str(self.path)), channel_label)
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
        self._notifier = can.Notifier(self.bus, [self._listener], timeout=0.1)

    def stop(self) -> None:
        if self._notifier is not None:
            self._notifier.stop(timeout=1.0)
            self._notifier = None
        else:
            self.poll()
        self._listener.stop()

    def summary(self) -> dict[str, Any]:
        counts = self._listener.counts
        return {
            "node": "recorder",
            "path": self.path.name,
            "frames": sum(counts.values()),
            "frames_by_id": {f"0x{key:03X}": value for key, value in sorted(counts.items())},
            "error_frames": self._listener.error_frames,
            "errors": self._listener.errors[:20],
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
