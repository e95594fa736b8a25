"""The simulated-clock loop the embedded engines share (hil.runner.stepping): what
runs in which order, how many steps, and how a run ends."""
from __future__ import annotations

from hil.runner.stepping import StepPlan, run_steps


class FakeController:
    """Finishes ``finish_after`` steps after it was stopped (its stop sequence),
    or faults at step ``fault_at``."""

    def __init__(self, log: list, duration_steps: int, fault_at: int | None = None,
                 finish_after: int = 3) -> None:
        self.log, self.duration_steps, self.fault_at = log, duration_steps, fault_at
        self.finish_after = finish_after
        self.mode, self.stop_reason, self.finished = "running", None, False
        self.steps = 0
        self._stopped_at: int | None = None

    def never_sampled(self, now: float) -> bool:
        """The real node faults (no_state_sample) if it never had a sample; this one had."""
        return False

    def stop(self, now: float, reason: str) -> None:
        self.log.append(("stop", round(now, 9), reason))
        self.stop_reason, self._stopped_at = reason, self.steps

    def step(self, now: float) -> None:
        self.log.append(("controller", round(now, 9)))
        self.steps += 1
        if self.fault_at is not None and self.steps == self.fault_at:
            self.mode = "fault"
        if self.stop_reason is None and self.steps >= self.duration_steps:
            self.stop(now, "duration")
        if self._stopped_at is not None and self.steps - self._stopped_at >= self.finish_after:
            self.finished = True


def _run(plan: StepPlan, controller: FakeController, log: list, stop_at: int | None = None):
    calls = {"n": 0}

    def should_stop() -> bool:
        calls["n"] += 1
        return stop_at is not None and calls["n"] > stop_at

    interrupted = run_steps(plan, controller, lambda now: log.append(("before", round(now, 9))),
                            lambda now: log.append(("after", round(now, 9))), should_stop)
    return interrupted


def test_order_per_step_and_the_tail_after_the_controller_finished() -> None:
    log: list = []
    controller = FakeController(log, duration_steps=5)
    assert not _run(StepPlan(0.01, 0.05, slack_s=1.0, tail_steps=2), controller, log)
    assert log[:3] == [("before", 0.0), ("controller", 0.0), ("after", 0.0)]
    # 5 steps, its stop sequence of 3 (finished at the 8th step), then 1 more tail step
    # (the step in which it finished counts as the first of the 2)
    assert [e for e in log if e[0] == "before"] == [("before", round(k * 0.01, 9))
                                                   for k in range(9)]
    assert controller.steps == 8 and ("stop", 0.04, "duration") in log


def test_a_latched_fault_stops_the_controller_once() -> None:
    log: list = []
    controller = FakeController(log, duration_steps=100, fault_at=2)
    _run(StepPlan(0.01, 1.0, slack_s=1.0, tail_steps=1), controller, log)
    assert [e for e in log if e[0] == "stop"] == [("stop", 0.01, "fault")]
    assert controller.steps == 2 + 3


def test_the_step_budget_is_the_duration_plus_the_slack() -> None:
    log: list = []
    controller = FakeController(log, duration_steps=10**9)  # never stops by itself
    _run(StepPlan(0.01, 0.1, slack_s=0.05, tail_steps=1), controller, log)
    assert controller.steps == 15
    assert log[-1] == ("stop", 0.15, "step budget exhausted")


def test_a_signal_stops_the_controller_and_bounds_the_rest_of_the_run() -> None:
    log: list = []
    controller = FakeController(log, duration_steps=10**9, finish_after=10**9)
    assert _run(StepPlan(0.01, 100.0, slack_s=0.0, tail_steps=1, interrupt_budget_s=0.04),
                controller, log, stop_at=3)
    assert ("stop", 0.03, "interrupted (signal)") in log
    assert controller.steps == 3 + 4  # the budget after the signal, then the budget's stop
    assert log[-1] == ("stop", 0.07, "step budget exhausted")
