"""Bounded queue -> publisher thread -> Zenoh (congestion control DROP).

The producer (the bridge's CAN listener, the controller's telemetry sink)
calls :meth:`QueuedPublisher.submit`, which never blocks: it appends to a
bounded deque or, when the deque is full, drops the sample and counts it
(``queue_drops``). The publisher thread owns the Zenoh session: it opens it
(retrying every ``retry_s`` while it cannot: a client with no router yet;
samples taken off the queue meanwhile are counted in ``no_session_drops``),
serialises each sample to JSON, keeps the latest sample of every key for the
queryable, and puts with ``CongestionControl.DROP`` so a slow or absent
subscriber never stalls it. One queryable on ``<prefix>/<vehicle>/**``
answers a ``get`` with the latest sample of every matching key, plus computed
replies (``bridge/stats``, ``run/summary``) registered by the owner.

``lossless=True`` (simulated-clock runs only, where nothing real waits on
the bus) makes ``submit`` wait for room instead of dropping, and puts with
``CongestionControl.BLOCK``: a simulation that runs 20x faster than real
time would otherwise lose samples in zenoh's own queues.
"""
from __future__ import annotations

import atexit
import collections
import json
import logging
import threading
import time
import weakref
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from hil.common.ratelimit import RateLimitedLog

from .config import ZenohOptions, build_config, describe
from .payloads import json_safe

if TYPE_CHECKING:
    from .keys import KeySpace

logger = logging.getLogger(__name__)

DEFAULT_CAPACITY = 8192  # samples (≈ 2 s of a fully loaded 500 kbit/s bus)
# Queries and matching changes reach the publisher thread through zenoh's FIFO
# channels, never as Python callbacks: a zenoh thread that calls into Python
# while the interpreter exits aborts the process ("FATAL: exception not
# rethrown", seen as exit -6 of a bench whose run had finished).
QUERY_BACKLOG = 256  # queries waiting for the publisher thread
MATCHING_BACKLOG = 16  # matching-status changes waiting, per publisher
SERVE_PERIOD_S = 0.005  # how often a busy publisher thread looks at them [s]

# publishers still running at interpreter exit are closed first: a zenoh
# session torn down by the interpreter's finalisation (its native threads calling
# back into a dying interpreter) can abort the process
_LIVE: weakref.WeakSet[QueuedPublisher] = weakref.WeakSet()


@atexit.register
def _close_all() -> None:
    for publisher in list(_LIVE):
        try:
            publisher.close(timeout_s=1.0)
        except Exception:  # noqa: BLE001 - best effort at exit
            pass


class QueuedPublisher:
    def __init__(self, keys: KeySpace, options: ZenohOptions | None = None, *,
                 default_mode: str = "client", capacity: int = DEFAULT_CAPACITY,
                 retry_s: float = 1.0, queryable: bool = True, lossless: bool = False,
                 name: str = "telemetry", wake_threshold: int = 1,
                 poll_s: float = 0.05) -> None:
        if capacity < 1:
            raise ValueError(f"queue capacity must be >= 1, got {capacity}")
        self.keys = keys
        self.config = build_config(options, default_mode)  # fails early on a bad config
        self.capacity = capacity
        self.retry_s = retry_s
        self.want_queryable = queryable
        self.lossless = lossless
        self.name = name
        # submit wakes the publisher thread once the queue holds wake_threshold
        # samples; otherwise the thread looks every poll_s (a control loop's
        # publish then never wakes a thread in the middle of its cycle)
        self.wake_threshold = max(1, int(wake_threshold))
        self.poll_s = poll_s
        self._queue: collections.deque[tuple[str, dict[str, Any]]] = collections.deque()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()  # latest cache + handlers (queryable thread)
        self._latest: dict[str, tuple[Any, bytes]] = {}  # key -> (KeyExpr, json bytes)
        self._handlers: dict[str, Callable[[], dict[str, Any]]] = {}
        self._periodic: list[list[Any]] = []  # [topic, fn, period_s, next_due]
        self._seq: dict[str, int] = {}
        self._session: Any = None
        self._busy = False  # publisher thread is between popleft and the end of _publish
        self._queryable: Any = None
        self._publishers: dict[str, Any] = {}
        self._matching: dict[str, bool] = {}
        self._listeners: dict[str, Any] = {}  # key -> its matching listener (FIFO)
        #: called as observe(topic, payload) in the publisher thread for every sample
        self.observe: Callable[[str, dict[str, Any]], None] | None = None
        self._keyexprs: dict[str, Any] = {}
        self._log = RateLimitedLog(logger, 5.0)
        self._t0 = time.monotonic()
        # counters (written by one thread each; read for stats)
        self.submitted = 0
        self.queue_drops = 0
        self.no_session_drops = 0
        self.published = 0
        self.publish_errors = 0
        self.serialise_errors = 0
        self.unmatched_puts = 0
        self.session_opens = 0

    # ------------------------------------------------------------ producer side
    def submit(self, topic: str, payload: dict[str, Any]) -> bool:
        """Queue ``payload`` for ``<base>/<topic>``; False if it was dropped."""
        seq = self._seq.get(topic, 0)
        self._seq[topic] = seq + 1
        item = (topic, {**payload, "wall_time_s": time.time(), "seq": seq})
        if len(self._queue) >= self.capacity:
            if not self.lossless:
                self.queue_drops += 1
                return False
            while len(self._queue) >= self.capacity and not self._stop.is_set():
                self._wake.set()
                time.sleep(0.0005)
        self._queue.append(item)
        self.submitted += 1
        if len(self._queue) >= self.wake_threshold and not self._wake.is_set():
            self._wake.set()
        return True

    def add_query_handler(self, topic: str, handler: Callable[[], dict[str, Any]]) -> None:
        """``get`` on ``<base>/<topic>`` answers ``handler()`` (computed now)."""
        with self._lock:
            self._handlers[topic] = handler

    def add_periodic(self, topic: str, handler: Callable[[], dict[str, Any] | None],
                     period_s: float) -> None:
        """Publish ``handler()`` on ``topic`` every ``period_s`` (publisher thread;
        a handler returning None skips that time)."""
        self._periodic.append([topic, handler, period_s, time.monotonic() + period_s])

    def stats(self) -> dict[str, Any]:
        return {"published": self.published, "queue_drops": self.queue_drops,
                "no_session_drops": self.no_session_drops,
                "publish_errors": self.publish_errors, "unmatched_puts": self.unmatched_puts,
                "queue_depth": len(self._queue), "queue_capacity": self.capacity,
                "session_open": self._session is not None,
                "session_opens": self.session_opens,
                "uptime_s": time.monotonic() - self._t0}

    @property
    def session_open(self) -> bool:
        return self._session is not None

    # ----------------------------------------------------------------- lifecycle
    def start(self) -> QueuedPublisher:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name=f"{self.name}-publisher",
                                            daemon=True)
            self._thread.start()
            _LIVE.add(self)
        return self

    def wait_session(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self._session is not None:
                return True
            time.sleep(0.01)
        return self._session is not None

    def flush(self, timeout_s: float = 2.0) -> bool:
        """Wait until the queue is empty (True) or ``timeout_s`` passed."""
        deadline = time.monotonic() + timeout_s
        while (self._queue or self._busy) and time.monotonic() < deadline:
            self._wake.set()
            time.sleep(0.002)
        return not (self._queue or self._busy)

    def close(self, timeout_s: float = 2.0) -> None:
        if self._thread is not None and self._session is not None:
            self.flush(timeout_s)
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            # the thread closes the session itself; give zenoh time for that
            self._thread.join(timeout_s + 10.0)
            if self._thread.is_alive():
                logger.warning("%s publisher thread did not stop in time", self.name)
        self._thread = None
        _LIVE.discard(self)

    # ----------------------------------------------------------- publisher side
    def _open(self) -> bool:
        import zenoh

        try:
            session = zenoh.open(self.config)
        except Exception as exc:  # noqa: BLE001 - zenoh.ZError: no router reachable yet
            self._log.warning("open", time.monotonic(),
                              "%s: cannot open zenoh session (%s): %s; retrying every %.1f s",
                              self.name, describe(self.config), exc, self.retry_s)
            return False
        self._session = session
        self.session_opens += 1
        logger.info("%s: zenoh session open (%s)", self.name, describe(self.config))
        if self.want_queryable:
            try:
                self._queryable = session.declare_queryable(
                    self.keys.all, zenoh.handlers.FifoChannel(QUERY_BACKLOG))
            except Exception as exc:  # noqa: BLE001 - optional: samples still go out
                logger.warning("%s: cannot declare queryable on %s: %s", self.name,
                               self.keys.all, exc)
        return True

    def _publisher(self, key: str) -> Any:
        pub = self._publishers.get(key)
        if pub is None:
            import zenoh

            # DROP: a slow or absent subscriber never stalls us. Lossless mode
            # (simulated-clock runs only) blocks instead: nothing real waits.
            congestion = (zenoh.CongestionControl.BLOCK if self.lossless
                          else zenoh.CongestionControl.DROP)
            pub = self._session.declare_publisher(
                key, encoding=zenoh.Encoding.APPLICATION_JSON,
                congestion_control=congestion)
            self._matching[key] = bool(pub.matching_status.matching)
            self._listeners[key] = pub.declare_matching_listener(
                zenoh.handlers.FifoChannel(MATCHING_BACKLOG))
            self._publishers[key] = pub
        return pub

    def _publish(self, topic: str, payload: dict[str, Any]) -> None:
        entry = self._keyexprs.get(topic)
        if entry is None:
            import zenoh

            key = self.keys.key(topic)
            entry = (key, zenoh.KeyExpr(key))
            self._keyexprs[topic] = entry
        key = entry[0]
        if self.observe is not None:
            try:
                self.observe(topic, payload)
            except Exception:  # noqa: BLE001 - an observer bug must not stop publishing
                self._log.warning("observe", time.monotonic(), "%s: observer failed on %s",
                                  self.name, topic)
        try:
            data = json.dumps(json_safe(payload), allow_nan=False,
                              separators=(",", ":")).encode()
        except (TypeError, ValueError) as exc:
            self.serialise_errors += 1
            self._log.warning("json", time.monotonic(), "%s: cannot serialise %s: %s",
                              self.name, topic, exc)
            return
        with self._lock:
            self._latest[key] = (entry[1], data)
        if self._session is None:
            self.no_session_drops += 1
            return
        try:
            self._publisher(key).put(data)
        except Exception as exc:  # noqa: BLE001 - a failed put is counted; publishing goes on
            self.publish_errors += 1
            self._log.warning("put", time.monotonic(), "%s: put on %s failed: %s",
                              self.name, key, exc)
            return
        self.published += 1
        if not self._matching.get(key, True):
            self.unmatched_puts += 1

    def _serve(self) -> None:
        """Answer the queries and take the matching changes that zenoh queued."""
        if self._queryable is not None:
            while (query := self._queryable.try_recv()) is not None:
                self._on_query(query)
        for key, listener in self._listeners.items():
            while (status := listener.try_recv()) is not None:
                self._matching[key] = bool(status.matching)

    def _run(self) -> None:
        next_open = next_serve = 0.0
        queue = self._queue
        while True:
            now = time.monotonic()
            if self._session is None and now >= next_open and not self._stop.is_set():
                if not self._open():
                    next_open = now + self.retry_s
            if self._session is not None and now >= next_serve:
                next_serve = now + SERVE_PERIOD_S
                try:
                    self._serve()
                except Exception:  # noqa: BLE001 - the publisher thread must not die
                    logger.exception("%s: serving queries failed", self.name)
            self._busy = True
            try:
                topic, payload = queue.popleft()
            except IndexError:
                self._busy = False
                if self._stop.is_set():
                    break
                self._run_periodic(now)
                self._wake.clear()
                if queue:
                    continue
                self._wake.wait(self.poll_s)
                continue
            try:
                self._publish(topic, payload)
            except Exception:  # noqa: BLE001 - the publisher thread must not die
                self.publish_errors += 1
                logger.exception("%s: publishing %s failed", self.name, topic)
            self._busy = False
            if self._periodic and now >= min(p[3] for p in self._periodic):
                self._run_periodic(now)
        self._shutdown()

    def _run_periodic(self, now: float) -> None:
        for entry in self._periodic:
            topic, handler, period, due = entry
            if now >= due:
                entry[3] = max(due + period, now)
                try:
                    payload = handler()
                except Exception:  # noqa: BLE001 - telemetry must not die
                    logger.exception("%s: periodic %s failed", self.name, topic)
                    continue
                if payload is None:  # the handler has nothing to say this time
                    continue
                seq = self._seq.get(topic, 0)
                self._seq[topic] = seq + 1
                self._publish(topic, {**payload, "wall_time_s": time.time(), "seq": seq})

    def _on_query(self, query: Any) -> None:
        import zenoh

        try:
            selector = query.key_expr
            with self._lock:
                latest = list(self._latest.items())
                handlers = list(self._handlers.items())
            replied = set()
            for topic, handler in handlers:
                key = self.keys.key(topic)
                if selector.intersects(zenoh.KeyExpr(key)):
                    payload = {**handler(), "wall_time_s": time.time(),
                               "seq": self._seq.get(topic, 0)}
                    data = json.dumps(json_safe(payload), allow_nan=False).encode()
                    query.reply(key, data, encoding=zenoh.Encoding.APPLICATION_JSON)
                    replied.add(key)
            for key, (keyexpr, data) in latest:
                if key not in replied and selector.intersects(keyexpr):
                    query.reply(key, data, encoding=zenoh.Encoding.APPLICATION_JSON)
        except Exception:  # noqa: BLE001 - a bad query must not kill anything
            logger.exception("%s: query failed", self.name)

    def _shutdown(self) -> None:
        session, self._session = self._session, None
        if session is None:
            return
        try:
            if self._queryable is not None:
                self._queryable.undeclare()
            for listener in self._listeners.values():
                listener.undeclare()
            for pub in self._publishers.values():
                pub.undeclare()
        except Exception:  # noqa: BLE001
            logger.debug("undeclare failed", exc_info=True)
        self._publishers.clear()
        self._listeners.clear()
        self._queryable = None
        try:
            session.close()
        except Exception:  # noqa: BLE001
            logger.debug("session close failed", exc_info=True)
