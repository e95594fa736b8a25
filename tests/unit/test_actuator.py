"""The plant-side steering actuator (rate limit) and the simulator path through it."""
from __future__ import annotations

import math

import numpy as np
import pytest

from controller_app.law.reference import get_scenario
from controller_app.law.types import ControlOutput
from hil.simulation.simulator import simulate
from plant_emulator.actuator import ActuatorParams, steering_actuator_step
from tests.unit.sim_fakes import ProportionalLaw

RATE = ActuatorParams(steering_rate_limit_radps=0.35)


def test_moves_at_most_rate_times_dt_towards_the_command():
    assert steering_actuator_step(0.0, 0.1, 0.01, RATE) == 0.35 * 0.01
    assert steering_actuator_step(0.0, -0.1, 0.01, RATE) == -0.35 * 0.01
    assert steering_actuator_step(0.05, 0.05, 0.01, RATE) == 0.05


def test_lands_exactly_on_a_command_within_reach():
    assert steering_actuator_step(0.1, 0.1 + 0.002, 0.01, RATE) == 0.1 + 0.002
    assert steering_actuator_step(0.1, 0.1 - 0.0035, 0.01, RATE) == 0.1 - 0.0035


def test_ramp_reaches_the_command_in_command_over_rate_seconds():
    applied, t, dt = 0.0, 0.0, 0.001
    while applied != 0.07:
        applied = steering_actuator_step(applied, 0.07, dt, RATE)
        t += dt
        assert applied <= 0.07
    assert t == pytest.approx(0.07 / 0.35, abs=dt)


def test_no_limit_and_zero_step_apply_the_command_at_once():
    assert steering_actuator_step(0.0, 0.9, 0.01, ActuatorParams()) == 0.9
    assert steering_actuator_step(0.0, 0.9, 0.0, ActuatorParams()) == 0.9
    assert steering_actuator_step(0.2, 0.9, 0.0, RATE) == 0.2


@pytest.mark.parametrize("rate", [0.0, -1.0, math.nan])
def test_bad_rate_is_rejected(rate):
    with pytest.raises(ValueError):
        ActuatorParams(steering_rate_limit_radps=rate)


@pytest.mark.parametrize("args", [(math.nan, 0.0, 0.01), (0.0, math.inf, 0.01),
                                  (0.0, 0.1, -0.01), (0.0, 0.1, math.nan)])
def test_bad_input_is_rejected(args):
    with pytest.raises(ValueError):
        steering_actuator_step(*args, RATE)


class StepCommand:
    """δ command 0.1 rad from t = 0 (one frame), T = 0: what the actuator makes of a jump."""

    def step(self, t_s, measurement, reference):
        return ControlOutput(0.0, 0.1, t_s == 0.0, t_s == 0.0, {})


def test_simulator_records_the_mean_applied_angle_and_the_command():
    """1 rad/s at a 1 ms plant step: the applied δ of sample k is the mean of
    the ramp values k·0.01 + 0.001·(1..10) until the command is reached."""
    res = simulate(StepCommand(), get_scenario("round"), duration_s=0.3,
                   actuator=ActuatorParams(steering_rate_limit_radps=1.0))
    assert np.all(res.steering_command_rad == 0.1)
    expected = [min(0.1, k * 0.01 + 0.0055) for k in range(30)]
    # 100 additions of 0.001 round to within 1e-15; 1e-13 leaves room for the mean
    assert res.steering_rad == pytest.approx(expected, abs=1e-13)
    assert "steering_command_rad" in res.timeseries()


def test_simulator_without_actuator_is_unchanged():
    law_a, law_b = ProportionalLaw(0.0, 0.05), ProportionalLaw(0.0, 0.05)
    plain = simulate(law_a, get_scenario("round"), duration_s=5.0)
    ideal = simulate(law_b, get_scenario("round"), duration_s=5.0, actuator=ActuatorParams())
    assert plain.steering_command_rad is None and "steering_command_rad" not in plain.timeseries()
    assert np.array_equal(plain.state, ideal.state)  # no limit: the same trajectory, bit for bit
    assert np.array_equal(plain.steering_rad, ideal.steering_rad)


def test_rate_limited_plant_changes_the_trajectory_and_bounds_the_applied_rate():
    law_a, law_b = ProportionalLaw(0.0, 0.05), ProportionalLaw(0.0, 0.05)
    free = simulate(law_a, get_scenario("sudden"), duration_s=5.0)
    limited = simulate(law_b, get_scenario("sudden"), duration_s=5.0, actuator=RATE)
    assert not np.array_equal(free.state, limited.state)
    assert np.max(np.abs(np.diff(limited.steering_rad))) <= 0.35 * 0.01 * (1 + 1e-12)
