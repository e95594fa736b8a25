"""Variable-threshold event triggers (15)-(16) and (47)-(48).

A channel holds its last transmitted value v(t) = ω(t_k) for t ∈ [t_k, t_{k+1});
it transmits at a sample when |ω(t) − v(t)| ≥ a·|v(t)| + b (a ∈ (0,1), b > 0).
Checked once per sample, so the minimum inter-event time is one sample
(no Zeno behaviour). The very first sample always transmits (nothing held yet).
"""
from __future__ import annotations

import math
from typing import NamedTuple

from hil.common.jit import kernel


class TriggerState(NamedTuple):
    held: float  # last transmitted value
    has_sent: bool  # False until the first transmission


@kernel
def trigger_condition(control: float, held: float, relative: float, absolute: float) -> bool:
    """(16)/(48): |e| ≥ a|held| + b with e = ω − held."""
    return abs(control - held) >= relative * abs(held) + absolute


@kernel
def trigger_kernel(held: float, has_sent: bool, control: float, relative: float,
                   absolute: float, periodic: bool) -> tuple[float, bool]:
    """(held value, transmitted?) after one sample of (16)/(48) (``periodic``:
    every sample transmits) for a finite ``control`` (a kernel, :mod:`hil.common.jit`)."""
    if periodic or not has_sent or trigger_condition(control, held, relative, absolute):
        return control, True
    return held, False


@kernel
def step_limited_kernel(held: float, has_sent: bool, control: float, relative: float,
                        absolute: float, step_max: float) -> tuple[float, bool]:
    """:func:`step_limited_trigger_step` for a finite ``control``: (held, transmitted?)."""
    if not has_sent:
        return control, True
    if not trigger_condition(control, held, relative, absolute):
        return held, False
    error = control - held
    if error > step_max:
        return held + step_max, True
    if error < -step_max:
        return held - step_max, True
    return control, True


def _check_finite(control: float) -> None:
    if not math.isfinite(control):
        raise ValueError(f"non-finite continuous control law value {control!r}")


def trigger_step(state: TriggerState, control: float, relative: float,
                 absolute: float) -> tuple[TriggerState, bool]:
    """Returns (new state, transmitted?)."""
    _check_finite(control)
    held, sent = trigger_kernel(state.held, state.has_sent, control, relative, absolute, False)
    return (TriggerState(held, True), True) if sent else (state, False)


class PeriodicTrigger:
    """The time-triggered baseline: every sample transmits."""

    @staticmethod
    def step(state: TriggerState, control: float, relative: float,
             absolute: float) -> tuple[TriggerState, bool]:
        _check_finite(control)
        return TriggerState(control, True), True


def step_limited_trigger_step(state: TriggerState, control: float, relative: float,
                              absolute: float, step_max: float) -> tuple[TriggerState, bool]:
    """The steering command of ET-ACC-smooth (docs/controller.md): the condition
    of (48), |ω − held| ≥ a|held| + b, decides *when*; the value sent moves the
    held value towards ω by at most ``step_max`` (what a steering actuator
    accepts per frame; ``math.inf``: all the way, which is (48) itself). The
    first sample transmits ω itself. The actuator holds the value (zero-order
    hold), as for (48)."""
    _check_finite(control)
    held, sent = step_limited_kernel(state.held, state.has_sent, control, relative, absolute,
                                     step_max)
    return (TriggerState(held, True), True) if sent else (state, False)
