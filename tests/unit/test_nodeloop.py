"""The one deadline loop of every node (hil.common.nodeloop), on a simulated
clock whose sleeps come back late where the test says: the catch-up rule,
the resync, the event-driven wait, the stop sequence, counted exactly."""
from __future__ import annotations

import gc

import pytest

from hil.common.clock import SimulatedClock
from hil.common.nodeloop import DeadlineLoop, PeriodicTask, run_periodic
from hil.common.rttuning import LoopTuning

PERIOD = 0.01
NO_TUNING = LoopTuning(gc="auto", freeze=False, prepare_s=0.0)


class LateClock(SimulatedClock):
    """Sleeps return ``late[deadline]`` seconds after their deadline."""

    def __init__(self, late: dict[float, float] | None = None) -> None:
        super().__init__(0.0)
        self.late = {round(k, 9): v for k, v in (late or {}).items()}

    def sleep_until(self, deadline_s: float) -> None:
        if deadline_s > self.now():
            self.set(deadline_s + self.late.get(round(deadline_s, 9), 0.0))


def test_a_periodic_node_does_every_missed_cycle_in_order() -> None:
    """A 35 ms late wake-up: the three missed cycles at once, in order, each at the
    clock's time (late), then the grid again; no resync under 0.1 s."""
    clock = LateClock({0.05: 0.035})
    steps: list[float] = []
    report = run_periodic(steps.append, clock, PERIOD, lambda: False, duration_s=0.2,
                          tuning=NO_TUNING)
    assert len(steps) == 20  # the deadlines 0, 0.01, ..., 0.19: none skipped
    assert steps[:5] == pytest.approx([0.0, 0.01, 0.02, 0.03, 0.04], abs=1e-12)
    assert steps[5:9] == pytest.approx([0.085] * 4, abs=1e-12)  # 0.05 .. 0.08, caught up
    assert steps[9:] == pytest.approx([0.01 * k for k in range(9, 20)], abs=1e-12)
    assert report["resyncs"] == 0 and report["frames"] == 20 and report["wakeups"] == 20
    # the frame sets sent late: 35, 25, 15, 5 ms after their deadlines
    assert report["max_lateness_ms"] == pytest.approx(35.0, abs=1e-9)
    assert report["stalls"] == {">2ms": 4, ">10ms": 3}
    assert report["overruns"] == 3  # later than one period


def test_a_periodic_node_far_behind_restarts_its_deadlines() -> None:
    """Half a second late (a stopped process): one cycle, then the grid restarts at
    now (one resync) instead of a burst of 50 cycles."""
    clock = LateClock({0.03: 0.5})
    steps: list[float] = []
    report = run_periodic(steps.append, clock, PERIOD, lambda: False, duration_s=0.7,
                          tuning=NO_TUNING)
    assert report["resyncs"] == 1
    assert steps[3] == pytest.approx(0.53, abs=1e-12)
    assert steps[4] == pytest.approx(0.53, abs=1e-12)  # the new grid starts at now
    assert steps[5] == pytest.approx(0.54, abs=1e-12)
    assert steps[-1] < 0.7 and len(steps) == 4 + 17  # 0.53 .. 0.69 on the new grid


def test_without_a_catch_up_limit_nothing_is_skipped() -> None:
    clock = LateClock({0.03: 0.5})
    steps: list[float] = []
    report = run_periodic(steps.append, clock, PERIOD, lambda: False, duration_s=0.7,
                          tuning=NO_TUNING, max_catch_up_s=None)
    assert report["resyncs"] == 0 and len(steps) == 70


class EventTask:
    """An event-driven node: frames come at given times (``receive`` advances the
    clock to the next one if it is before the deadline), the time-driven duty at
    its deadlines; a signal starts a stop sequence of three more duties."""

    def __init__(self, clock: SimulatedClock, frames: list[float], period: float) -> None:
        self.clock = clock
        self.frames = list(frames)
        self.period = period
        self.next_due = 0.0
        self.log: list[tuple[str, float]] = []
        self.stopping_left: int | None = None

    @property
    def finished(self) -> bool:
        return self.stopping_left == 0

    def next_deadline(self, now: float) -> float:
        return self.next_due

    def receive(self, timeout_s: float):
        if self.frames and self.frames[0] <= self.clock.now() + timeout_s:
            at = self.frames.pop(0)
            self.clock.set(max(at, self.clock.now()))
            return at
        self.clock.set(self.clock.now() + timeout_s)
        return None

    def on_frame(self, msg, now: float, rx_wall: float) -> bool:
        self.log.append(("frame", now))
        return True

    def due(self, now: float, deadline: float) -> None:
        self.log.append(("due", now))
        self.next_due += self.period
        if self.stopping_left is not None:
            self.stopping_left -= 1

    def on_stop(self, now: float) -> bool:
        self.stopping_left = 3
        return False


def test_an_event_driven_node_handles_frames_between_its_deadlines_and_stops_in_sequence():
    clock = SimulatedClock(0.0)
    task = EventTask(clock, frames=[0.004, 0.006, 0.025], period=0.01)
    signalled = iter([False] * 6 + [True] * 100)
    report = DeadlineLoop(clock, 0.01, tuning=NO_TUNING,
                          should_stop=lambda: next(signalled)).run(task)
    assert task.log[:6] == [("due", 0.0), ("frame", 0.004), ("frame", 0.006), ("due", 0.01),
                            ("due", 0.02), ("frame", 0.025)]
    # the signal (7th cycle) starts the stop sequence (three more duties); the loop
    # ends when it is done
    assert task.log[6:] == [("due", 0.03), ("due", 0.04), ("due", 0.05)]
    assert task.finished and report["wakeups"] == 6


def test_slack_collections_follow_the_policy() -> None:
    """gc "slack": automatic collections off during the loop, the due ones run
    after each cycle's work (no prepare) and counted; the collector back on after."""
    assert gc.isenabled()
    seen, kept = [], []

    def step(now: float) -> None:
        seen.append(gc.isenabled())
        # 9000 live containers a cycle: generation 0 over its threshold (700) every time
        kept.extend([[], []] for _ in range(3000))

    report = run_periodic(step, SimulatedClock(), PERIOD, lambda: False, duration_s=0.1,
                          tuning=LoopTuning(gc="slack", freeze=False, prepare_s=0.0))
    assert seen == [False] * 10 and gc.isenabled()
    # one collection after each cycle's work (one generation a call), none inside it
    assert sum(report["tuning"]["slack_collections"]) == 10
    assert report["gc"]["collections"] == report["tuning"]["slack_collections"]


def test_the_tuning_travels_as_json_values() -> None:
    tuning = LoopTuning(gc="auto", freeze=False, mlock=True, cpus=(0,), prepare_s=0.0005,
                        rt_priority=50)
    assert LoopTuning.from_dict(tuning.as_dict()) == tuning
    assert "SCHED_FIFO 50" in tuning.describe()
    with pytest.raises(ValueError, match="rt_priority"):
        LoopTuning(rt_priority=100)


def test_a_periodic_task_ends_at_its_duration_whatever_the_wake_ups() -> None:
    task = PeriodicTask(lambda now: None, PERIOD, duration_s=0.05)
    clock = LateClock({0.04: 0.3})
    report = DeadlineLoop(clock, PERIOD, tuning=NO_TUNING, max_catch_up_s=0.1).run(task)
    assert report["frames"] == 5  # 0 .. 0.04; the late wake-up does not run past the end
