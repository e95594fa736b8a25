"""The standard remedies of a Python real-time loop, each one switchable so
that its effect can be measured (``benchmarks/bench_realtime.py``).

* ``gc``: ``"auto"`` leaves Python's automatic collections on (they run at
  whatever allocation crosses the threshold, inside the hot path); ``"slack"``
  turns them off for the loop and lets the loop run the same collections
  (same thresholds, :meth:`TuningSession.collect`) at a point of its choosing,
  the slack before a deadline. The collector is process-wide: in the threads
  mode the other threads' garbage is collected there too.
* ``freeze``: ``gc.collect(); gc.freeze()`` after warm-up: what exists when the
  loop starts (modules, the codec, the law, numba) is never scanned again, so
  a full collection looks at the loop's own objects only.
* ``mlock``: ``mlockall(MCL_CURRENT | MCL_FUTURE)``: the process's memory stays
  in RAM (no page faults on it later; needs CAP_IPC_LOCK or a large enough
  RLIMIT_MEMLOCK; refused otherwise, and said so).
* ``cpus``: ``sched_setaffinity`` of the loop's thread.
* ``prepare_s``: the loop wakes this long before each send instant and does the
  integration then, so the work left at the deadline is the last frames and
  the send (a node without work ahead of its deadline ignores it).
* ``rt_priority``: SCHED_FIFO at this priority for the loop's thread
  (:func:`hil.common.process.set_realtime_priority`; 0: the default
  scheduler), set when the session starts and undone when it stops.

Nothing here raises for a refusal: :meth:`TuningSession.stop` reports what was
applied and what was refused. One :class:`LoopTuning` is what every node's
loop is given (:mod:`hil.common.nodeloop`), on its command line or in its
config file.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
from dataclasses import dataclass
from typing import Any

GC_MODES = ("auto", "slack")
MCL_CURRENT, MCL_FUTURE = 1, 2  # <sys/mman.h> on Linux


@dataclass(frozen=True)
class LoopTuning:
    gc: str = "slack"  # "auto" | "slack" (see the module doc)
    freeze: bool = True  # gc.freeze() after warm-up
    mlock: bool = False  # mlockall(MCL_CURRENT | MCL_FUTURE)
    cpus: tuple[int, ...] | None = None  # CPU affinity of the loop thread; None: any
    prepare_s: float = 0.001  # integrate this long before each send instant [wall s]
    rt_priority: int = 0  # SCHED_FIFO priority of the loop thread (0: default scheduler)

    def __post_init__(self) -> None:
        if not (isinstance(self.rt_priority, int) and 0 <= self.rt_priority <= 99):
            raise ValueError(f"rt_priority must be in 0..99, got {self.rt_priority!r}")
        if self.gc not in GC_MODES:
            raise ValueError(f"gc must be one of {GC_MODES}, got {self.gc!r}")
        if not (0.0 <= self.prepare_s < 0.01):
            raise ValueError(f"prepare_s must be in [0, 0.01) s, got {self.prepare_s!r}")
        if self.cpus is not None and (not self.cpus or any(c < 0 for c in self.cpus)):
            raise ValueError(f"cpus must be CPU numbers, got {self.cpus!r}")

    def start(self) -> TuningSession:
        """Apply to the calling thread (and, for gc and mlock, the process)."""
        return TuningSession(self)

    def describe(self) -> str:
        parts = [f"gc {self.gc}", "freeze" if self.freeze else "no freeze",
                 "mlockall" if self.mlock else "no mlock",
                 f"cpus {list(self.cpus)}" if self.cpus else "any cpu",
                 f"prepare {self.prepare_s * 1e3:g} ms"]
        if self.rt_priority:
            parts.append(f"SCHED_FIFO {self.rt_priority}")
        return ", ".join(parts)

    def as_dict(self) -> dict[str, Any]:
        """The fields as JSON values (a node's config file)."""
        return {"gc": self.gc, "freeze": self.freeze, "mlock": self.mlock,
                "cpus": None if self.cpus is None else list(self.cpus),
                "prepare_s": self.prepare_s, "rt_priority": self.rt_priority}

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> LoopTuning:
        values = dict(values)
        if values.get("cpus") is not None:
            values["cpus"] = tuple(int(cpu) for cpu in values["cpus"])
        return cls(**values)


def _libc() -> Any:
    return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)


def mlockall() -> str:
    """Lock the process's current and future pages; returns what happened."""
    try:
        libc = _libc()
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
            errno = ctypes.get_errno()
            return f"mlockall refused ({os.strerror(errno)})"
    except (OSError, AttributeError) as exc:
        return f"mlockall unavailable ({exc})"
    return "mlockall: locked"


def munlockall() -> None:
    try:
        _libc().munlockall()
    except (OSError, AttributeError):
        pass


class TuningSession:
    """The remedies of one loop run, applied at construction, undone by :meth:`stop`."""

    def __init__(self, tuning: LoopTuning) -> None:
        self.tuning = tuning
        self.applied: dict[str, Any] = {"requested": tuning.describe()}
        self._gc_was_enabled = gc.isenabled()
        self._affinity: set[int] | None = None
        self._locked = False
        self._scheduled = False
        self.slack_collections = [0, 0, 0]
        if tuning.rt_priority:
            from hil.common.process import set_realtime_priority

            self.applied["scheduling"] = set_realtime_priority(tuning.rt_priority)
            self._scheduled = self.applied["scheduling"].startswith("SCHED_FIFO priority")
        else:
            self.applied["scheduling"] = "default scheduler"
        if tuning.freeze:
            gc.collect()
            gc.freeze()
            self.applied["frozen_objects"] = gc.get_freeze_count()
        if tuning.gc == "slack":
            gc.disable()
        if tuning.mlock:
            result = mlockall()
            self._locked = result.endswith("locked")
            self.applied["mlock"] = result
        if tuning.cpus:
            try:
                self._affinity = os.sched_getaffinity(0)
                os.sched_setaffinity(0, set(tuning.cpus))
                self.applied["cpus"] = sorted(os.sched_getaffinity(0))
            except (AttributeError, OSError) as exc:
                self._affinity = None
                self.applied["cpus"] = f"refused ({exc})"

    def collect(self) -> int:
        """With ``gc="slack"``: the collection Python would have run by now, if
        any (the oldest generation over its threshold); returns the generation,
        or -1 if none was due."""
        if self.tuning.gc != "slack":
            return -1
        counts, thresholds = gc.get_count(), gc.get_threshold()
        for generation in (2, 1, 0):
            if thresholds[generation] and counts[generation] > thresholds[generation]:
                gc.collect(generation)
                self.slack_collections[generation] += 1
                return generation
        return -1

    def stop(self) -> dict[str, Any]:
        """Undo what was applied (the freeze stays: harmless); returns the report."""
        if self._gc_was_enabled and not gc.isenabled():
            gc.enable()
        if self._locked:
            munlockall()
        if self._scheduled:
            from hil.common.process import restore_default_scheduler

            restore_default_scheduler()
        if self._affinity is not None:
            try:
                os.sched_setaffinity(0, self._affinity)
            except OSError:
                pass
        return {**self.applied, "slack_collections": list(self.slack_collections)}
