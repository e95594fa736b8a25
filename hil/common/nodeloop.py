"""The one deadline loop of every real-time node: the plant emulator, the
controller, the vehicle gateway and the car emulator.

A node gives the loop a *task* (duck-typed; only ``next_deadline`` and ``due``
are required):

``next_deadline(now) -> float | None``
    the clock time of its next time-driven work; ``None``: nothing more (its
    duration is over). Asked at the top of every cycle.
``due(now, deadline)``
    that work, called once the clock reached ``deadline`` (``now`` is the
    clock's reading then, late or not).
``prepare(now)`` (optional)
    work that can be done ahead of the deadline: called
    ``tuning.prepare_s`` before it (the plant integrates there, so that the
    work left at the deadline is the last frames and the send).
``receive(timeout_wall_s) -> msg | None`` and ``on_frame(msg, now, rx_wall) -> bool`` (optional)
    an event-driven node (the controller) waits in its bus's ``recv`` instead
    of sleeping, until a frame arrives or the deadline; ``on_frame`` returns
    True when a unit of work is complete (a sample answered): a moment of
    slack.
``on_stop(now) -> bool`` (optional, default: end now)
    a signal asked the node to stop; True ends the loop at once, False lets
    the node run its stop sequence until ``finished``.
``finished`` (optional attribute, default False): the loop ends.
``poll(now)`` (optional): node duties at the top of every cycle.
``sends_at_deadline`` (optional, default False): the node's frame set goes out
    in ``due``; the loop then times it (a node that sends inside ``due`` on
    its own instants calls :meth:`DeadlineLoop.sent` itself, the plant).
``resync(now)`` (optional): restart the deadlines at ``now``.

The rules, the same for every node:

* **Deadlines** are absolute clock times: waiting errors never accumulate.
* **Catch-up**: a late wake-up does the work of every missed deadline, in
  order, without sleeping; a node that sends late does not skip (the plant
  processes every 1 ms instant of its physics whatever the wake-up). More
  than ``max_catch_up_s`` behind (``None``: never), the node's deadlines
  restart at now (:meth:`resync`, counted in the report): a 10 ms node that
  was stopped for a second does not burst 100 cycles.
* **Stall accounting**: :class:`hil.common.looptiming.SendTimer` (send-time
  error of each frame against its instant, wake-up lateness, stalls and their
  causes, gc pauses, the thread's kernel counters).
* **Tuning** (:class:`hil.common.rttuning.LoopTuning`): SCHED_FIFO for the
  loop's thread (``rt_priority``), the gc policy (``gc="slack"``: automatic
  collections off, the collections Python would have run done at a moment of
  slack: before ``prepare`` when the node has one, else right after the work
  of a deadline or a completed unit of work), ``gc.freeze()`` after warm-up,
  ``mlockall``, CPU affinity.

Returns the timing report (the SendTimer's, plus ``resyncs``, ``time_scale``
and the tuning that was applied, including the scheduling policy).
"""
from __future__ import annotations

import math
from collections.abc import Callable
from time import perf_counter
from typing import Any

from hil.common.looptiming import SendTimer
from hil.common.rttuning import LoopTuning


class DeadlineLoop:
    """Runs one task on ``clock`` (see the module doc)."""

    def __init__(self, clock: Any, period_s: float, *, tuning: LoopTuning | None = None,
                 should_stop: Callable[[], bool] | None = None,
                 max_catch_up_s: float | None = None, counters: bool | None = None,
                 on_ready: Callable[[], None] | None = None) -> None:
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period_s must be > 0, got {period_s!r}")
        if max_catch_up_s is not None and not max_catch_up_s >= 0:
            raise ValueError(f"max_catch_up_s must be >= 0 or None, got {max_catch_up_s!r}")
        self.clock = clock
        self.period_s = period_s  # the node's frame period [clock s]
        self.tuning = tuning or LoopTuning()
        self.should_stop = should_stop or (lambda: False)
        self.max_catch_up_s = max_catch_up_s
        # called once the remedies are in place (scheduling, memory locked, heap
        # frozen: a collection of the whole heap takes tens of ms), before the
        # first cycle: the ready file of a node process
        self.on_ready = on_ready
        # the kernel's per-thread counters mean something on a real clock only
        self._counters = hasattr(clock, "wall_deadline") if counters is None else counters
        self.timer: SendTimer | None = None
        self.resyncs = 0
        self.session: Any = None

    def wall(self, simulated_s: float) -> float:
        return self.clock.wall_seconds(simulated_s)

    def sent(self, instant_s: float) -> None:
        """A frame due at ``instant_s`` (clock time) went out now."""
        assert self.timer is not None, "only while the loop runs"
        self.timer.sent(self.clock.wall_seconds(self.clock.now() - instant_s))

    def collect(self) -> None:
        """The collections the gc policy holds back, now (a moment of slack)."""
        self.session.collect()

    def run(self, task: Any) -> dict[str, Any]:
        clock = self.clock
        # the tuning first: its freeze's collection is not a pause of the loop
        self.session = session = self.tuning.start()
        import threading

        # alone in its process (a node process): no other thread can hold the GIL
        self.timer = timer = SendTimer(clock.wall_seconds(self.period_s),
                                       counters=self._counters,
                                       alone=threading.active_count() == 1)
        begin = getattr(task, "begin", None)
        poll = getattr(task, "poll", None)
        prepare = getattr(task, "prepare", None)
        prepare_s = self.tuning.prepare_s * getattr(clock, "time_scale", 1.0)
        if prepare_s <= 0.0:
            prepare = None
        receive = getattr(task, "receive", None)
        on_frame = getattr(task, "on_frame", None)
        on_stop = getattr(task, "on_stop", None)
        resync = getattr(task, "resync", None)
        times_sends = bool(getattr(task, "sends_at_deadline", False))
        # with work ahead of the deadline the slack is before it; else after the work
        collect_after = prepare is None
        stop_requested = False
        try:
            if begin is not None:
                begin(self)
            if self.on_ready is not None:
                self.on_ready()
            while not getattr(task, "finished", False):
                now = clock.now()
                if not stop_requested and self.should_stop():
                    stop_requested = True
                    if on_stop is None or on_stop(now):
                        break
                if poll is not None:
                    poll(now)
                deadline = task.next_deadline(now)
                if deadline is None:
                    break
                if prepare is not None:
                    clock.sleep_until(deadline - prepare_s)
                    session.collect()
                    prepare(clock.now())
                if receive is not None:
                    now = clock.now()
                    if now < deadline:
                        msg = receive(max(clock.wall_seconds(deadline - now), 0.0))
                        if msg is not None:
                            rx_wall = perf_counter()
                            assert on_frame is not None, "a task that receives has on_frame"
                            if on_frame(msg, clock.now(), rx_wall) and collect_after:
                                session.collect()
                            continue  # the deadline is asked for again
                    # nothing came by the deadline (or the bus failed: the node's
                    # receive has waited): the time-driven work
                else:
                    clock.sleep_until(deadline)
                now = clock.now()
                timer.woke(clock.wall_seconds(now - deadline))
                task.due(now, deadline)
                if times_sends:
                    timer.sent(clock.wall_seconds(clock.now() - deadline))
                timer.cycle_done()
                if collect_after:
                    session.collect()
                if self.max_catch_up_s is not None and resync is not None:
                    following = task.next_deadline(now)
                    if following is not None and now - following > self.max_catch_up_s:
                        self.resyncs += 1
                        resync(now)
        finally:
            tuning_report = session.stop()
        report = timer.report()
        report["resyncs"] = self.resyncs
        report["time_scale"] = getattr(clock, "time_scale", 1.0)
        report["tuning"] = tuning_report
        return report


class PeriodicTask:
    """A node stepped every ``period_s`` on absolute deadlines (the gateway, the
    car emulator): ``step(now)`` at ``start + k·period``, the frame set it
    sends timed by the loop; ``duration_s`` (clock time) from the first
    deadline, ``None``: until stopped. With ``at_instant``:
    ``step(instant, now)``, the deadline being the cycle's nominal instant
    and ``now`` the clock's reading when it runs (later for a late cycle), for
    a node that computes the cycle of its instant whenever it runs (the
    gateway: :mod:`hil.common.arrivals`)."""

    sends_at_deadline = True

    def __init__(self, step: Callable[..., None], period_s: float,
                 duration_s: float | None = None, at_instant: bool = False) -> None:
        self.step = step
        self.period_s = period_s
        self.duration_s = duration_s
        self.at_instant = at_instant
        self._start: float | None = None
        self._end: float | None = None
        self._k = 0

    def begin(self, loop: DeadlineLoop) -> None:
        self._start = loop.clock.now()
        self._end = None if self.duration_s is None else self._start + self.duration_s

    def next_deadline(self, now: float) -> float | None:
        assert self._start is not None, "begin() first"
        deadline = self._start + self._k * self.period_s
        if self._end is not None and not deadline < self._end:
            return None
        return deadline

    def due(self, now: float, deadline: float) -> None:
        if self.at_instant:
            self.step(deadline, now)
        else:
            self.step(now)
        self._k += 1

    def resync(self, now: float) -> None:
        """The grid restarts at ``now`` (the next cycle at once), within the duration."""
        self._start, self._k = now, 0


def run_periodic(step: Callable[..., None], clock: Any, period_s: float,
                 should_stop: Callable[[], bool], duration_s: float | None = None,
                 tuning: LoopTuning | None = None, max_catch_up_s: float | None = 0.1,
                 on_ready: Callable[[], None] | None = None,
                 at_instant: bool = False) -> dict[str, Any]:
    """:class:`PeriodicTask` in a :class:`DeadlineLoop`: the process loop of a
    10 ms node (the gateway, the car emulator); ``at_instant``: ``step(instant,
    now)`` (:class:`PeriodicTask`)."""
    loop = DeadlineLoop(clock, period_s, tuning=tuning or LoopTuning(prepare_s=0.0),
                        should_stop=should_stop, max_catch_up_s=max_catch_up_s,
                        on_ready=on_ready)
    return loop.run(PeriodicTask(step, period_s, duration_s, at_instant))
