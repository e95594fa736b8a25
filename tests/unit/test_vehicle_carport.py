"""hil.vehicle.carport: the opendbc car port wrapper (no bus, no emulator).

The cadence each profile states is checked against what the port's apply()
really sends; conversions, the disengage path and clamp counting exactly.
"""
from __future__ import annotations

import math

import pytest

pytest.importorskip("opendbc", reason="opendbc (the 'car' extra, Python >= 3.11, < 3.13) "
                    "is not installed")

from hil.vehicle.carport import CarPort, engagement_blockers
from hil.vehicle.cars import ANGLE, CURVATURE, PROFILES, get_profile

CARS = sorted(PROFILES)
STEP_NS = 10_000_000


@pytest.mark.parametrize("car", CARS)
def test_apply_cadence_is_the_profiles(car):
    """100 cycles (1 s) of a constant active CarControl: each command message
    comes exactly on the cycles its period says (no other messages)."""
    port = CarPort(car)
    sent: dict[int, list[int]] = {}
    for k in range(100):
        port.update(k * STEP_NS, [])
        for frame in port.actuate(k * STEP_NS, 500.0, 0.01, True):
            sent.setdefault(frame.address, []).append(k)
    profile = get_profile(car)
    expected = {}
    for spec in profile.commands:
        step = round(spec.period_s / 0.01)
        expected[spec.address] = [k for k in range(100) if k % step == 0]
    assert sent == expected


def test_profiles_name_real_port_messages():
    for car in CARS:
        profile = get_profile(car)
        port = CarPort(car)
        from opendbc.can.dbc import DBC
        db = DBC(profile.dbc)
        for spec in profile.commands:
            assert db.addr_to_msg[spec.address].name == spec.name
        assert port.params.steering == profile.steering


@pytest.mark.parametrize("car", CARS)
def test_conversions_are_inverse_and_documented(car):
    p = CarPort(car).params
    for delta in (-0.3, -0.01, 0.0, 0.02, 0.2):
        assert p.road_wheel_angle(p.steering_command(delta)) == pytest.approx(delta, abs=1e-15)
    if p.steering == ANGLE:
        expected = math.degrees(0.1) * p.steer_ratio
        assert p.steering_command(0.1) == pytest.approx(expected, rel=1e-15)
    else:
        assert p.steering == CURVATURE
        assert p.steering_command(0.1) == pytest.approx(math.tan(0.1) / p.wheelbase_m, rel=1e-15)
    assert p.accel_request(1000.0) == pytest.approx(1000.0 / p.mass_kg, rel=1e-15)
    assert p.traction_force(p.accel_request(-2500.0)) == pytest.approx(-2500.0, rel=1e-15)


def test_car_figures_come_from_the_port():
    """Mass includes opendbc's 136 kg payload; CG and steer ratio from CarSpecs."""
    tesla = CarPort("TESLA_MODEL_3").params
    assert (tesla.mass_kg, tesla.wheelbase_m, tesla.steer_ratio) == (1899.0 + 136.0, 2.875, 12.0)
    assert tesla.center_to_front_m == pytest.approx(0.5 * 2.875)
    ford = CarPort("FORD_ESCAPE_MK4").params
    assert ford.mass_kg == 1750.0 + 136.0
    assert ford.center_to_front_m == pytest.approx(0.44 * ford.wheelbase_m)
    vp = ford.vehicle_params()
    assert (vp.mass_kg, vp.cg_to_front_m) == (ford.mass_kg, ford.center_to_front_m)
    assert vp.cg_to_front_m + vp.cg_to_rear_m == pytest.approx(ford.wheelbase_m)
    assert vp.cg_height_m == 0.53  # Table 1 where the port has nothing


@pytest.mark.parametrize("car", CARS)
def test_car_control_active_and_disengaged(car):
    port = CarPort(car)
    p = port.params
    cc = port.make_car_control(3000.0, 0.05, True)
    assert (cc.enabled, cc.latActive, cc.longActive) == (True, True, True)
    assert cc.actuators.accel == pytest.approx(3000.0 / p.mass_kg, rel=1e-6)
    command = cc.actuators.steeringAngleDeg if p.steering == ANGLE else cc.actuators.curvature
    assert command == pytest.approx(p.steering_command(0.05), rel=1e-6)
    off = port.make_car_control(3000.0, 0.05, False)
    assert (off.enabled, off.latActive, off.longActive) == (False, False, False)
    assert off.actuators.accel == pytest.approx(-1.0)  # bounded braking, never positive


def test_disengage_accel_must_not_accelerate():
    with pytest.raises(ValueError, match="never accelerates"):
        CarPort("TESLA_MODEL_3", disengage_accel_mps2=0.5)
    with pytest.raises(ValueError):
        CarPort("TESLA_MODEL_3", disengage_accel_mps2=float("nan"))


def test_unknown_car_is_a_clear_error():
    with pytest.raises(KeyError, match="supported are"):
        CarPort("TESLA_MODEL_S_1950")


def test_tesla_clamps_counted():
    """Within the limits nothing is counted; a 30° road-wheel step (360° of
    steering wheel, 72 frames of 5°) and 3 m/s² (beyond 2.0) are."""
    port = CarPort("TESLA_MODEL_3")
    for k in range(40):
        port.update(k * STEP_NS, [])
        port.actuate(k * STEP_NS, 1000.0, math.radians(5.0 / 12.0) * 0.5, True)
    assert port.clamps.steering_frames == 20 and port.clamps.accel_frames == 10
    assert port.clamps.steering_clamped == 0 and port.clamps.accel_clamped == 0
    for k in range(40, 80):
        port.update(k * STEP_NS, [])
        port.actuate(k * STEP_NS, 3.0 * port.params.mass_kg, math.radians(30.0), True)
    assert port.clamps.steering_clamped == 20  # every frame still rate-limited
    assert port.clamps.accel_clamped == 10
    assert port.clamps.accel_max_excess_mps2 == pytest.approx(1.0, abs=0.02)
    # the key says the unit: the Tesla's steering command is a wheel angle [deg]
    keys = port.clamps.as_dict()
    assert "steering_max_excess_deg" in keys and "steering_max_excess_per_m" not in keys
    assert keys["steering_max_excess_deg"] == port.clamps.steering_max_excess > 0


def test_ford_curvature_clamped_beyond_0_02():
    port = CarPort("FORD_ESCAPE_MK4")
    for k in range(200):
        port.update(k * STEP_NS, [])
        port.actuate(k * STEP_NS, 0.0, math.atan(0.05 * port.params.wheelbase_m), True)
    assert port.clamps.steering_frames == 40
    assert port.clamps.steering_clamped == 40  # rate-limited, then held at 0.02 1/m
    keys = port.clamps.as_dict()  # a curvature [1/m]
    assert "steering_max_excess_per_m" in keys and "steering_max_excess_deg" not in keys
    # requested 0.05 1/m, held at 0.02: the largest excess is at least 0.03 1/m
    assert keys["steering_max_excess_per_m"] >= 0.03 - 1e-6


def test_non_finite_command_raises_when_active():
    port = CarPort("TESLA_MODEL_3")
    with pytest.raises(ValueError, match="non-finite"):
        port.actuate(0, float("nan"), 0.0, True)
    assert port.actuate(0, float("nan"), 0.0, False)  # the disengage path ignores it


def test_blockers_without_car_frames():
    port = CarPort("TESLA_MODEL_3")
    port.update(0, [])
    blockers = port.blockers()
    assert "can_invalid" in blockers and "cruise_not_engaged" in blockers
    assert blockers == engagement_blockers(port.car_state, port.drivable_gears, True)
