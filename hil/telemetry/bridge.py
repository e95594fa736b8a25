"""The CAN -> Zenoh telemetry bridge (``hil bridge``).

A passive listener: it never transmits on the bus. Each received frame is
decoded through the DBC codec in the listener's thread (so decoding never
waits for Zenoh), turned into a payload (``payloads.py``), and handed to the
:class:`~hil.telemetry.publisher.QueuedPublisher` (bounded queue, DROP).
Undecodable frames are counted per reason and published on
``bridge/undecodable``; nothing a frame contains can stop the bridge.
The bus-load meter (``busload.BusLoadMeter``) sees every frame, decodable or
not, and each closed window is published on ``busload``.

Sources: a live bus (:meth:`Bridge.run`), a recorded log
(:meth:`Bridge.replay`, any python-can log format), or frames pushed in by
the same process (:meth:`Bridge.handle`, :meth:`Bridge.drain` for an
embedded ``hil run`` part).
"""
from __future__ import annotations

import logging
import threading
import time
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

import can

from hil.common.codec import (
    Codec,
    ControllerHeartbeat,
    CounterMonitor,
    FrameError,
    PlantMotion,
    PlantPose,
    PlantStatus,
    SteeringCommand,
    TractionCommand,
)
from hil.common.ratelimit import RateLimitedLog

from .payloads import (
    StatePairer,
    command_payload,
    heartbeat_payload,
    status_payload,
    undecodable_payload,
)

if TYPE_CHECKING:
    from .publisher import QueuedPublisher

logger = logging.getLogger(__name__)

WALL_CLOCK_TOLERANCE_S = 3600.0  # frame timestamps within this of time.time() are wall-clock


class Bridge:
    def __init__(self, publisher: QueuedPublisher, codec: Codec | None = None, *,
                 bitrate: int = 500_000, busload_windows: tuple[float, ...] = (0.1, 1.0),
                 stats_period_s: float = 1.0, publish_undecodable: bool = True) -> None:
        self.publisher = publisher
        self.codec = codec or Codec()
        self.counters = CounterMonitor()
        self.pairer = StatePairer()
        self.publish_undecodable = publish_undecodable
        self.meter: Any = None
        if busload_windows:
            try:
                from hil.busload.meter import BusLoadMeter

                self.meter = BusLoadMeter(bitrate, windows=tuple(busload_windows),
                                          classify=self.codec.message_class)
            except ImportError as exc:  # pragma: no cover - busload is part of the project
                logger.warning("busload meter not available (%s): no busload topic", exc)
        self.frames_rx = 0
        self.decoded = 0
        self.undecodable = 0
        self.undecodable_by_reason: dict[str, int] = {}
        self.counter_anomalies: dict[str, int] = {"repeated": 0, "skipped": 0}
        self.by_message: dict[str, int] = {}
        self.busload_windows = 0
        self.busload_windows_skipped = 0
        self._n_windows = max(1, len(busload_windows or ()))
        self._last_bus_time: float | None = None
        self._log = RateLimitedLog(logger, 5.0)
        publisher.add_periodic("bridge/stats", self.stats, stats_period_s)
        publisher.add_query_handler("bridge/stats", self.stats)

    # -------------------------------------------------------------- per frame
    def handle(self, msg: can.Message) -> None:
        """Decode one received frame and queue what it says (never raises
        for anything in the frame)."""
        self.frames_rx += 1
        bus_time = float(msg.timestamp or 0.0)
        self._last_bus_time = bus_time
        if self.meter is not None:
            try:
                self._busload_many(self.meter.add(bus_time, msg))
            except Exception as exc:  # noqa: BLE001 - the meter must not stop the bridge
                self._log.warning("meter", time.monotonic(), "bus-load meter: %s", exc)
        try:
            frame = self.codec.decode(msg)
        except FrameError as exc:
            self._undecodable(msg, exc.reason, exc.message)
            return
        except Exception as exc:  # noqa: BLE001 - a codec bug must not stop the bridge
            self._undecodable(msg, "decoder", f"{type(exc).__name__}: {exc}")
            return
        self.decoded += 1
        name = type(frame).__name__
        self.by_message[name] = self.by_message.get(name, 0) + 1
        submit = self.publisher.submit
        if isinstance(frame, (PlantPose, PlantMotion)):
            self._counter(msg.arbitration_id, frame.counter)
            state = self.pairer.add(frame, bus_time)
            if state is not None:
                submit("state", state)
            return
        check = self._counter(msg.arbitration_id, frame.counter)
        if isinstance(frame, (TractionCommand, SteeringCommand)):
            topic, payload = command_payload(frame, bus_time, check)
            submit(topic, payload)
        elif isinstance(frame, ControllerHeartbeat):
            submit("heartbeat", heartbeat_payload(frame, bus_time, check))
        elif isinstance(frame, PlantStatus):
            submit("status", status_payload(frame, bus_time, check))

    def _counter(self, arbitration_id: int, counter: int) -> str:
        verdict = self.counters.check(arbitration_id, counter)
        if verdict in self.counter_anomalies:
            self.counter_anomalies[verdict] += 1
        return verdict

    def _undecodable(self, msg: can.Message, reason: str, message: str) -> None:
        self.undecodable += 1
        self.undecodable_by_reason[reason] = self.undecodable_by_reason.get(reason, 0) + 1
        self._log.warning(f"undecodable-{reason}", time.monotonic(),
                          "undecodable frame 0x%X: %s: %s", msg.arbitration_id, reason, message)
        if self.publish_undecodable:
            try:
                payload = undecodable_payload(msg, reason, message, self.undecodable)
            except Exception:  # noqa: BLE001 - a frame too odd even to describe
                payload = {"bus_time_s": 0.0, "arbitration_id": 0, "is_extended": False,
                           "dlc": 0, "data_hex": "", "reason": reason,
                           "message": message[:200], "count": self.undecodable}
            self.publisher.submit("bridge/undecodable", payload)

    def _busload(self, summary: dict[str, Any]) -> None:
        self.busload_windows += 1
        self.publisher.submit("busload", summary)

    def _busload_many(self, summaries: list[dict[str, Any]]) -> None:
        """Publish closed windows; after a jump of the bus clock (a replayed
        log, a restarted sender) the meter closes many empty windows at once:
        only the newest window of each length is published, the rest counted
        in ``busload_windows_skipped``."""
        if len(summaries) > 2 * self._n_windows:
            newest: dict[float, dict[str, Any]] = {}
            for summary in summaries:
                newest[summary["window_s"]] = summary
            self.busload_windows_skipped += len(summaries) - len(newest)
            summaries = sorted(newest.values(), key=lambda s: (s["end_s"], s["window_s"]))
        for summary in summaries:
            self._busload(summary)

    def advance(self, now_s: float) -> None:
        """Close bus-load windows that ended before ``now_s`` (bus clock),
        for a quiet bus."""
        if self.meter is None:
            return
        self._busload_many(self.meter.advance(now_s))

    def flush_busload(self) -> None:
        if self.meter is not None:
            self._busload_many(self.meter.flush())

    def stats(self) -> dict[str, Any]:
        return {"frames_rx": self.frames_rx, "decoded": self.decoded,
                "undecodable": self.undecodable,
                "undecodable_by_reason": dict(self.undecodable_by_reason),
                "state_samples": self.pairer.samples, "state_unpaired": self.pairer.unpaired,
                "counter_anomalies": dict(self.counter_anomalies),
                "by_message": dict(self.by_message),
                "busload_windows": self.busload_windows,
                "busload_windows_skipped": self.busload_windows_skipped,
                **self.publisher.stats()}

    # ---------------------------------------------------------------- sources
    def drain(self, bus: can.BusABC, max_frames: int = 100_000) -> int:
        """Handle every frame already waiting on ``bus`` (non-blocking)."""
        n = 0
        while n < max_frames:
            msg = bus.recv(timeout=0.0)
            if msg is None:
                break
            self.handle(msg)
            n += 1
        return n

    def run(self, bus: can.BusABC, stop: threading.Event, duration_s: float | None = None,
            poll_s: float = 0.1) -> None:
        """Listen on ``bus`` until ``stop`` is set (or ``duration_s`` passed).
        A bus error is logged (rate-limited) and retried; it never raises."""
        end = None if duration_s is None else time.monotonic() + duration_s
        while not stop.is_set() and (end is None or time.monotonic() < end):
            try:
                msg = bus.recv(timeout=poll_s)
            except (can.CanError, OSError, ValueError) as exc:
                self._log.warning("bus", time.monotonic(), "CAN receive failed: %s", exc)
                stop.wait(poll_s)
                continue
            if msg is not None:
                self.handle(msg)
                # whatever else is already waiting, without blocking (fewer
                # thread hand-offs under load)
                for _ in range(256):
                    try:
                        msg = bus.recv(timeout=0.0)
                    except (can.CanError, OSError, ValueError):
                        break
                    if msg is None:
                        break
                    self.handle(msg)
            else:
                now = time.time()
                last = self._last_bus_time
                if last is not None and abs(now - last) < WALL_CLOCK_TOLERANCE_S:
                    self.advance(now)

    def replay(self, messages: Iterable[can.Message], speed: float = 1.0,
               stop: threading.Event | None = None, duration_s: float | None = None) -> int:
        """Feed recorded frames; ``speed`` 1.0 = recorded pace, 0 = as fast
        as possible; ``duration_s``: only the frames stamped within that much
        log time of the first (whatever the pace). Returns the number of frames
        handled."""
        n = 0
        start_wall = time.monotonic()
        first_ts: float | None = None
        for msg in messages:
            if stop is not None and stop.is_set():
                break
            if first_ts is None:
                first_ts = msg.timestamp
            if duration_s is not None and not msg.timestamp - first_ts <= duration_s:
                break
            if speed > 0:
                due = start_wall + (msg.timestamp - first_ts) / speed
                delay = due - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            self.handle(msg)
            n += 1
        self.flush_busload()
        return n
