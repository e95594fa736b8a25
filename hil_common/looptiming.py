"""Loop timing statistics: period percentiles, lateness and overruns.

The I/O shells record the wall-clock (``time.perf_counter``) start of every
cycle next to the deadline it was meant for; the report gives the period
error and the lateness (start - deadline) percentiles and the overruns:
cycles that started more than one period after their deadline (a whole
slot was missed and had to be caught up).
"""
from __future__ import annotations

import time
from typing import Any

import numpy as np


def percentiles(values_s: np.ndarray | list[float], scale: float = 1e3) -> dict[str, float]:
    """p50/p99/max (and count) of ``values_s`` in ms (``scale`` 1e3)."""
    data = np.asarray(values_s, dtype=float)
    if data.size == 0:
        return {"count": 0, "p50": float("nan"), "p99": float("nan"), "max": float("nan")}
    return {
        "count": int(data.size),
        "p50": float(np.percentile(data, 50) * scale),
        "p99": float(np.percentile(data, 99) * scale),
        "max": float(np.max(data) * scale),
    }


class LoopTimer:
    """Collects cycle starts of a fixed-period loop (wall seconds)."""

    def __init__(self, period_s: float, capacity: int = 2_000_000) -> None:
        self.period_s = period_s  # nominal period, wall seconds
        self._starts = np.empty(capacity)
        self._lateness = np.empty(capacity)
        self._count = 0
        self.overruns = 0  # cycles started > one period after their deadline
        self.max_lateness_s = 0.0
        self._cpu_start_s = time.process_time()
        self._thread_cpu_start_s = time.thread_time()
        self._wall_start_s = time.perf_counter()

    def record(self, start_wall_s: float, deadline_wall_s: float) -> None:
        lateness = start_wall_s - deadline_wall_s
        if lateness > self.period_s:
            self.overruns += 1
        if lateness > self.max_lateness_s:
            self.max_lateness_s = lateness
        if self._count < self._starts.size:
            self._starts[self._count] = start_wall_s
            self._lateness[self._count] = lateness
            self._count += 1

    def report(self) -> dict[str, Any]:
        starts = self._starts[: self._count]
        periods = np.diff(starts)
        wall = time.perf_counter() - self._wall_start_s
        return {
            "period_nominal_ms": self.period_s * 1e3,
            "cycles": int(self._count),
            "period_ms": percentiles(periods),
            "period_error_ms": percentiles(np.abs(periods - self.period_s)),
            "lateness_ms": percentiles(self._lateness[: self._count]),
            "overruns": int(self.overruns),
            "max_lateness_ms": self.max_lateness_s * 1e3,
            "wall_s": wall,
            "cpu_thread_s": time.thread_time() - self._thread_cpu_start_s,
            "cpu_thread_fraction": (time.thread_time() - self._thread_cpu_start_s) / wall if wall > 0 else float("nan"),
        }


class Reservoir:
    """A bounded sample of a stream of durations for percentiles: every value
    until ``capacity`` (exact percentiles), then a uniform random sample of
    that size (Vitter's algorithm R, fixed seed: reproducible); the count and
    the maximum stay exact. Memory is flat for any run length."""

    def __init__(self, capacity: int = 100_000, seed: int = 0) -> None:
        if capacity < 1:
            raise ValueError("capacity must be >= 1")
        self.capacity = capacity
        self._values: list[float] = []
        self.count = 0
        self.total = 0.0
        self.max = float("-inf")
        self._rng = np.random.default_rng(seed)

    def add(self, value: float) -> None:
        self.count += 1
        self.total += value
        if value > self.max:
            self.max = value
        if len(self._values) < self.capacity:
            self._values.append(value)
            return
        slot = int(self._rng.integers(0, self.count))
        if slot < self.capacity:
            self._values[slot] = value

    def percentiles(self, scale: float = 1e3) -> dict[str, float]:
        """As :func:`percentiles` (ms), with the exact count and maximum."""
        report = percentiles(self._values, scale)
        if self.count:
            report["count"] = self.count
            report["max"] = self.max * scale
        return report
