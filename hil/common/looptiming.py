"""Loop timing statistics: send-time errors against nominal instants, stalls
and their visible causes, percentiles and histograms of durations.

The plant's real-time loop (:func:`plant_emulator.loop.run_realtime`) feeds a
:class:`SendTimer`: for every state frame, the wall time between its nominal
instant and the return of its ``send``; for every cycle, the wake-up lateness.
A cycle whose frame went out more than 2 ms late is a *stall*; its cause is
read from what the kernel and the interpreter say about the window since the
previous cycle: time spent runnable but waiting for a CPU
(``/proc/thread-self/schedstat``), garbage-collector pauses of any thread
(``gc.callbacks``), page faults and involuntary context switches
(``getrusage(RUSAGE_THREAD)``), the loop's own work before the send; what none
of them explains is named "other" (in the threads mode mostly another thread
holding the GIL, which the kernel sees as a sleep).
"""
from __future__ import annotations

import gc
import math
import os
import threading
import time
from collections import deque
from typing import Any

import numpy as np

try:
    import resource
except ImportError:  # not on Windows
    resource = None  # type: ignore[assignment]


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


#: histogram edges shared by every duration distribution of a report [s]:
#: 1 µs .. 10 s, 10 bins per decade (values outside land in the end bins)
HISTOGRAM_EDGES_S = np.logspace(-6, 1, 71)

STALL_THRESHOLDS_S = (0.002, 0.010)  # a state frame later than these is a stall [s]


def histogram(values_s: np.ndarray | list[float]) -> dict[str, Any]:
    """Counts of ``values_s`` over :data:`HISTOGRAM_EDGES_S` (clipped into the
    range, so every value is counted), for plots of distributions."""
    data = np.clip(np.asarray(values_s, dtype=float), HISTOGRAM_EDGES_S[0],
                   HISTOGRAM_EDGES_S[-1])
    counts, _ = np.histogram(data, HISTOGRAM_EDGES_S)
    return {"edges_s": [float(e) for e in HISTOGRAM_EDGES_S], "counts": counts.tolist()}


class GcMonitor:
    """Pauses of the cyclic garbage collector, of every thread (``gc.callbacks``):
    the last ``keep`` intervals (``time.monotonic``) for overlap queries, plus
    counts and the total and longest pause per generation."""

    def __init__(self, keep: int = 512) -> None:
        self._intervals: deque[tuple[float, float]] = deque(maxlen=keep)
        self.collections = [0, 0, 0]
        self.pause_s = [0.0, 0.0, 0.0]
        self.max_pause_s = [0.0, 0.0, 0.0]
        self._started = 0.0
        self._installed = False

    def __call__(self, phase: str, info: dict[str, int]) -> None:
        now = time.monotonic()
        if phase == "start":
            self._started = now
            return
        generation = min(int(info.get("generation", 2)), 2)
        pause = now - self._started
        self._intervals.append((self._started, now))
        self.collections[generation] += 1
        self.pause_s[generation] += pause
        if pause > self.max_pause_s[generation]:
            self.max_pause_s[generation] = pause

    def install(self) -> None:
        if not self._installed:
            gc.callbacks.append(self)
            self._installed = True

    def remove(self) -> None:
        if self._installed:
            gc.callbacks.remove(self)
            self._installed = False

    def overlap_s(self, start: float, end: float) -> float:
        """Collector time within [start, end] (``time.monotonic``) [s]."""
        total = 0.0
        for a, b in reversed(self._intervals):
            if b < start:
                break
            total += max(0.0, min(b, end) - max(a, start))
        return total

    def report(self) -> dict[str, Any]:
        return {"collections": list(self.collections),
                "pause_total_ms": [p * 1e3 for p in self.pause_s],
                "pause_max_ms": [p * 1e3 for p in self.max_pause_s]}


class ThreadCounters:
    """What the kernel counts for the calling thread: time runnable but waiting
    for a CPU (schedstat, ns), minor and major page faults and involuntary
    context switches (getrusage). Linux; elsewhere the values stay 0."""

    def __init__(self) -> None:
        self._fd: int | None = None
        try:
            self._fd = os.open(f"/proc/self/task/{threading.get_native_id()}/schedstat",
                               os.O_RDONLY)
        except OSError:
            self._fd = None
        self._rusage_who = getattr(resource, "RUSAGE_THREAD", None) if resource else None

    def sample(self) -> tuple[float, int, int, int]:
        """(runqueue wait [s], minor faults, major faults, involuntary switches)."""
        wait = 0.0
        if self._fd is not None:
            try:
                wait = int(os.pread(self._fd, 96, 0).split()[1]) * 1e-9
            except (OSError, IndexError, ValueError):
                wait = 0.0
        if self._rusage_who is None:
            return wait, 0, 0, 0
        usage = resource.getrusage(self._rusage_who)
        return wait, usage.ru_minflt, usage.ru_majflt, usage.ru_nivcsw

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


class SendTimer:
    """Send-time errors of a periodic frame and the stalls of the loop that sends
    it. Arrays are preallocated (no allocation per cycle beyond Python's own):
    percentiles over the first ``capacity`` frames (an hour at 100 Hz), counts
    and maxima over all; the details of the first ``keep_stalls`` stalls."""

    #: the cause when nothing the thread can see explains a stall
    OTHER_SHARED = "other (GIL held by another thread, or not visible)"
    OTHER_ALONE = "other (not visible to the thread: timer slack, interrupts, the hypervisor)"

    def __init__(self, period_wall_s: float, capacity: int = 360_000,
                 counters: bool = True, keep_stalls: int = 100,
                 gc_monitor: GcMonitor | None = None, alone: bool = False) -> None:
        self.period_s = period_wall_s  # nominal send period, wall seconds
        self._errors = np.empty(capacity)
        self._lateness = np.empty(capacity)
        self._wakes = np.empty(capacity)
        self._sent = 0
        self._cycles = 0
        self.overruns = 0  # frames sent more than one period after their instant
        self.max_error_s = 0.0
        self.stall_counts = [0 for _ in STALL_THRESHOLDS_S]
        self.stall_causes: dict[str, int] = {}
        self.stall_late_s: dict[str, float] = {}  # by cause: the time those stalls ate
        self._other = self.OTHER_ALONE if alone else self.OTHER_SHARED
        self.stalls: list[dict[str, Any]] = []
        self._keep_stalls = keep_stalls
        self._cycle_worst = -math.inf
        self._cycle_late = 0.0
        self._woke_at = 0.0
        self._first_send_at: float | None = None
        self._counters = ThreadCounters() if counters else None
        self._window = self._counters.sample() if self._counters else None
        self._mono_start = time.monotonic()
        self._start_counters = self._window
        self.gc = gc_monitor if gc_monitor is not None else GcMonitor()
        self.gc.install()
        self._cpu_start_s = time.thread_time()
        self._wall_start_s = time.perf_counter()

    # --------------------------------------------------------- input
    def woke(self, lateness_wall_s: float) -> None:
        """The loop woke for its deadline, ``lateness_wall_s`` after it."""
        self._woke_at = time.monotonic()
        self._cycle_late = lateness_wall_s
        if self._cycles < self._lateness.size:
            self._lateness[self._cycles] = lateness_wall_s
            self._wakes[self._cycles] = self._woke_at
        self._cycles += 1

    def sent(self, error_wall_s: float) -> None:
        """A frame went out ``error_wall_s`` after its nominal instant."""
        if self._sent < self._errors.size:
            self._errors[self._sent] = error_wall_s
        self._sent += 1
        if error_wall_s > self.max_error_s:
            self.max_error_s = error_wall_s
        if error_wall_s > self.period_s:
            self.overruns += 1
        if error_wall_s > self._cycle_worst:
            self._cycle_worst = error_wall_s
            self._first_send_at = time.monotonic()

    def cycle_done(self) -> None:
        """End of a cycle: a stall if its worst frame was late; the counters of
        the window since the previous cycle name the cause."""
        worst, self._cycle_worst = self._cycle_worst, -math.inf
        end = time.monotonic()
        sample = self._counters.sample() if self._counters else None
        if worst > STALL_THRESHOLDS_S[0]:
            self._stall(worst, end, sample)
        self._window = sample

    def _stall(self, late_s: float, end: float, sample: Any) -> None:
        for i, threshold in enumerate(STALL_THRESHOLDS_S):
            if late_s > threshold:
                self.stall_counts[i] += 1
        sent_at = self._first_send_at if self._first_send_at is not None else end
        # on a simulated clock lateness is not wall time: no overlap to look for
        gc_s = self.gc.overlap_s(sent_at - late_s, sent_at) if self._counters else 0.0
        wait_s = minflt = majflt = nivcsw = 0
        if sample is not None and self._window is not None:
            wait_s = sample[0] - self._window[0]
            minflt, majflt, nivcsw = (sample[i] - self._window[i] for i in (1, 2, 3))
        work_s = max(0.0, sent_at - self._woke_at) if self._counters else 0.0
        if gc_s >= 0.5 * late_s:
            cause = "gc"
        elif wait_s >= 0.5 * late_s:
            cause = "scheduler (runnable, no CPU)"
        elif majflt > 0:
            cause = "page faults (major)"
        elif work_s >= 0.5 * late_s:
            cause = "loop work before the send"
        else:
            cause = self._other
        self.stall_causes[cause] = self.stall_causes.get(cause, 0) + 1
        self.stall_late_s[cause] = self.stall_late_s.get(cause, 0.0) + late_s
        if len(self.stalls) < self._keep_stalls:
            self.stalls.append({
                "at_wall_s": sent_at - self._mono_start, "late_ms": late_s * 1e3,
                "wake_late_ms": self._cycle_late * 1e3, "work_ms": work_s * 1e3,
                "runqueue_wait_ms": wait_s * 1e3, "gc_ms": gc_s * 1e3,
                "minor_faults": minflt, "major_faults": majflt,
                "involuntary_switches": nivcsw, "cause": cause})

    # --------------------------------------------------------- output
    def send_errors_s(self) -> np.ndarray:
        return self._errors[: min(self._sent, self._errors.size)].copy()

    def report(self) -> dict[str, Any]:
        self.gc.remove()
        errors = self.send_errors_s()
        cycles = min(self._cycles, self._wakes.size)
        periods = np.diff(self._wakes[:cycles])
        wall = time.perf_counter() - self._wall_start_s
        cpu = time.thread_time() - self._cpu_start_s
        counters: dict[str, Any] = {}
        if self._counters is not None and self._start_counters is not None:
            last = self._counters.sample()
            counters = {"runqueue_wait_s": last[0] - self._start_counters[0],
                        "minor_faults": last[1] - self._start_counters[1],
                        "major_faults": last[2] - self._start_counters[2],
                        "involuntary_switches": last[3] - self._start_counters[3]}
            self._counters.close()
        return {
            "period_nominal_ms": self.period_s * 1e3,
            # one deadline per frame: "overruns / cycles" is the deadline-miss rate
            "cycles": int(self._sent),
            "frames": int(self._sent),
            "wakeups": int(self._cycles),
            "send_error_ms": percentiles(errors),
            "send_error_histogram": histogram(errors),
            "lateness_ms": percentiles(self._lateness[:cycles]),
            "period_ms": percentiles(periods),
            "overruns": int(self.overruns),
            "max_lateness_ms": self.max_error_s * 1e3,
            "stalls": {f">{t * 1e3:g}ms": n for t, n in zip(STALL_THRESHOLDS_S,
                                                           self.stall_counts)},
            "stall_causes": dict(sorted(self.stall_causes.items())),
            "stall_late_ms_by_cause": {k: v * 1e3 for k, v in sorted(self.stall_late_s.items())},
            "stall_details": list(self.stalls),
            "gc": self.gc.report(),
            "thread_counters": counters,
            "wall_s": wall,
            "cpu_thread_s": cpu,
            "cpu_thread_fraction": cpu / wall if wall > 0 else float("nan"),
        }


class Reservoir:
    """A bounded sample of a stream of durations for percentiles: every value
    until ``capacity`` (exact percentiles), then a uniform random sample of
    that size (Vitter's algorithm R, fixed seed: reproducible); the count and
    the maximum stay exact. The buffer is allocated once: memory is flat for
    any run length."""

    def __init__(self, capacity: int = 20_000, seed: int = 0) -> None:
        if capacity < 1:
            raise ValueError("capacity must be >= 1")
        self.capacity = capacity
        self._values = np.zeros(capacity)
        self._filled = 0
        self.count = 0
        self.zeros = 0  # values exactly 0 (exact count)
        self.total = 0.0
        self.max = float("-inf")
        self._rng = np.random.default_rng(seed)

    def add(self, value: float) -> None:
        self.count += 1
        if value == 0.0:
            self.zeros += 1
        self.total += value
        if value > self.max:
            self.max = value
        if self._filled < self.capacity:
            self._values[self._filled] = value
            self._filled += 1
            return
        slot = int(self._rng.integers(0, self.count))
        if slot < self.capacity:
            self._values[slot] = value

    def percentiles(self, scale: float = 1e3) -> dict[str, float]:
        """As :func:`percentiles` (ms), with the exact count and maximum."""
        report = percentiles(self._values[:self._filled], scale)
        if self.count:
            report["count"] = self.count
            report["max"] = self.max * scale
        return report

    def values(self) -> np.ndarray:
        """The kept sample (all values while fewer than ``capacity``)."""
        return self._values[:self._filled].copy()

    def histogram(self) -> dict[str, Any]:
        """:func:`histogram` of the kept sample."""
        return histogram(self._values[:self._filled])
