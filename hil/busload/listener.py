"""Passive live bus-load listener: receives, never sends.

Two threads: a reader that only calls ``bus.recv`` and puts each frame into a
bounded queue (so the kernel socket buffer is drained quickly), and a worker
that feeds the ``BusLoadMeter`` and hands every closed window to
``on_window``. If the worker falls behind and the queue is full, the reader
drops the frame and counts it (``dropped``): the listener reports its own
drops instead of silently under-counting. ``received`` counts every frame the
reader got from the bus. A bus error (interface gone) stops the listener and
is kept in ``error``. Drops inside the kernel (socket receive buffer full)
are not visible through python-can: the listener enlarges the SocketCAN
receive buffer (8 MiB requested) so bursts wait there, and the ``hil`` tier
checks the count against candump's.

Windows are closed by frame timestamps (``msg.timestamp``, the receive time
python-can reports, on the bus interface's clock: wall-clock seconds for
SocketCAN and the virtual bus) and, on a silent bus, by ``advance`` with
``time.time()`` minus a margin (0.5 s), and only when the reader has received
nothing for a poll interval (a reader working through a backlog is not a
silent bus). A frame that still arrives after its window closed is counted in
the open window and in ``meter_out_of_order``.
"""
from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .meter import BusLoadMeter, WindowSummary

logger = logging.getLogger(__name__)

_STOP = object()


class BusLoadListener:
    def __init__(self, bus, meter: BusLoadMeter,
                 on_window: Callable[[WindowSummary], None] | None = None,
                 queue_size: int = 65536, poll_s: float = 0.05,
                 close_margin_s: float = 0.5, rcvbuf_bytes: int | None = 32 << 20) -> None:
        self.bus = bus
        self.meter = meter
        self.on_window = on_window
        self.poll_s = poll_s
        self.close_margin_s = close_margin_s
        self._queue: queue.Queue = queue.Queue(maxsize=queue_size)
        self._stop = threading.Event()
        self._reader: threading.Thread | None = None
        self._worker: threading.Thread | None = None
        self.received = 0  # frames read from the bus
        self.processed = 0  # frames counted by the meter
        self.dropped = 0  # frames lost because the worker fell behind (queue full)
        self.max_queue_depth = 0
        self.error: BaseException | None = None
        self._last_rx = time.monotonic()  # when the reader last got a frame
        self.windows: list[WindowSummary] = []  # kept when no on_window is given
        self.rcvbuf_bytes = _enlarge_receive_buffer(bus, rcvbuf_bytes)

    # ------------------------------------------------------------------ control

    def start(self) -> BusLoadListener:
        self._reader = threading.Thread(target=self._read_loop, name="busload-reader",
                                        daemon=True)
        self._worker = threading.Thread(target=self._work_loop, name="busload-worker",
                                        daemon=True)
        self._worker.start()
        self._reader.start()
        return self

    def stop(self, flush: bool = True) -> dict[str, Any]:
        """Stop reading, count what is queued, emit the open windows; return stats."""
        self._stop.set()
        if self._reader is not None:
            self._reader.join()
        self._queue.put(_STOP)
        if self._worker is not None:
            self._worker.join()
        if flush:
            for window in self.meter.flush():
                self._emit(window)
        return self.stats()

    def stats(self) -> dict[str, Any]:
        return {"received": self.received, "processed": self.processed,
                "dropped": self.dropped, "max_queue_depth": self.max_queue_depth,
                "error": None if self.error is None else str(self.error),
                "socket_rcvbuf_bytes": self.rcvbuf_bytes,
                **{f"meter_{k}": v for k, v in self.meter.totals().items()}}

    @property
    def failed(self) -> bool:
        return self.error is not None

    # ------------------------------------------------------------------ threads

    def _read_loop(self) -> None:
        recv = self.bus.recv
        put = self._queue.put_nowait
        while not self._stop.is_set():
            try:
                msg = recv(self.poll_s)
            except Exception as exc:  # noqa: BLE001 - bus gone or down: stop, keep the reason
                self.error = exc
                logger.error("bus-load listener stopped: bus receive failed: %s", exc)
                self._stop.set()
                break
            if msg is None:
                continue
            self._last_rx = time.monotonic()
            self.received += 1
            try:
                put(msg)
            except queue.Full:
                self.dropped += 1
        self._stop.set()

    def _work_loop(self) -> None:
        get = self._queue.get
        while True:
            try:
                msg = get(timeout=self.poll_s)
            except queue.Empty:
                # a silent bus (not a reader busy with a backlog): close ended windows
                if time.monotonic() - self._last_rx >= self.poll_s:
                    now = time.time()  # the frames' clock; only to close windows
                    for window in self.meter.advance(now - self.close_margin_s):
                        self._emit(window)
                continue
            if msg is _STOP:
                break
            depth = self._queue.qsize()
            if depth > self.max_queue_depth:
                self.max_queue_depth = depth
            stamp = msg.timestamp if msg.timestamp else time.time()
            for window in self.meter.add(stamp, msg):
                self._emit(window)
            self.processed += 1

    def _emit(self, window: WindowSummary) -> None:
        window = dict(window, listener_dropped=self.dropped)
        if self.on_window is None:
            self.windows.append(window)
            return
        try:
            self.on_window(window)
        except Exception:  # a consumer bug must not stop the measurement
            logger.exception("bus-load window consumer failed")


def _enlarge_receive_buffer(bus, size: int | None) -> int | None:
    """A bigger kernel receive buffer for a SocketCAN bus (python-can exposes its
    ``socket``): bursts wait in the kernel instead of being dropped there, where
    python-can cannot see the drops. Returns the buffer size in effect, or None.

    Sizing: the kernel charges about 1 KiB per queued CAN frame (the skb's
    truesize) and doubles the requested size; the default 32 MiB request holds
    some 60,000 frames, 15 s of a fully loaded 500 kbit/s bus the reader could
    not drain at all (in the slow test VM, 16 MiB lost 1,423 of a 20,000-frame
    burst at 4,000 frames/s)."""
    import socket

    sock = getattr(bus, "socket", None)
    if size is None or not isinstance(sock, socket.socket):
        return None
    # SO_RCVBUFFORCE (33 on Linux; not exported by Python's socket module) passes
    # net.core.rmem_max when we have CAP_NET_ADMIN (root in the test VM)
    for option in (getattr(socket, "SO_RCVBUFFORCE", 33), socket.SO_RCVBUF):
        if option is None:
            continue
        try:
            sock.setsockopt(socket.SOL_SOCKET, option, size)
            break
        except OSError:  # SO_RCVBUFFORCE needs CAP_NET_ADMIN; SO_RCVBUF is capped
            continue
    try:
        return sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    except OSError:
        return None
