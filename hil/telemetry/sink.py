"""``ZenohSink``: the controller's telemetry sink over Zenoh.

Implements :class:`hil.common.telemetry.TelemetrySink`. ``publish`` does
what the control loop can afford and no more: one ``time.time()``, a dict
copy and a deque append (``QueuedPublisher.submit``); serialising and the
Zenoh put happen in the publisher thread, with congestion control DROP.
When the queue is full the sample is dropped and counted (``sink/stats``).

The sink also keeps the run's summary (:class:`RunSummary`, indices so far
from ``controller/internals`` and ``controller/trigger``) in the publisher
thread; ``run/metadata`` (published by whoever starts the run) is retained.
Both answer a Zenoh ``get`` (``<prefix>/<vehicle>/run/**``); the summary is
also published every ``summary_period_s``.
"""
from __future__ import annotations

import logging
import math
import threading
from typing import TYPE_CHECKING, Any

from .keys import KeySpace
from .publisher import DEFAULT_CAPACITY, QueuedPublisher

if TYPE_CHECKING:
    from .config import ZenohOptions

logger = logging.getLogger(__name__)


class RunSummary:
    """Indices so far (pure accumulator; time is the controller's t_s)."""

    def __init__(self, distance_key: str = "distance_error_m",
                 heading_key: str = "heading_error_rad") -> None:
        self.distance_key = distance_key
        self.heading_key = heading_key
        self.samples = 0
        self.t_first_s: float | None = None
        self.t_s: float | None = None
        self._sum_l2 = 0.0  # Σ L_e² [m²]
        self._max_l = 0.0  # max |L_e| [m]
        self._iae = 0.0  # ∫|L_e| dt [m s]
        self._sum_psi2 = 0.0  # Σ ψ_e² [rad²]
        self._max_psi = 0.0  # max |ψ_e| [rad]
        self._n_l = 0
        self._n_psi = 0
        self._last_l: tuple[float, float] | None = None  # (t, |L_e|)
        self.triggers: dict[str, int] = {"traction": 0, "steering": 0}
        self._sum_inter: dict[str, float] = {"traction": 0.0, "steering": 0.0}
        self._n_inter: dict[str, int] = {"traction": 0, "steering": 0}
        self.faults: list[str] = []
        self.final = False

    def add_internals(self, payload: dict[str, Any]) -> None:
        t = payload.get("t_s")
        if not isinstance(t, (int, float)) or not math.isfinite(t):
            return
        self.samples += 1
        if self.t_first_s is None:
            self.t_first_s = float(t)
        self.t_s = float(t)
        distance = payload.get(self.distance_key)
        if isinstance(distance, (int, float)) and math.isfinite(distance):
            d = abs(float(distance))
            self._n_l += 1
            self._sum_l2 += d * d
            self._max_l = max(self._max_l, d)
            if self._last_l is not None and t > self._last_l[0]:
                self._iae += 0.5 * (d + self._last_l[1]) * (t - self._last_l[0])  # trapezoid
            self._last_l = (float(t), d)
        heading = payload.get(self.heading_key)
        if isinstance(heading, (int, float)) and math.isfinite(heading):
            h = abs(float(heading))
            self._n_psi += 1
            self._sum_psi2 += h * h
            self._max_psi = max(self._max_psi, h)

    def add_trigger(self, payload: dict[str, Any]) -> None:
        command = payload.get("command")
        if not isinstance(command, str):
            return
        self.triggers[command] = self.triggers.get(command, 0) + 1
        inter = payload.get("inter_event_s")
        if isinstance(inter, (int, float)) and math.isfinite(inter):
            self._sum_inter[command] = self._sum_inter.get(command, 0.0) + float(inter)
            self._n_inter[command] = self._n_inter.get(command, 0) + 1

    def add_fault(self, payload: dict[str, Any]) -> None:
        self.faults.append(str(payload.get("reason", "?")))

    def as_dict(self) -> dict[str, Any]:
        span = (None if self.t_s is None or self.t_first_s is None
                else self.t_s - self.t_first_s)
        rate = {ch: (n / span if span else None) for ch, n in self.triggers.items()}
        return {
            "samples": self.samples, "t_s": self.t_s, "final": self.final,
            "distance_error_rms_m": math.sqrt(self._sum_l2 / self._n_l) if self._n_l else None,
            "distance_error_max_m": self._max_l if self._n_l else None,
            "distance_error_iae_ms": self._iae if self._n_l else None,
            "heading_error_rms_rad": (math.sqrt(self._sum_psi2 / self._n_psi)
                                      if self._n_psi else None),
            "heading_error_max_rad": self._max_psi if self._n_psi else None,
            "triggers": dict(self.triggers), "trigger_rate_hz": rate,
            "mean_inter_event_s": {ch: (self._sum_inter[ch] / n if n else None)
                                   for ch, n in self._n_inter.items()},
            "faults": list(self.faults),
        }


class ZenohSink:
    """TelemetrySink publishing ``<prefix>/<vehicle>/<topic>`` on Zenoh."""

    def __init__(self, keys: KeySpace | None = None, options: ZenohOptions | None = None, *,
                 default_mode: str = "client", capacity: int = DEFAULT_CAPACITY,
                 summary_period_s: float = 1.0, stats_period_s: float = 1.0,
                 lossless: bool = False, start: bool = True, wake_threshold: int = 256,
                 poll_s: float = 0.005) -> None:
        self.keys = keys or KeySpace()
        self.summary = RunSummary()
        self._summary_lock = threading.Lock()
        self._metadata: dict[str, Any] | None = None
        # the control loop's publish never wakes the publisher thread (a woken
        # thread competes for the GIL in the middle of the control cycle: measured
        # +25 % p50 step time); the thread looks every poll_s, or when the queue
        # reaches wake_threshold (benchmarks/bench_bridge.py "controller")
        self.publisher = QueuedPublisher(self.keys, options, default_mode=default_mode,
                                         capacity=capacity, lossless=lossless, name="sink",
                                         wake_threshold=wake_threshold, poll_s=poll_s)
        self.publisher.observe = self._observe  # runs in the publisher thread
        self._closing = False
        self.publisher.add_periodic("run/summary", self._periodic_summary, summary_period_s)
        self.publisher.add_periodic("sink/stats", self.stats, stats_period_s)
        self.publisher.add_query_handler("run/summary", self.summary_payload)
        self.publisher.add_query_handler("sink/stats", self.stats)
        self._closed = False
        if start:
            self.publisher.start()

    # -------------------------------------------------------- TelemetrySink
    def publish(self, topic: str, payload: dict[str, Any]) -> None:
        if self._closed:
            return
        self.publisher.submit(topic, payload)

    def close(self) -> None:
        if self._closed:
            return
        # the final summary goes out once more, after everything queued before it
        self.publisher.flush()
        with self._summary_lock:
            self._closing = True  # no periodic summary after the final one
            self.summary.final = True  # only from here on (periodic ones before say false)
            final = self.summary.as_dict()
        self.publisher.submit("run/summary", final)
        self.publisher.submit("sink/stats", self.stats())
        self._closed = True
        self.publisher.close()

    # ------------------------------------------------------------- helpers
    def set_run_metadata(self, metadata: dict[str, Any]) -> None:
        """Publish and retain ``run/metadata`` (scenario, controller, parameters ...)."""
        self.publish("run/metadata", metadata)

    def _observe(self, topic: str, payload: dict[str, Any]) -> None:
        with self._summary_lock:
            if topic == "controller/internals":
                self.summary.add_internals(payload)
            elif topic == "controller/trigger":
                self.summary.add_trigger(payload)
            elif topic == "controller/fault":
                self.summary.add_fault(payload)

    def _periodic_summary(self) -> dict[str, Any] | None:
        with self._summary_lock:
            return None if self._closing else self.summary.as_dict()

    def summary_payload(self) -> dict[str, Any]:
        with self._summary_lock:
            return self.summary.as_dict()

    def stats(self) -> dict[str, Any]:
        return {**self.publisher.stats(), "serialise_errors": self.publisher.serialise_errors}

    def wait_session(self, timeout_s: float) -> bool:
        return self.publisher.wait_session(timeout_s)

    def __enter__(self) -> ZenohSink:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
