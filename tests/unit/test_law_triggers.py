"""Event triggers (15)-(16), (47)-(48): transmit exactly when
|ω − held| ≥ a|held| + b; hold otherwise; one decision per sample."""
from __future__ import annotations

import math

import numpy as np
import pytest

from controller_app.law import make_controller
from controller_app.law.reference import get_scenario
from controller_app.law.triggers import (
    PeriodicTrigger,
    TriggerState,
    trigger_condition,
    trigger_step,
)
from hil.simulation.simulator import simulate

A, B = 0.5, 0.05


def test_first_sample_always_transmits():
    state, sent = trigger_step(TriggerState(0.0, False), 0.0, A, B)
    assert sent and state == TriggerState(0.0, True)


def test_no_transmission_while_the_condition_is_false():
    state = TriggerState(100.0, True)
    for control in (100.0, 149.9, 50.1, 100.0 + 0.5 * 100.0 + 0.05 - 1e-9):
        assert not trigger_condition(control, 100.0, A, B)
        new, sent = trigger_step(state, control, A, B)
        assert not sent and new is state  # the held value stays


def test_transmission_exactly_at_the_threshold_and_beyond():
    held = -200.0
    threshold = A * abs(held) + B
    for control in (held + threshold, held - threshold, held + 10 * threshold):
        new, sent = trigger_step(TriggerState(held, True), control, A, B)
        assert sent and new.held == control


def test_zero_held_value_uses_the_absolute_threshold():
    assert not trigger_step(TriggerState(0.0, True), 0.049, A, B)[1]
    assert trigger_step(TriggerState(0.0, True), -0.05, A, B)[1]


def test_periodic_mode_transmits_every_sample():
    state = TriggerState(1.0, True)
    for control in (1.0, 1.0, 1.0000001):
        state, sent = PeriodicTrigger.step(state, control, A, B)
        assert sent and state.held == control


@pytest.mark.parametrize("step", [trigger_step, PeriodicTrigger.step])
def test_non_finite_control_is_an_error(step):
    with pytest.raises(ValueError):
        step(TriggerState(0.0, True), math.nan, A, B)


@pytest.mark.parametrize("name", ["et-acc", "et-dac"])
def test_closed_loop_trigger_flags_match_the_condition(name):
    """In a real run: each channel transmits exactly when (16)/(48) holds for the
    continuous law ω and the previously held value, and the held value changes
    only at its own transmissions (no Zeno: at most one event per 0.01 s sample)."""
    controller = make_controller(name)
    res = simulate(controller, get_scenario("round"), duration_s=15.0)
    p = controller.params.triggers
    for held, law, sent, a, b in (
            (res.traction_n, res.internals["traction_law_n"], res.traction_sent, p.a_u, p.b_u),
            (res.steering_rad, res.internals["steering_law_rad"], res.steering_sent, p.a_r, p.b_r)):
        prev = held[:-1]
        expected = np.abs(law[1:] - prev) >= a * np.abs(prev) + b
        np.testing.assert_array_equal(sent[1:], expected)
        assert sent[0]
        np.testing.assert_array_equal(held[1:][sent[1:]], law[1:][sent[1:]])
        np.testing.assert_array_equal(held[1:][~sent[1:]], prev[~sent[1:]])
        assert 0 < sent.sum() < sent.size  # events happen, and not at every sample
        gaps = np.diff(res.t_s[sent])
        assert gaps.min() >= 0.01 - 1e-12  # minimum inter-event time: one sample


def test_periodic_trigger_mode_of_et_acc_sends_every_sample():
    res = simulate(make_controller("et-acc", trigger_mode="periodic"), get_scenario("round"),
                   duration_s=2.0)
    assert res.traction_sent.all() and res.steering_sent.all()
    np.testing.assert_array_equal(res.traction_n, res.internals["traction_law_n"])
