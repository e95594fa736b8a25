"""ET-ACC-smooth: what is transmitted and when, what the actuator holds
between frames, the yaw-demand estimate, the σ floor, the factory."""
from __future__ import annotations

import math

import numpy as np
import pytest

from controller_app.law import CONTROLLER_NAMES, EtAccSmoothController, make_controller, make_params
from controller_app.law.et_acc import EtAccController
from controller_app.law.reference import get_scenario
from controller_app.law.triggers import TriggerState, step_limited_trigger_step, trigger_step
from controller_app.law.types import Measurement, Reference
from hil.simulation.simulator import simulate

M0 = Measurement(1.0, 2.0, 0.6, 1.5, 0.05, 0.1)
R0 = Reference(2.0, 3.0, 1.0, 0.5, 0.1, -0.05)
DT = 0.01
A, B, STEP = 0.1, 0.003, 0.008


# --------------------------------------------- the transmission rule, exactly
def test_first_sample_transmits_the_law_itself():
    state, sent = step_limited_trigger_step(TriggerState(0.0, False), 0.7, A, B, STEP)
    assert sent and state == TriggerState(0.7, True)  # no step limit on the first frame


def test_no_frame_inside_the_band_and_the_held_value_stays():
    held = 0.05
    band = A * abs(held) + B
    state = TriggerState(held, True)
    for law in (held, held + band * (1 - 1e-9), held - band * (1 - 1e-9)):
        new, sent = step_limited_trigger_step(state, law, A, B, STEP)
        assert not sent and new is state


def test_a_frame_at_the_band_edge_moves_the_held_value_to_the_law_or_by_one_step():
    held = 0.05
    band = A * abs(held) + B
    # within one step: the frame carries the law's value exactly
    new, sent = step_limited_trigger_step(TriggerState(held, True), held + band, A, B, STEP)
    assert sent and new.held == held + band
    # farther: the frame carries held ± step, exactly
    new, sent = step_limited_trigger_step(TriggerState(held, True), held + 0.5, A, B, STEP)
    assert sent and new.held == held + STEP
    new, sent = step_limited_trigger_step(TriggerState(held, True), held - 0.5, A, B, STEP)
    assert sent and new.held == held - STEP


def test_without_a_step_limit_it_is_the_trigger_48():
    rng = np.random.default_rng(3)
    ours, theirs = TriggerState(0.0, False), TriggerState(0.0, False)
    for law in rng.normal(0.0, 0.05, size=500):
        ours, sent_ours = step_limited_trigger_step(ours, float(law), A, B, math.inf)
        theirs, sent_theirs = trigger_step(theirs, float(law), A, B)
        assert (ours, sent_ours) == (theirs, sent_theirs)


def test_non_finite_law_value_is_an_error():
    with pytest.raises(ValueError):
        step_limited_trigger_step(TriggerState(0.0, True), math.inf, A, B, STEP)


# ------------------------------------------------------------------ factory
def test_factory_defaults_and_rejections():
    c = make_controller("et-acc-smooth")
    assert isinstance(c, EtAccSmoothController) and isinstance(c, EtAccController)
    assert "et-acc-smooth" in CONTROLLER_NAMES
    p = c.params
    assert p.composite and p.trigger_mode == "event"
    assert (p.triggers.a_r, p.triggers.b_r) == (0.0, 0.003)
    assert p.triggers.a_u == 0.5 and p.triggers.b_u == 0.05  # the speed trigger (16) unchanged
    assert p.kinematics.pursuit_origin_back_m == 0.8 and p.kinematics.distance_sat_m == 2.0
    assert p.adaptive == make_params("et-acc").adaptive  # ET-ACC's adaptive and NN parts
    assert p.rbf == make_params("et-acc").rbf and p.sigma == make_params("et-acc").sigma
    assert make_params("et-acc-smooth", yaw_demand_rate=3.0).smooth.yaw_demand_rate == 3.0
    for overrides in ({"composite": False}, {"no_such": 1.0}, {"steer_step_max_rad": 0.0},
                      {"yaw_demand_rate": -1.0}, {"law_sigma_floor": math.nan},
                      {"trigger_mode": "sometimes"}):
        with pytest.raises(ValueError):
            make_controller("et-acc-smooth", **overrides)


def test_sigma_floor_of_the_heading_law_only():
    c = make_controller("et-acc-smooth")
    floor = c.params.smooth.law_sigma_floor
    assert c._heading_law_sigma(0.01) == floor and c._heading_law_sigma(0.4) == 0.4
    assert make_controller("et-acc")._heading_law_sigma(0.01) == 0.01


# ------------------------------------------------ the controller, sample by sample
def test_yaw_demand_estimate_is_one_euler_step_of_integral_action():
    """θ̂_k = θ̂_(k−1) + dt·γ_θ·r_e(t_(k−1)) (projected), trim = −I_z θ̂/(a(C_f + T))."""
    c = make_controller("et-acc-smooth")
    p = c.params
    outs = [c.step(k * DT, M0, R0) for k in range(3)]
    theta = 0.0
    for k in (1, 2):
        theta += DT * p.smooth.yaw_demand_rate * outs[k - 1].internals["yaw_rate_error_radps"]
        assert outs[k].internals["yaw_demand_hat"] == pytest.approx(theta, rel=1e-12)
        cf_t = max(p.vehicle.cornering_front_npr + outs[k].traction_n,
                   p.adaptive.cf_plus_t_floor_frac * p.vehicle.cornering_front_npr)
        trim = -p.vehicle.yaw_inertia_kgm2 * theta / (p.vehicle.cg_to_front_m * cf_t)
        assert outs[k].internals["steer_trim_rad"] == pytest.approx(trim, rel=1e-9)
        assert outs[k].internals["steering_law_rad"] == (
            outs[k].internals["steer_adaptive_law_rad"] + outs[k].internals["steer_trim_rad"])


def test_yaw_demand_estimate_is_projected():
    c = make_controller("et-acc-smooth", yaw_demand_max=0.01, yaw_demand_rate=1000.0)
    for k in range(20):
        out = c.step(k * DT, M0, R0)
        assert abs(out.internals["yaw_demand_hat"]) <= 0.01
    assert abs(out.internals["yaw_demand_hat"]) == 0.01


def _closed_loop(scenario="round", duration=20.0, **overrides):
    c = make_controller("et-acc-smooth", **overrides)
    return c, simulate(c, get_scenario(scenario), duration_s=duration)


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["event", "periodic"])
def test_closed_loop_transmits_exactly_by_the_rule_and_the_actuator_holds(mode):
    """In a real run: a frame goes out exactly when |ω − held| ≥ a_s|held| + b_s
    (every sample in periodic mode); it carries ω, or held ± Δ from
    step_limit_from_s on; between frames the applied δ is the held value."""
    c, res = _closed_loop(trigger_mode=mode)
    p = c.params
    law = res.internals["steering_law_rad"]
    held, step, t0 = res.steering_rad, p.smooth.steer_step_max_rad, p.smooth.step_limit_from_s
    a, b = (p.triggers.a_r, p.triggers.b_r) if mode == "event" else (0.0, 0.0)
    assert res.steering_sent[0] and held[0] == law[0]
    for k in range(1, res.t_s.size):
        error = law[k] - held[k - 1]
        due = abs(error) >= a * abs(held[k - 1]) + b
        assert bool(res.steering_sent[k]) == due, k
        if not due:
            assert held[k] == held[k - 1]  # zero-order hold between frames
        elif res.t_s[k] < t0 or abs(error) <= step:
            assert held[k] == law[k]
        else:
            assert held[k] == held[k - 1] + math.copysign(step, error)
    steps = np.abs(np.diff(held))[res.t_s[1:] >= t0]
    assert steps.max() <= step + 1e-15  # (held ± Δ) − held rounds within a few ulp
    if mode == "periodic":
        assert res.steering_sent.all()


@pytest.mark.slow
def test_closed_loop_falls_quiet_on_the_circle():
    """After the start the command is sent rarely and moves in small steps
    (the semantics behind delta_chatter_rad / delta_max_step_rad; the targets'
    figures over 7 runs are in docs/controller.md)."""
    _, res = _closed_loop(duration=50.0)
    m = res.metrics()
    late = res.t_s >= 20.0
    assert np.count_nonzero(res.steering_sent[late]) < 0.05 * np.count_nonzero(late)
    assert m["delta_max_step_rad"] <= make_params("et-acc-smooth").smooth.steer_step_max_rad + 1e-15


def test_non_finite_input_leaves_the_variant_untouched():
    c, fresh = make_controller("et-acc-smooth"), make_controller("et-acc-smooth")
    for k in range(5):
        c.step(k * DT, M0, R0)
        fresh.step(k * DT, M0, R0)
    with pytest.raises(ValueError):
        c.step(5 * DT, M0._replace(r_radps=math.nan), R0)
    assert c.step(5 * DT, M0, R0) == fresh.step(5 * DT, M0, R0)
