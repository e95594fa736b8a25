"""The simulated-clock loop the embedded engines share (``hil.runner.embedded``,
``hil.runner.chain``): one controller step per loop step between what the vehicle
side does before it and after it, the controller's stop on a fault or a
signal, progress, and a short tail after the controller finished so the
vehicle side sees its stop sequence."""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class StepPlan:
    step_s: float  # one loop step [s]
    duration_s: float  # the scenario time [s]
    slack_s: float  # steps allowed past the duration: the stop sequence, a car's start [s]
    tail_steps: int  # steps still run after the controller finished
    # after a signal: run at most this much longer (None: the step budget stays) [s]
    interrupt_budget_s: float | None = None


def run_steps(plan: StepPlan, controller: Any, before: Callable[[float], None],
              after: Callable[[float], None], should_stop: Callable[[], bool],
              progress: Callable[[float, float], None] | None = None) -> bool:
    """Step until the controller has finished and the tail is run (or the step
    budget is exhausted: the controller is stopped with that reason). Each step
    at ``now = k·step_s``: ``before(now)``, the controller's step unless it has
    finished (a latched fault stops it), ``after(now)``. Returns whether a
    signal interrupted the run."""
    step = plan.step_s
    max_steps = int(round((plan.duration_s + plan.slack_s) / step))
    interrupted = False
    next_progress = 0.0
    tail_steps = None  # steps still to run after the controller finished
    k = 0
    while k < max_steps:
        now = k * step
        if not interrupted and should_stop():
            interrupted = True
            controller.stop(now, "interrupted (signal)")
            if plan.interrupt_budget_s is not None:
                max_steps = k + int(round(plan.interrupt_budget_s / step))
        before(now)
        if not controller.finished:
            controller.step(now)
            if controller.mode == "fault" and controller.stop_reason is None:
                controller.stop(now, "fault")  # latched: finish the run
        after(now)
        if progress is not None and now >= next_progress:
            progress(now, plan.duration_s)
            next_progress += plan.duration_s / 10.0
        k += 1
        if controller.finished:
            if tail_steps is None:
                tail_steps = plan.tail_steps
            tail_steps -= 1
            if tail_steps <= 0:
                break
    else:
        controller.never_sampled(k * step)
        controller.stop(k * step, "step budget exhausted")
    return interrupted
