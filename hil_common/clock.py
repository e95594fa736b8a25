"""Clocks for the I/O loops: one interface, a monotonic and a simulated one.

Every loop reads its clock once per cycle (``now()``) and waits on
*absolute* deadlines (``sleep_until(t)``), so waiting errors never
accumulate into drift. Times are seconds of *simulated* (plant) time:

* :class:`MonotonicClock` follows ``time.monotonic``. With
  ``time_scale`` < 1 simulated time runs slower than wall time
  (``now = (monotonic - start) * time_scale``), for slow test VMs where
  the loops cannot keep 1 ms deadlines at 1x; every process of a run
  must use the same scale.
* :class:`SimulatedClock` only moves when told to (``advance`` /
  ``set``): deterministic tests and the embedded ``hil run`` mode, where
  plant, controller and recorder are stepped in order on one clock.
"""
from __future__ import annotations

import math
import time
from typing import Protocol


class Clock(Protocol):
    def now(self) -> float:
        """Current time [s] (simulated seconds since the clock's start)."""

    def sleep_until(self, deadline_s: float) -> None:
        """Block until ``now() >= deadline_s`` (returns at once if past)."""


class MonotonicClock:
    """``time.monotonic`` with an optional time scale (simulated/wall)."""

    def __init__(self, time_scale: float = 1.0, spin_s: float = 0.0) -> None:
        if not (math.isfinite(time_scale) and 0.0 < time_scale <= 1.0):
            raise ValueError(f"time_scale must be in (0, 1], got {time_scale!r}")
        if not (math.isfinite(spin_s) and 0.0 <= spin_s < 0.01):
            raise ValueError(f"spin_s must be in [0, 0.01) s, got {spin_s!r}")
        self.time_scale = time_scale  # simulated seconds per wall second [-]
        # sleep_until sleeps to (deadline - spin_s) then spins: trades CPU
        # for wake-up precision (OS sleeps overshoot by ~0.1 ms) [wall s]
        self.spin_s = spin_s
        self._start_wall_s = time.monotonic()

    def now(self) -> float:
        return (time.monotonic() - self._start_wall_s) * self.time_scale

    def wall_deadline(self, deadline_s: float) -> float:
        """The ``time.monotonic`` value at which simulated ``deadline_s`` falls."""
        return self._start_wall_s + deadline_s / self.time_scale

    def sleep_until(self, deadline_s: float) -> None:
        wall_deadline = self.wall_deadline(deadline_s)
        remaining = wall_deadline - time.monotonic()
        if remaining > self.spin_s:
            time.sleep(remaining - self.spin_s)
        if self.spin_s > 0.0:
            while time.monotonic() < wall_deadline:
                pass

    def wall_seconds(self, simulated_s: float) -> float:
        """Wall-clock length of a simulated duration [s]."""
        return simulated_s / self.time_scale


class SimulatedClock:
    """A clock that moves only when advanced: deterministic tests."""

    def __init__(self, start_s: float = 0.0) -> None:
        self._now_s = float(start_s)

    def now(self) -> float:
        return self._now_s

    def set(self, now_s: float) -> None:
        if now_s < self._now_s:
            raise ValueError(f"simulated time cannot go back ({now_s} < {self._now_s})")
        self._now_s = float(now_s)

    def advance(self, dt_s: float) -> float:
        self.set(self._now_s + dt_s)
        return self._now_s

    def sleep_until(self, deadline_s: float) -> None:
        # Nothing else runs while a simulated clock "sleeps": jump there.
        if deadline_s > self._now_s:
            self._now_s = float(deadline_s)

    def wall_seconds(self, simulated_s: float) -> float:
        return simulated_s
