"""hil.vehicle.car_model: the emulated car turns like opendbc's VehicleModel at
every speed (issue 22, item 0).

Error model of the steady-state comparison: the lateral model is opendbc's
``create_dyn_state_matrices`` (checked entry by entry) plus the drive force's
T·δ tilt, so its steady-state yaw rate is VehicleModel's times exactly
(C_f + T)/C_f; the integrator is exact for the lateral state at a held speed,
and the speed is held to 1e-9 m/s by the holding force, so after 20 s the
simulated r equals that prediction to 1e-9 relative. The target (2 %) is then
|T/C_f| <= 0.02 with the T the car needs to hold its speed.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("opendbc", reason="opendbc (the 'car' extra, Python >= 3.11, < 3.13) "
                    "is not installed")

from opendbc.car.vehicle_model import VehicleModel, create_dyn_state_matrices

from hil.vehicle import car_model
from hil.vehicle.car_model import CarModelParams
from hil.vehicle.carport import open_car_params
from hil.vehicle.estimator import EstimatorParams, PoseEstimator

CARS = ("TESLA_MODEL_3", "FORD_ESCAPE_MK4")
# 0.5 .. 30 m/s (the range) and two creeping speeds below it
SPEEDS = (0.1, 0.25, 0.5, 0.75, 1.0, 1.26, 2.0, 3.0, 5.0, 7.5, 10.0, 15.0, 20.0, 25.0, 30.0)


def _road_wheel_angle(u: float) -> float:
    """A steady road-wheel angle within the linear tyre range: 0.3 rad at
    walking pace, 3 m/s² of lateral acceleration at speed [rad]."""
    return min(0.3, 3.0 * 2.9 / (u * u))


def _holding_force(u: float, v: float, r: float, delta: float, c) -> float:
    """T with u̇ = 0 at (u, v, r, δ)."""
    return -(v * r - c.fg + c.aero_per_m * u * u - c.rear_share * u * r * delta) / c.inv_m


@pytest.mark.parametrize("car", CARS)
def test_the_lateral_model_is_opendbcs(car):
    cp, port = open_car_params(car)
    vm = VehicleModel(cp)
    est = PoseEstimator(EstimatorParams.from_port(port))
    for u in SPEEDS:
        a_ref, b_ref = create_dyn_state_matrices(u, vm)
        a_mat, b_mat = est.matrices(u)
        assert np.allclose(a_mat, a_ref, rtol=1e-12, atol=0), u
        # opendbc's B is per steering-wheel angle; ours per road-wheel angle
        assert np.allclose(b_mat[:, 0], b_ref[:, 0] * cp.steerRatio, rtol=1e-12, atol=0), u


@pytest.mark.parametrize("car", CARS)
@pytest.mark.parametrize("u0", SPEEDS)
def test_steady_state_yaw_rate_is_opendbcs_vehicle_model(car, u0):
    cp, port = open_car_params(car)
    vm = VehicleModel(cp)
    c = car_model.coefficients(CarModelParams.from_port(port))
    delta = _road_wheel_angle(u0)
    state = (0.0, 0.0, 0.0, u0, 0.0, 0.0)  # driving straight, then the wheel is turned
    for _ in range(2000):  # 20 s, the force re-set every 10 ms as the car's ACC does
        _, _, _, u, v, r = state
        traction = _holding_force(u, v, r, delta, c) + 1e4 * (u0 - u)
        state = car_model.advance(state, traction, delta, 0.001, 10, c)
    _, _, _, u, v, r = state
    assert u == pytest.approx(u0, abs=1e-9)
    traction = _holding_force(u, v, r, delta, c)
    r_vm = vm.yaw_rate(delta * cp.steerRatio, u, 0.0)
    predicted = r_vm * (c.cf + traction) / c.cf  # the model's steady state, exactly
    assert r == pytest.approx(predicted, rel=1e-9)
    assert r == pytest.approx(car_model.lateral_steady_state(u, traction, delta, c)[1], rel=1e-9)
    assert abs(r / r_vm - 1.0) <= 0.02  # issue 22's fidelity target
    assert abs(traction / c.cf) < 0.005  # the whole difference: the drive force's tilt


@pytest.mark.parametrize("car", CARS)
def test_at_standstill_nothing_moves_and_creeping_is_kinematic(car):
    _, port = open_car_params(car)
    p = CarModelParams.from_port(port)
    c = car_model.coefficients(p)
    # no lateral motion at u = 0, whatever the wheel (the emulator's brakes keep u there)
    _, _, psi, _, v, r = car_model.advance((0.0,) * 6, 0.0, 0.4, 0.001, 100, c)
    assert (psi, v, r) == (0.0, 0.0, 0.0)
    v_ss, r_ss = car_model.lateral_steady_state(0.0, 500.0, 0.4, c)
    assert (v_ss, r_ss) == (0.0, 0.0)
    # at 1 cm/s with the wheel at 0.4 rad: r = u δ / L (1 − K u²) and v = b r, to rounding
    u = 0.01
    v, r = car_model.lateral_step(0.0, 0.0, u, 0.0, 0.4, 0.001, c)
    assert r == pytest.approx(u * 0.4 / (p.wheelbase_m * (1.0 - p.slip_factor_s2pm2 * u * u)),
                              rel=1e-9)
    assert v == pytest.approx(p.cg_to_rear_m * r, rel=1e-4)


def test_the_transition_matrix_is_the_matrix_exponential():
    """Closed form against a Taylor series (scaling and squaring) at speeds with
    real and complex eigenvalues, and finite where cosh would overflow."""
    _, port = open_car_params("TESLA_MODEL_3")
    c = car_model.coefficients(CarModelParams.from_port(port))

    def expm(a, t):
        m = a * t
        k = max(0, int(math.ceil(math.log2(max(np.abs(m).max(), 1e-300)))) + 4)
        m = m / 2 ** k
        out, term = np.eye(2), np.eye(2)
        for n in range(1, 30):
            term = term @ m / n
            out = out + term
        for _ in range(k):
            out = out @ out
        return out

    for u in (0.3, 2.0, 10.0, 30.0):
        inv_u = 1.0 / u
        a = np.array(((c.a11 * inv_u, c.a12_m * inv_u - u), (c.a21 * inv_u, c.a22 * inv_u)))
        got = np.array(car_model.transition(u, 0.001, c)).reshape(2, 2)
        assert np.allclose(got, expm(a, 0.001), rtol=1e-9, atol=1e-15), u
    tiny = car_model.transition(1e-5, 0.001, c)
    assert all(math.isfinite(x) and abs(x) < 1e-12 for x in tiny)


def test_a_perturbed_car_is_a_different_car():
    _, port = open_car_params("FORD_ESCAPE_MK4")
    p = CarModelParams.from_port(port)
    heavier = p.scaled(mass_kg=1.2, cornering_front_npr=0.8)
    assert heavier.mass_kg == pytest.approx(1.2 * p.mass_kg)
    assert heavier.cornering_front_npr == pytest.approx(0.8 * p.cornering_front_npr)
    assert heavier.slip_factor_s2pm2 < p.slip_factor_s2pm2 < 0.0  # more understeer
    with pytest.raises(ValueError):
        CarModelParams.from_port(port, mass_kg=0.0)
