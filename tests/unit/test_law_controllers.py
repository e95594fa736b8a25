"""ET-ACC / ET-DAC / RDC step objects: the laws (35), (64) and the adaptive
laws against hand-computed values and finite differences, input validation,
reset, and property tests (nothing NaN or unbounded)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from controller_app.law import CONTROLLER_NAMES, ENVELOPE_CONTROLLERS, make_controller, make_params
from controller_app.law.et_acc import smooth_abs_gain
from controller_app.law.kinematics import kinematic_errors
from controller_app.law.params import NN_BASE_SCALES, NN_SCALE_DELTA_RAD
from controller_app.law.rbf import RbfNetwork
from controller_app.law.reference import Scenario, round_reference
from controller_app.law.types import Measurement, Reference
from hil.simulation.simulator import simulate

#: the paper's laws (the car-grade ones have their own properties: test_law_car.py)
PAPER_LAWS = tuple(n for n in CONTROLLER_NAMES if n not in ENVELOPE_CONTROLLERS)
M0 = Measurement(1.0, 2.0, 0.6, 1.5, 0.05, 0.1)
R0 = Reference(2.0, 3.0, 1.0, 0.5, 0.1, -0.05)
DT = 0.01


# ------------------------------------------------------------------ factory
def test_factory_names_and_modes():
    for name in CONTROLLER_NAMES:
        c = make_controller(name)
        assert c.step(0.0, M0, R0).traction_sent
    assert make_controller("et-acc").params.composite is True
    assert make_controller("et-dac").params.composite is False
    assert make_controller("rdc").params.trigger_mode == "periodic"
    assert make_controller("et-acc", trigger_mode="periodic").params.trigger_mode == "periodic"
    assert make_params("et-acc", k_r=7.0, width=1.5).adaptive.k_r == 7.0


@pytest.mark.parametrize("name, overrides", [
    ("pid", {}), ("et-acc", {"no_such_gain": 1.0}), ("et-acc", {"trigger_mode": "sometimes"}),
    ("rdc", {"trigger_mode": "never"}), ("et-dac", {"composite": True}),
    ("et-acc", {"steer_bias_reading": "guess"})])
def test_factory_rejects_bad_names_and_options(name, overrides):
    with pytest.raises(ValueError):
        make_controller(name, **overrides)


# ------------------------------------------------------------- first sample
def test_first_sample_is_the_pure_feedback_part_of_35_and_64():
    """Ŵ = 0, β̂ = ξ̂ = 0 at t = 0: ω_u = −m(1+a_u) k_u u_e and
    ω_r = −I_z(1+a_r)/(a(C_f+T)) [k_r r_e + (C_f+T) b_r² r_e/√((C_f+T)² b_r² r_e² + σ²)]."""
    c = make_controller("et-acc")
    p = c.params
    out = c.step(0.0, M0, R0)
    k = kinematic_errors(M0, R0, p.kinematics)
    m, a_u = p.vehicle.mass_kg, p.triggers.a_u
    assert out.internals["traction_law_n"] == pytest.approx(
        -m * (1 + a_u) * p.adaptive.k_u * k.speed_error_mps, rel=1e-12)
    assert out.traction_n == out.internals["traction_law_n"]  # first sample transmits
    cf_t = p.vehicle.cornering_front_npr + out.traction_n
    gain = p.vehicle.yaw_inertia_kgm2 * (1 + p.triggers.a_r) / (p.vehicle.cg_to_front_m * cf_t)
    r_e, b_r, sigma = k.yaw_rate_error_radps, p.triggers.b_r, 0.5
    bias = cf_t * b_r ** 2 * r_e / math.sqrt((cf_t * b_r * r_e) ** 2 + sigma ** 2)
    assert out.internals["steering_law_rad"] == pytest.approx(
        -gain * (p.adaptive.k_r * r_e + bias), rel=1e-12)


def test_traction_law_derivative_in_u_matches_finite_difference():
    """∂ω_u/∂u at Ŵ = 0, β̂ = 0 is −m(1+a_u)k_u·∂u_e/∂u = −m(1+a_u)k_u."""
    h = 1e-5
    hi = make_controller("et-acc").step(0.0, M0._replace(u_mps=M0.u_mps + h), R0)
    lo = make_controller("et-acc").step(0.0, M0._replace(u_mps=M0.u_mps - h), R0)
    numeric = (hi.internals["traction_law_n"] - lo.internals["traction_law_n"]) / (2 * h)
    p = make_params("et-acc")
    assert numeric == pytest.approx(-p.vehicle.mass_kg * (1 + p.triggers.a_u) * p.adaptive.k_u,
                                    rel=1e-6)


def test_adaptive_laws_take_one_euler_step_of_the_paper_equations():
    """After samples at t = 0 and t = dt: (37), (66), (22), (20) integrated once."""
    c = make_controller("et-acc")
    p, ad = c.params, c.params.adaptive
    first = c.step(0.0, M0, R0)
    u_e, r_e = first.internals["speed_error_mps"], first.internals["yaw_rate_error_radps"]
    sigma = 0.5
    c.step(DT, M0, R0)
    assert c.beta_hat_u == pytest.approx(DT * ad.lambda_u * u_e ** 2 / math.hypot(u_e, sigma))
    assert c.xi_hat_r == pytest.approx(DT * ad.lambda_r * r_e ** 2 / math.hypot(r_e, sigma))
    # (22) with z_uNN(0) = 0: Ŵ_u = dt Γ_u u_e φ_u(s_u(0))
    k = kinematic_errors(M0, R0, p.kinematics)
    s_u = (k.x_error_m, k.y_error_m, k.heading_error_rad, math.cos(M0.psi_rad),
           math.sin(M0.psi_rad), *R0[2:], M0.u_mps, M0.v_mps, M0.r_radps, 0.0)
    phi_u = RbfNetwork(p.rbf).features(s_u, (*NN_BASE_SCALES, NN_SCALE_DELTA_RAD))
    np.testing.assert_allclose(c.w_u, DT * ad.gamma_u * u_e * phi_u, rtol=1e-9)
    # (20) with Ŵ_u = 0, z = 0: dû_e/dt = T/m + L_e cos ψ_e
    expected = u_e + DT * (first.traction_n / p.vehicle.mass_kg
                           + k.distance_error_m * math.cos(k.heading_error_rad))
    assert c.u_e_hat == pytest.approx(expected, rel=1e-12)


def test_sigma_schedule_integrable_for_et_acc_constant_for_et_dac():
    assert make_controller("et-acc").sigma_at(100.0) == pytest.approx(0.5 * math.exp(-2.0))
    assert make_controller("et-dac").sigma_at(100.0) == 0.5


def test_et_dac_has_no_prediction_error():
    c = make_controller("et-dac")
    for k in range(50):
        out = c.step(k * DT, M0, R0)
    assert out.internals["prediction_error_u"] == 0.0 and c.eps_hat_u == 0.0


@given(st.floats(0.0, 1e4), st.floats(-1e3, 1e3), st.floats(1e-3, 10.0))
def test_lemma_3_bound_of_the_smooth_terms(g, e, sigma):
    """|g e| ≤ g² e²/√(g² e² + σ²) + σ, i.e. e·smooth_abs_gain(g², e, σ) + σ ≥ |g e|."""
    assert e * smooth_abs_gain(g * g, e, sigma) + sigma >= abs(g * e) * (1 - 1e-12)
    assert abs(smooth_abs_gain(g * g, e, sigma)) <= g * (1 + 1e-12)


# ------------------------------------------------------------ bad input
@pytest.mark.parametrize("name", CONTROLLER_NAMES)
@pytest.mark.parametrize("field", range(6))
def test_non_finite_measurement_is_rejected_without_touching_state(name, field):
    clean, poisoned = make_controller(name), make_controller(name)
    clean.step(0.0, M0, R0)
    poisoned.step(0.0, M0, R0)
    bad = list(M0)
    bad[field] = math.nan if field % 2 else math.inf
    with pytest.raises(ValueError, match="non-finite"):
        poisoned.step(DT, Measurement(*bad), R0)
    assert poisoned.step(DT, M0, R0) == clean.step(DT, M0, R0)


@pytest.mark.parametrize("name", CONTROLLER_NAMES)
def test_non_finite_reference_or_time_is_rejected(name):
    c = make_controller(name)
    with pytest.raises(ValueError):
        c.step(0.0, M0, R0._replace(ax_mps2=math.nan))
    with pytest.raises(ValueError):
        c.step(math.nan, M0, R0)


@pytest.mark.parametrize("name", CONTROLLER_NAMES)
def test_reset_returns_to_the_initial_state(name):
    c = make_controller(name)
    for k in range(30):
        c.step(k * DT, M0, R0)
    c.reset()
    fresh = make_controller(name)
    assert c.step(0.0, M0, R0) == fresh.step(0.0, M0, R0)


# ------------------------------------------------------------ properties
coord = st.floats(-50.0, 50.0)
measurements = st.builds(Measurement, coord, coord, st.floats(-20.0, 20.0), st.floats(-5.0, 30.0),
                         st.floats(-3.0, 3.0), st.floats(-3.0, 3.0))
references = st.builds(Reference, coord, coord, st.floats(-20.0, 20.0), st.floats(-20.0, 20.0),
                       st.floats(-20.0, 20.0), st.floats(-20.0, 20.0))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(PAPER_LAWS), st.lists(st.tuples(measurements, references),
                                                   min_size=1, max_size=40))
def test_any_finite_input_sequence_gives_finite_bounded_commands(name, samples):
    """Projection (ε̂, β̂, ξ̂, θ̂_r ≤ max, ‖Ŵ‖ ≤ max) and the C_f+T floor bound every law."""
    c = make_controller(name)
    p = c.params
    veh = p.vehicle
    for k, (m, ref) in enumerate(samples):
        out = c.step(k * DT, m, ref)
        assert all(math.isfinite(v) for v in out.internals.values())
        u_e, r_e = out.internals["speed_error_mps"], out.internals["yaw_rate_error_radps"]
        if name == "rdc":
            w_u = p.k_u * abs(u_e) + p.rho_u
            w_r = p.k_r * abs(r_e) + p.rho_r
            floor, a_u, a_r = p.cf_plus_t_floor_frac, 0.0, 0.0
        else:
            ad = p.adaptive
            nn_max = ad.weight_norm_max * math.sqrt(p.rbf.neurons)  # ‖Ŵ‖‖φ‖, φ_j ≤ 1
            w_u = ad.k_u * abs(u_e) + ad.beta_u_max + nn_max
            w_r = ad.k_r * abs(r_e) + nn_max + ad.xi_r_max + p.triggers.b_r
            floor, a_u, a_r = ad.cf_plus_t_floor_frac, p.triggers.a_u, p.triggers.a_r
            if name == "et-acc-smooth":  # + the yaw-demand estimate, |θ̂_r| ≤ θ_max, /(1 + a_r)
                w_r += p.smooth.yaw_demand_max / (1 + a_r)
        assert abs(out.internals["traction_law_n"]) <= veh.mass_kg * (1 + a_u) * w_u * (1 + 1e-9)
        gain_max = veh.yaw_inertia_kgm2 * (1 + a_r) / (veh.cg_to_front_m * floor
                                                      * veh.cornering_front_npr)
        assert abs(out.internals["steering_law_rad"]) <= gain_max * w_r * (1 + 1e-9)


initial_states = st.tuples(st.floats(-5.0, 5.0), st.floats(-5.0, 5.0), st.floats(-math.pi, math.pi),
                           st.floats(0.0, 3.0), st.floats(-0.3, 0.3), st.floats(-0.3, 0.3))


class Saturated:
    """The law behind the CAN controller's saturation (hil.link.safety
    test-bus limits: |T| ≤ 20 kN, |δ| ≤ 1 rad); the law's own state keeps the
    unlimited values, as in the real controller."""

    def __init__(self, law):
        from hil.link.safety import CommandLimits
        self.law, self.limits = law, CommandLimits()

    def step(self, t_s, measurement, reference):
        out = self.law.step(t_s, measurement, reference)
        lim = self.limits
        return out._replace(
            traction_n=min(max(out.traction_n, lim.traction_min_n), lim.traction_max_n),
            steering_rad=min(max(out.steering_rad, -lim.steering_max_rad), lim.steering_max_rad))


@pytest.mark.slow
@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(PAPER_LAWS), initial_states)
def test_closed_loop_from_random_initial_conditions_stays_finite_and_bounded(name, x0):
    """Round trajectory, 10 s, from a compact set of initial states (any heading,
    so the target may start behind the car, outside Assumption 2).

    The bare law stays finite (no SimulationDiverged) but, with the target
    behind, (40) asks for |δ| of several rad, where model (5) (a small-angle
    tyre model) is meaningless; the stack never sends that: behind the CAN
    controller's saturation the states stay physically bounded."""
    scenario = Scenario("round-random", 10.0, x0, round_reference)
    bare = simulate(make_controller(name), scenario)  # raises SimulationDiverged on NaN
    assert np.all(np.isfinite(bare.state)) and np.all(np.isfinite(bare.traction_n))
    assert np.all(np.isfinite(bare.steering_rad))
    res = simulate(Saturated(make_controller(name)), scenario)
    assert np.all(np.isfinite(res.state)) and np.all(np.abs(res.state[:, 3:]) < 100.0)
    assert np.all(np.abs(res.state[:, :2]) < 500.0)
