"""Variable-threshold event triggers (15)-(16) and (47)-(48).

A channel holds its last transmitted value v(t) = ω(t_k) for t ∈ [t_k, t_{k+1});
it transmits at a sample when |ω(t) − v(t)| ≥ a·|v(t)| + b (a ∈ (0,1), b > 0).
Checked once per sample, so the minimum inter-event time is one sample
(no Zeno behaviour). The very first sample always transmits (nothing held yet).
"""
from __future__ import annotations

import math
from typing import NamedTuple


class TriggerState(NamedTuple):
    held: float  # last transmitted value
    has_sent: bool  # False until the first transmission


def trigger_condition(control: float, held: float, relative: float, absolute: float) -> bool:
    """(16)/(48): |e| ≥ a|held| + b with e = ω − held."""
    return abs(control - held) >= relative * abs(held) + absolute


def trigger_step(state: TriggerState, control: float, relative: float,
                 absolute: float) -> tuple[TriggerState, bool]:
    """Returns (new state, transmitted?)."""
    if not math.isfinite(control):
        raise ValueError(f"non-finite continuous control law value {control!r}")
    if not state.has_sent or trigger_condition(control, state.held, relative, absolute):
        return TriggerState(control, True), True
    return state, False


class PeriodicTrigger:
    """The time-triggered baseline: every sample transmits."""

    @staticmethod
    def step(state: TriggerState, control: float, relative: float,
             absolute: float) -> tuple[TriggerState, bool]:
        if not math.isfinite(control):
            raise ValueError(f"non-finite continuous control law value {control!r}")
        return TriggerState(control, True), True


def step_limited_trigger_step(state: TriggerState, control: float, relative: float,
                              absolute: float, step_max: float) -> tuple[TriggerState, bool]:
    """The steering command of ET-ACC-smooth (docs/controller.md): the condition
    of (48), |ω − held| ≥ a|held| + b, decides *when*; the value sent moves the
    held value towards ω by at most ``step_max`` (what a steering actuator
    accepts per frame; ``math.inf``: all the way, which is (48) itself). The
    first sample transmits ω itself. The actuator holds the value (zero-order
    hold), as for (48)."""
    if not math.isfinite(control):
        raise ValueError(f"non-finite continuous control law value {control!r}")
    if not state.has_sent:
        return TriggerState(control, True), True
    if not trigger_condition(control, state.held, relative, absolute):
        return state, False
    error = control - state.held
    if error > step_max:
        return TriggerState(state.held + step_max, True), True
    if error < -step_max:
        return TriggerState(state.held - step_max, True), True
    return TriggerState(control, True), True
