"""hil.vehicle.interface: the in-memory FakeCarSide follows the car side's
engagement rule (runs without opendbc)."""
from __future__ import annotations

import math

import pytest

from hil.vehicle.interface import CarSideInterface, FakeCarSide
from plant_emulator.model import VehicleParams, rk4_advance


def test_fake_car_side_engages_on_a_rising_edge_and_integrates_model_5():
    side = FakeCarSide((0.0, 0.0, 0.0, 5.0, 0.0, 0.0))
    assert isinstance(side, CarSideInterface)
    side.step(0.0, 1000.0, 0.01, True)
    expected = rk4_advance((0.0, 0.0, 0.0, 5.0, 0.0, 0.0), 1000.0, 0.01, 0.001, 10,
                           VehicleParams())
    assert side.status().engaged and side.estimate().as_measurement() == tuple(expected)


def test_fake_car_side_disengages_brakes_and_needs_a_new_edge():
    side = FakeCarSide((0.0, 0.0, 0.0, 5.0, 0.0, 0.0))
    side.step(0.0, 2000.0, 0.0, True)
    side.step(0.01, float("nan"), 0.0, True)
    status = side.status()
    assert not status.engaged and status.disengage_reason == "non_finite_command"
    u_before = side.state[3]
    for k in range(2, 50):
        side.step(k * 0.01, 2000.0, 0.0, True)  # still True: no new edge
    assert not side.status().engaged
    assert side.state[3] < u_before  # braking, never propulsion
    side.step(0.5, 2000.0, 0.0, False)
    side.step(0.51, 2000.0, 0.0, True)
    assert side.status().engaged and side.status().engagements == 2


def test_fake_car_side_refuses_a_non_finite_external_pose():
    side = FakeCarSide((0.0,) * 6)
    with pytest.raises(ValueError, match="finite"):
        side.set_external_pose(0.0, math.inf, 0.0)
