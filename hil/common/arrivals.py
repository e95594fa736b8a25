"""Frames taken by their receive time: a cycle-based node (the vehicle gateway)
works at the nominal instant of each cycle, with the frames received by then.

A node on a 10 ms grid that wakes late still computes the cycle of its
instant t_n: what it reads (the link's commands, the car's sensor frames) is
what had arrived by t_n, not what arrived while it was late. A frame received
after t_n waits in the queue for the first cycle whose instant is at or after
its receive time, so a late cycle gives the same result as an on-time one and
the catch-up cycles that follow it each see their own frames (the plant
emulator's rule for its 1 ms instants, docs/hil-runtime.md "Time model").

Receive time: ``msg.timestamp`` mapped to the node's clock (``bus_time``, e.g.
:meth:`hil.common.clock.MonotonicClock.from_bus_timestamp`; None: the stamps
are the node's time, as on a simulated clock). A stamp further than
``lead_s`` ahead of the clock's reading, or not a number, is not believed:
the frame counts as received now (counted in ``clamped``); receive times
never go back in arrival order (a frame is never taken before one that
arrived ahead of it).
"""
from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Iterator
from typing import Any

#: a receive time within this of an instant is at that instant [s]: far below a
#: clock's resolution, far above the rounding of k · 10 ms on a float grid
INSTANT_TOLERANCE_S = 1e-9


class ArrivalQueue:
    """Frames in arrival order with their receive times (module docstring)."""

    def __init__(self, bus_time: Callable[[float], float] | None = None,
                 lead_s: float = 0.0) -> None:
        self.bus_time = bus_time
        self.lead_s = lead_s
        self._pending: deque[tuple[float, Any]] = deque()
        self._last_rx_s = -math.inf
        self.clamped = 0  # frames whose stamp was not believed
        # frames drained in a cycle whose instant is before their receive time (a
        # late cycle): taken by a later one
        self.held_back = 0
        self._held = 0  # of the pending frames, those counted in held_back

    def use(self, bus_time: Callable[[float], float] | None, lead_s: float) -> None:
        self.bus_time, self.lead_s = bus_time, lead_s

    def add(self, item: Any, stamp_s: float, now_s: float) -> None:
        """One frame (``item``) stamped ``stamp_s``, drained at clock time ``now_s``."""
        rx = stamp_s if self.bus_time is None else self.bus_time(stamp_s)
        if not rx <= now_s + self.lead_s:  # also NaN: a stamp from another time base
            self.clamped += 1
            rx = now_s
        rx = max(rx, self._last_rx_s)
        self._last_rx_s = rx
        self._pending.append((rx, item))

    def due(self, instant_s: float) -> Iterator[Any]:
        """The frames received at or before ``instant_s``, in arrival order; the
        rest stay for a later instant."""
        pending = self._pending
        limit = instant_s + INSTANT_TOLERANCE_S
        taken = 0
        while pending and pending[0][0] <= limit:
            taken += 1
            yield pending.popleft()[1]
        still_held = max(self._held - taken, 0)  # the front ones were held before
        self.held_back += len(pending) - still_held
        self._held = len(pending)

    def __len__(self) -> int:
        return len(self._pending)
