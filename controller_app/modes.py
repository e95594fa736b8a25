"""The controller's mode machine (pure; time passed in). The heartbeat's Mode
signal carries it (docs/hil-runtime.md):

``idle``      waiting for the first state sample (heartbeat armed = 0);
``running``   commanding (armed = 1);
``stopping``  stop sequence: a last neutral command, then ``stopping``
              heartbeats for the linger time, then finished;
``fault``     latched: the same neutral command, then no more commands,
              heartbeats with mode ``fault`` and armed = 0 (alive but not
              commanding). Left only by :meth:`Modes.rearm` (an operator
              action), never by itself.
"""
from __future__ import annotations

from collections.abc import Callable

IDLE, RUNNING, STOPPING, FAULT = "idle", "running", "stopping", "fault"


class Modes:
    """Mode, finish time and the reasons. ``on_change(now_s, mode)`` runs on
    every change (the node sends a heartbeat out of cycle: the plant learns
    at once)."""

    def __init__(self, on_change: Callable[[float, str], None]) -> None:
        self.mode = IDLE
        self.finished = False
        self.fault_reason: str | None = None
        self.fault_at_s: float | None = None
        self.stop_reason: str | None = None
        self.armed_at_s: float | None = None
        self.finish_at_s: float | None = None
        self._on_change = on_change

    @property
    def armed(self) -> bool:
        return self.mode == RUNNING

    def _set(self, now_s: float, mode: str) -> None:
        if mode != self.mode:
            self.mode = mode
            self._on_change(now_s, mode)

    def arm(self, now_s: float) -> None:
        """The first sample after idle: running."""
        if self.mode == IDLE:
            self.armed_at_s = now_s
            self._set(now_s, RUNNING)

    def stop(self, now_s: float, reason: str, linger_s: float) -> bool:
        """Begin the stop sequence; returns True if it was running (the node
        then sends the neutral command). A latched fault lingers too."""
        if self.finished:
            return False
        if self.mode in (STOPPING, FAULT):
            if self.mode == FAULT and self.finish_at_s is None:
                self.stop_reason = self.stop_reason or reason
                self.finish_at_s = now_s + linger_s
            return False
        was_running = self.mode == RUNNING
        self.stop_reason = reason
        self._set(now_s, STOPPING)
        self.finish_at_s = now_s + linger_s
        return was_running

    def fault(self, now_s: float, reason: str) -> bool:
        """Latch a fault; returns True if it was running (neutral command due)."""
        if self.mode == FAULT or self.finished:
            return False
        was_running = self.mode == RUNNING
        self.fault_reason = reason
        self.fault_at_s = now_s
        self._set(now_s, FAULT)
        return was_running

    def rearm(self, now_s: float) -> bool:
        """Operator action: fault -> idle (the next sample arms again)."""
        if self.mode != FAULT or self.finished:
            return False
        self.fault_reason = None
        self.finish_at_s = None
        self.armed_at_s = None
        self._set(now_s, IDLE)
        return True

    def tick(self, now_s: float) -> bool:
        """Finish when the linger time is over; returns ``finished``."""
        if not self.finished and self.finish_at_s is not None \
                and now_s >= self.finish_at_s - 1e-9:
            self.finished = True
        return self.finished
