"""Model (5): hand-derived cases, the steady circle, RK4 order, fast path."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.simulation.steady_state import steady_circle
from plant_emulator.model import (
    VehicleParams,
    derivative,
    jit_available,
    lumped_dynamics,
    rk4_advance,
    rk4_advance_python,
    rk4_step,
)

P = VehicleParams()
ROUND_SPEED_MPS = 2.0 * math.pi * 10.0 / 50.0  # Section 6.1 circle: 2π·10 m in 50 s


def integrate(state, traction, steering, dt, seconds, params=P):
    return np.array(rk4_advance(tuple(state), traction, steering, dt, round(seconds / dt), params))


# ------------------------------------------------------- straight-line coasting
def coasting_closed_form(u0: float, t: float, params: VehicleParams = P) -> tuple[float, float]:
    """ψ = v = r = δ = T = 0: u̇ = −A − B u² with A = f g, B = (k₂ − f k₁)/m.
    Solution (while u > 0): u(t) = √(A/B) tan(θ₀ − √(AB) t), θ₀ = atan(u₀ √(B/A)),
    x(t) = ln(cos(θ₀ − √(AB) t) / cos θ₀) / B."""
    a = params.rolling_friction * params.gravity_mps2
    b = (params.drag_coeff - params.rolling_friction * params.lift_coeff) / params.mass_kg
    theta0 = math.atan(u0 * math.sqrt(b / a))
    phase = theta0 - math.sqrt(a * b) * t
    assert phase > 0.0, "closed form only holds until the car stops"
    return math.log(math.cos(phase) / math.cos(theta0)) / b, math.sqrt(a / b) * math.tan(phase)


def test_coasting_derivative_by_hand():
    u = 20.0
    d = derivative(0.0, np.array([0.0, 0.0, 0.0, u, 0.0, 0.0]), 0.0, 0.0, P)
    # u̇ = −f g + (f k₁ − k₂) u²/m = −0.02·9.81 + (0.02·0.005 − 0.41)·400/1480
    expected_du = -0.02 * 9.81 + (0.02 * 0.005 - 0.41) * 400.0 / 1480.0
    assert d[3] == pytest.approx(expected_du, rel=1e-12)
    # ṙ = −f m h u r /I = 0 at r = 0; no lateral motion
    np.testing.assert_allclose(d[[1, 2, 4, 5]], 0.0, atol=1e-15)
    assert d[0] == pytest.approx(u)


@pytest.mark.parametrize("u0", [8.0, 20.0, 35.0])
def test_coasting_matches_closed_form(u0):
    seconds = 30.0
    state = integrate([0.0, 0.0, 0.0, u0, 0.0, 0.0], 0.0, 0.0, 0.01, seconds)
    x_exact, u_exact = coasting_closed_form(u0, seconds)
    assert state[3] == pytest.approx(u_exact, rel=1e-9)
    assert state[0] == pytest.approx(x_exact, rel=1e-9)
    np.testing.assert_allclose(state[[1, 2, 4, 5]], 0.0, atol=1e-12)
    assert state[3] < u0  # drag and rolling friction only decelerate


def test_coasting_along_a_heading_is_a_rotated_straight_line():
    psi = math.radians(30.0)
    state = integrate([1.0, 2.0, psi, 20.0, 0.0, 0.0], 0.0, 0.0, 0.01, 10.0)
    x_exact, _ = coasting_closed_form(20.0, 10.0)
    assert state[0] == pytest.approx(1.0 + x_exact * math.cos(psi), rel=1e-9)
    assert state[1] == pytest.approx(2.0 + x_exact * math.sin(psi), rel=1e-9)


# ------------------------------------------------------------- steady circle
@pytest.mark.parametrize("params", [
    P,
    VehicleParams(steer_term_sign=1.0),
    VehicleParams(tyre_speed_floor_mps=0.0, steer_term_sign=1.0),  # (5) as printed
    VehicleParams(yaw_damping_front_sign=-1.0),
], ids=["default", "printed-sign", "printed-model", "printed-yaw-damping"])
@pytest.mark.parametrize("radius_m,speed_mps", [(10.0, ROUND_SPEED_MPS), (50.0, 15.0)])
def test_steady_circle_is_an_equilibrium(params, radius_m, speed_mps):
    s = steady_circle(radius_m, speed_mps, params)
    state = np.array([0.0, 0.0, 0.0, s.u_mps, s.v_mps, s.r_radps])
    d = derivative(0.0, state, s.traction_n, s.steering_rad, params)
    np.testing.assert_allclose(d[3:], 0.0, atol=1e-9)  # u̇ = v̇ = ṙ = 0
    assert math.hypot(d[0], d[1]) == pytest.approx(speed_mps, rel=1e-12)
    assert d[2] == pytest.approx(speed_mps / radius_m, rel=1e-12)
    # held inputs keep the car on the circle: distance to the centre stays R
    beta = math.atan2(s.v_mps, s.u_mps)  # course = ψ + β, centre on its left
    centre = (-radius_m * math.sin(beta), radius_m * math.cos(beta))
    end = integrate(state, s.traction_n, s.steering_rad, 0.005, 20.0, params)
    assert math.hypot(end[0] - centre[0], end[1] - centre[1]) == pytest.approx(radius_m, abs=1e-6)


def test_default_model_steady_circle_reproduces_table_3_mci():
    """docs/model.md: with steer_term_sign = −1, the 5 m/s floor and the physical
    yaw damping the steady T, δ on the round circle are Table 3's MCI-T
    (859.486 N) and MCI-δ (0.067 rad) to within 1 %; the model as printed
    needs a braking force of kilonewtons and four times the steering."""
    s = steady_circle(10.0, ROUND_SPEED_MPS, P)
    assert s.traction_n == pytest.approx(859.486, rel=0.01)
    assert s.steering_rad == pytest.approx(0.067, rel=0.01)
    printed = steady_circle(10.0, ROUND_SPEED_MPS,
                            VehicleParams(steer_term_sign=1.0, tyre_speed_floor_mps=0.0))
    assert printed.traction_n < -5000.0
    assert printed.steering_rad > 3.0 * 0.067


# --------------------------------------------------------------- RK4 and fast
def test_rk4_is_fourth_order():
    state = np.array([0.0, 0.0, 0.3, 10.0, 0.2, 0.1])  # u above the floor: smooth RHS
    traction, steering = 1500.0, 0.05
    exact = integrate(state, traction, steering, 0.005 / 32, 2.0)
    errors = [np.max(np.abs(integrate(state, traction, steering, dt, 2.0) - exact))
              for dt in (0.02, 0.01, 0.005)]
    orders = [math.log2(errors[i] / errors[i + 1]) for i in range(2)]
    assert all(3.6 < order < 4.4 for order in orders), (errors, orders)


finite = st.floats(-1e3, 1e3, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(x=finite, y=finite, psi=st.floats(-20, 20), u=st.floats(-5, 40), v=st.floats(-3, 3),
       r=st.floats(-2, 2), traction=st.floats(-2e4, 2e4), steering=st.floats(-0.6, 0.6),
       n=st.integers(1, 10))
def test_fast_path_equals_reference_rk4(x, y, psi, u, v, r, traction, steering, n):
    state = np.array([x, y, psi, u, v, r])
    reference = state
    for _ in range(n):
        reference = rk4_step(0.0, reference, traction, steering, 0.001, P)
    fast = np.array(rk4_advance(tuple(state), traction, steering, 0.001, n, P))
    python = np.array(rk4_advance_python(tuple(state), traction, steering, 0.001, n, P))
    np.testing.assert_allclose(python, reference, rtol=1e-13, atol=1e-12)
    np.testing.assert_allclose(fast, reference, rtol=1e-13, atol=1e-12)


def test_jit_path_is_used_when_numba_is_installed():
    numba = pytest.importorskip("numba")
    import os
    if os.environ.get("HIL_NO_JIT"):
        pytest.skip("HIL_NO_JIT set")
    assert jit_available(), f"numba {numba.__version__} is installed but the JIT path is off"


def test_tyre_floor_keeps_the_start_from_rest_finite():
    d = derivative(0.0, np.zeros(6), 1000.0, 0.1, P)
    assert np.all(np.isfinite(d))


def test_without_floor_u_zero_is_a_clear_error():
    params = VehicleParams(tyre_speed_floor_mps=0.0)
    with pytest.raises(ValueError, match="singular"):
        derivative(0.0, np.zeros(6), 0.0, 0.0, params)
    with pytest.raises(ValueError, match="singular"):
        rk4_advance((0.0,) * 6, 0.0, 0.0, 0.001, 1, params)
    with pytest.raises(ValueError, match="singular"):
        rk4_advance_python((0.0,) * 6, 0.0, 0.0, 0.001, 1, params)


@pytest.mark.parametrize("kwargs", [{"mass_kg": 0.0}, {"yaw_inertia_kgm2": float("nan")},
                                    {"tyre_speed_floor_mps": -1.0}, {"steer_term_sign": 0.5},
                                    {"yaw_damping_front_sign": 0.0}])
def test_bad_params_are_rejected(kwargs):
    with pytest.raises(ValueError):
        VehicleParams(**kwargs)


def test_lumped_dynamics_are_the_non_control_terms():
    state = np.array([0.0, 0.0, 0.2, 8.0, 0.3, 0.15])
    mu_u, mu_r = lumped_dynamics(state, 0.0, 0.0, P)
    d = derivative(0.0, state, 0.0, 0.0, P)
    assert (mu_u, mu_r) == pytest.approx((d[3], d[5]), rel=1e-12)
    # μ_u does not depend on T; μ_r holds no a(C_f + T)δ/I term
    mu_u2, mu_r2 = lumped_dynamics(state, 2500.0, 0.0, P)
    assert mu_u2 == pytest.approx(mu_u, rel=1e-12)
    d2 = derivative(0.0, state, 2500.0, 0.04, P)
    _, mu_r3 = lumped_dynamics(state, 2500.0, 0.04, P)
    a, cf = P.cg_to_front_m, P.cornering_front_npr
    assert mu_r3 == pytest.approx(d2[5] - a * (cf + 2500.0) * 0.04 / P.yaw_inertia_kgm2, rel=1e-12)
    assert mu_r2 == pytest.approx(mu_r, rel=1e-12)


def test_broken_jit_cache_falls_back_to_the_python_path(monkeypatch, caplog):
    """A numba cache written concurrently by another process can fail to load
    (EOFError): the plant must go on, on the same _rhs source in pure Python."""
    from plant_emulator import model

    def broken(*_args):
        raise EOFError("Ran out of input")

    monkeypatch.setattr(model, "_rk4_core_jit", broken)
    params = model.VehicleParams()
    state = (0.0, 0.0, 0.785, 6.0, 0.1, 0.05)
    with caplog.at_level("WARNING", logger="plant_emulator.model"):
        got = model.rk4_advance(state, 900.0, 0.05, 1e-3, 10, params)
    assert got == model.rk4_advance_python(state, 900.0, 0.05, 1e-3, 10, params)
    assert model._rk4_core_jit is None  # disabled for the rest of the process
    assert "pure-Python path" in caplog.text
