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

Bus timestamps (``can.Message.timestamp``) are in a time base of their own:
SocketCAN stamps a frame in the kernel when it is received, python-can's
``virtual`` bus stamps it with the sender's ``time.time()`` when it is sent
(or keeps the sender's stamp with ``preserve_timestamps``, which the
simulated runs use: the nodes stamp with their simulated ``now``).
``from_bus_timestamp`` maps such a stamp to the clock's simulated seconds;
``bus_time_lead_s`` is how far ahead of ``now()`` a stamp may lie and still be
believed (a frame received after the loop read its clock).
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

    #: a stamp up to this far ahead of ``now()`` is a frame received after the
    #: loop read the clock; further ahead it is not from this time base [s]
    bus_time_lead_s = 1.0
    #: how long after its stamp a frame may still be on its way to a receiver
    #: [wall s]: python-can's virtual bus stamps before it copies the frame into
    #: each receiver's queue, and another thread may run in between; SocketCAN
    #: stamps and queues together in the kernel
    bus_delivery_s = 0.0005

    def from_bus_timestamp(self, timestamp_s: float) -> float:
        """Simulated seconds of a ``time.time()`` bus timestamp (a SocketCAN
        kernel receive stamp, a ``virtual`` bus send stamp). The offset between
        the wall clock and ``time.monotonic`` is read at every call, so a step of
        the wall clock (NTP, an operator) moves only the frames stamped across it;
        NTP slewing changes both clocks' rates alike."""
        wall_minus_monotonic = time.time() - time.monotonic()
        return (timestamp_s - wall_minus_monotonic - self._start_wall_s) * self.time_scale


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

    #: senders on one simulated clock stamp with its ``now``: none lies ahead,
    #: and a frame is in its receivers' queues when ``send`` returns
    bus_time_lead_s = 0.0
    bus_delivery_s = 0.0

    def from_bus_timestamp(self, timestamp_s: float) -> float:
        """The stamp itself: the nodes of a simulated run stamp their frames with
        the simulated ``now`` (``BusPort.send``) and the buses keep it
        (``preserve_timestamps``)."""
        return float(timestamp_s)
