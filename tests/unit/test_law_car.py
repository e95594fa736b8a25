"""The car-grade laws (issue 22): ET-ACC-car and Stanley, their envelope, the
path-frame errors and the reference governor, against exact answers.

* the envelope is the port's: its limit functions equal opendbc's own limit
  arithmetic (``get_max_angle_delta_vm``, ``get_max_angle_vm``, the Ford rate
  table) at every speed;
* the path-frame errors are exact on a circle and continuous where the car
  passes the reference point (the paper's ψ_d flips by π there);
* the governor keeps the path and only re-times it, within its limits, and
  is the scenario itself where that is feasible;
* the laws never ask for more than the envelope, move a held command by at
  most what the car follows per frame, transmit in the car's units, and hold
  every adaptive estimate while its command is saturated (anti-windup).
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from controller_app.law import ENVELOPE_CONTROLLERS, make_controller, make_params, prepare_law
from controller_app.law.envelope import (
    ActuatorEnvelope,
    curvature_gain,
    steer_limit,
    steer_rate_limit,
)
from controller_app.law.et_acc_car import car_law_constants
from controller_app.law.governor import ROW_COLUMNS, ReferenceGovernor
from controller_app.law.pathframe import PathPoint, path_errors, path_point
from controller_app.law.reference import Scenario, get_scenario
from controller_app.law.types import Measurement, Reference

DT = 0.01
opendbc = pytest.importorskip("opendbc", reason="opendbc (the 'car' extra) is not installed")

from hil.vehicle.carport import open_car_params  # noqa: E402
from hil.vehicle.envelope import car_envelope, law_knowledge, paper_knowledge  # noqa: E402

CARS = ("TESLA_MODEL_3", "FORD_ESCAPE_MK4")
SPEEDS = (0.0, 0.5, 1.0, 1.26, 3.0, 5.0, 7.54, 10.0, 15.0, 25.0, 30.0)


# ------------------------------------------------------------------ envelope
def test_the_tesla_envelope_is_the_ports_limit_arithmetic():
    from opendbc.car.lateral import get_max_angle_delta_vm, get_max_angle_vm
    from opendbc.car.tesla.values import CarControllerParams as P
    from opendbc.car.vehicle_model import VehicleModel

    cp, port = open_car_params("TESLA_MODEL_3")
    env = car_envelope("TESLA_MODEL_3")
    vm = VehicleModel(cp)  # the port limits through the Model Y's; <0.3 % apart (opendbc)
    ratio = port.steer_ratio
    assert (env.accel_min_mps2, env.accel_max_mps2) == (P.ACCEL_MIN, P.ACCEL_MAX)
    assert (env.jerk_up_max_mps3, env.jerk_down_max_mps3) == (4.9, 4.9)
    assert env.steer_max_rad == pytest.approx(math.radians(360.0) / ratio, rel=1e-15)
    assert env.accel_resolution_mps2 == pytest.approx(0.04)
    assert env.steer_resolution_rad == pytest.approx(math.radians(0.1) / ratio)
    assert not env.curvature_steered and env.steer_frame_s == 0.02
    for u in SPEEDS:
        ue = max(u, 1.0)  # apply_steer_angle_limits_vm's floor
        per_frame_deg = min(get_max_angle_delta_vm(ue, vm, P), P.ANGLE_LIMITS.MAX_ANGLE_RATE)
        assert steer_rate_limit(env, u) * env.steer_frame_s == pytest.approx(
            math.radians(per_frame_deg) / ratio, rel=1e-9), u
        assert steer_limit(env, u) == pytest.approx(
            min(math.radians(get_max_angle_vm(ue, vm, P)), math.radians(360.0)) / ratio,
            rel=1e-9), u


def test_the_ford_envelope_is_the_ports_limit_arithmetic():
    from opendbc.car.ford.values import CarControllerParams as P

    _, port = open_car_params("FORD_ESCAPE_MK4")
    env = car_envelope("FORD_ESCAPE_MK4")
    L = port.wheelbase_m
    assert env.curvature_steered and env.steer_frame_s == 0.05
    assert env.steer_max_rad == pytest.approx(math.atan(0.02 * L))
    assert env.jerk_down_max_mps3 == 3.5 and env.jerk_up_max_mps3 == math.inf
    assert env.curvature_error_max_per_m == P.CURVATURE_ERROR
    for u in SPEEDS:
        step = float(np.interp(u, *P.ANGLE_LIMITS.ANGLE_RATE_LIMIT_UP))  # 1/m per frame
        assert steer_rate_limit(env, u) * env.steer_frame_s == pytest.approx(step * L, rel=1e-12)
        # the PSCM's 2 m/s² as a curvature, κ = tan(δ)/L
        kappa = min(0.02, 2.0 / max(u, 1.0) ** 2)
        assert math.tan(steer_limit(env, u)) / L == pytest.approx(kappa, rel=1e-12)


@pytest.mark.parametrize("car", CARS)
def test_steady_steering_is_opendbcs_vehicle_model(car):
    from opendbc.car.vehicle_model import VehicleModel

    cp, _ = open_car_params(car)
    vm = VehicleModel(cp)
    env = car_envelope(car)
    for u in SPEEDS[1:]:
        assert curvature_gain(env, u) * cp.steerRatio == pytest.approx(
            vm.get_steer_from_curvature(1.0, u, 0.0), rel=1e-12)


def test_what_each_law_is_told_of_the_car():
    _, port = open_car_params("FORD_ESCAPE_MK4")
    assert law_knowledge("et-acc", "FORD_ESCAPE_MK4") == paper_knowledge(port)
    known = law_knowledge("et-acc-car", "FORD_ESCAPE_MK4")
    law = make_controller("et-acc-car", **known)
    assert law.params.envelope == car_envelope("FORD_ESCAPE_MK4")
    assert make_controller("stanley", **law_knowledge("stanley", "TESLA_MODEL_3")
                           ).params.envelope == car_envelope("TESLA_MODEL_3")


def test_the_default_envelope_is_the_links_dbc():
    from hil.common.codec import Codec
    from hil.runner.setup import dbc_envelope

    default = ActuatorEnvelope()
    for name, value in dbc_envelope(Codec(), default.mass_kg).items():
        assert getattr(default, name) == pytest.approx(value, rel=1e-12), name


def test_triggers_are_in_the_cars_units():
    env = car_envelope("TESLA_MODEL_3")
    c = car_law_constants(make_params("et-acc-car", **law_knowledge("et-acc-car",
                                                                    "TESLA_MODEL_3")))
    tr = make_params("et-acc-car").triggers
    assert c.accel_thr == max(tr.accel_threshold_lsb * 0.04,
                              tr.accel_threshold_range * (2.0 + 3.48))
    assert c.steer_thr == max(tr.steer_threshold_lsb * env.steer_resolution_rad,
                              tr.steer_threshold_range * 2.0 * env.steer_max_rad)
    assert c.accel_gap == pytest.approx(env.accel_frame_s + DT, abs=1e-8)
    assert c.steer_gap == pytest.approx(env.steer_frame_s + DT, abs=1e-8)


def test_bad_envelopes_are_refused():
    for bad in ({"steer_max_rad": 0.0}, {"accel_min_mps2": 0.5}, {"mass_kg": math.nan},
                {"curvature_steered": 1.0}, {"steer_rate_speed_low_mps": 30.0}):
        with pytest.raises(ValueError):
            ActuatorEnvelope(**bad)
    with pytest.raises(ValueError):
        make_controller("stanley", trigger_mode="event")
    with pytest.raises(ValueError):
        make_controller("et-acc-car", envelope_margin=1.5)


# ---------------------------------------------------------------- path frame
@pytest.mark.parametrize("radius", [10.0, -60.0])
def test_path_errors_are_exact_on_a_circle(radius):
    """Circle of radius |R| about (0, R) through the origin (R < 0: turning right)."""
    k = 1.0 / radius
    phi0 = 0.3
    px, py = radius * math.sin(phi0), radius - radius * math.cos(phi0)
    point = PathPoint(px, py, phi0, k, 1.0, 0.0)
    for dphi in (-0.5, -0.01, 0.0, 0.02, 0.7):
        for offset in (-1.5, -0.02, 0.0, 0.3):  # left of the path +
            rho = abs(radius) - math.copysign(1.0, radius) * offset
            phi = phi0 + dphi
            x, y = (math.copysign(rho, radius) * math.sin(phi),
                    radius - math.copysign(rho, radius) * math.cos(phi))
            e = path_errors(x, y, phi + 0.05, point)
            assert e.cross_m == pytest.approx(offset, abs=1e-12)
            assert e.along_m == pytest.approx(radius * dphi, abs=1e-12)
            assert e.heading_rad == pytest.approx(0.05, abs=1e-12)


def test_passing_the_reference_point_changes_nothing():
    """The car drives through the point on the path: e_s crosses 0, e_ψ stays
    0 (the paper's ψ_d = atan2(y_e, x_e) jumps by π there)."""
    point = path_point(Reference(5.0, 0.0, 2.0, 0.0, 0.0, 0.0), 0.0, 0.0)
    along, heading = [], []
    for x in np.linspace(4.9, 5.1, 41):
        e = path_errors(float(x), 0.0, 0.0, point)
        along.append(e.along_m)
        heading.append(e.heading_rad)
    assert np.allclose(along, np.linspace(-0.1, 0.1, 41), atol=1e-15)
    assert np.all(np.array(heading) == 0.0)
    paper = np.arctan2(0.0 - 0.0, 5.0 - np.linspace(4.9, 5.1, 41))
    assert np.ptp(paper) == pytest.approx(math.pi)


def test_a_reference_at_rest_takes_its_tangent_from_its_acceleration():
    starting = path_point(Reference(0.0, 0.0, 0.0, 0.0, 0.0, 0.42), 1.0, 0.1)
    assert starting.heading_rad == pytest.approx(math.pi / 2) and starting.curvature_per_m == 0.1
    parked = path_point(Reference(0.0, 0.0, 0.0, 0.0, 0.0, 0.0), 1.0, 0.1)
    assert parked.heading_rad == 1.0


# ------------------------------------------------------------------ governor
def _governor(car, scenario):
    s = get_scenario(scenario)
    return ReferenceGovernor(s.reference, s.duration_s, car_envelope(car), 0.0,
                             s.initial_state[2]), s


@pytest.mark.parametrize("car,scenario", [("TESLA_MODEL_3", "round"),
                                          ("TESLA_MODEL_3", "round-smooth"),
                                          ("FORD_ESCAPE_MK4", "round-r60")])
def test_the_governor_keeps_the_path_and_stays_within_its_limits(car, scenario):
    gov, s = _governor(car, scenario)
    rows = np.array(gov.rows())
    col = {n: rows[:, i] for i, n in enumerate(ROW_COLUMNS)}
    lim = gov.limits
    # the path: every governed point is the scenario's at the time it has reached
    for i in range(0, rows.shape[0], 97):
        ref = s.reference(col["tau_s"][i])
        assert (col["x_m"][i], col["y_m"][i]) == (ref.x_m, ref.y_m)
    assert np.all(np.diff(col["tau_s"]) >= 0.0)  # never backwards
    # where it is not the scenario itself, within its limits; its speed loop follows a
    # falling cap with a lag (0.06 m/s on round's entry): 0.1 m/s is 5 % of lateral
    # acceleration at 4 m/s, inside the 20 % the governor leaves of the envelope
    free = col["locked"] == 0.0
    v, a = col["speed_mps"], col["accel_mps2"]
    assert np.all(v >= 0.0) and np.all(v[free] <= col["speed_cap_mps"][free] + 0.1)
    assert np.all(a[free] <= lim.accel_max_mps2 + 1e-12)
    assert np.all(a[free] >= -lim.brake_max_mps2 - 1e-12)
    jerk = np.abs(np.diff(a)) / 0.01
    both_free = free[1:] & free[:-1]
    assert np.all(jerk[both_free] <= lim.jerk_max_mps3 * (1 + 1e-9))
    # and it ends on the scenario's timing
    assert col["locked"][-1] == 1.0 and col["tau_s"][-1] == col["t_s"][-1]


def test_a_feasible_scenario_is_the_governed_reference_itself():
    """A straight drive at the car's speed: locked from t = 0, equal to the scenario."""
    scen = Scenario("cruise", 5.0, (0.0, 0.0, 0.0, 3.0, 0.0, 0.0),
                    lambda t: Reference(3.0 * t, 0.0, 3.0, 0.0, 0.0, 0.0))
    gov = ReferenceGovernor(scen.reference, scen.duration_s, car_envelope("TESLA_MODEL_3"), 3.0)
    for k in range(501):
        t = k * DT
        got, want = gov.reference(t), scen.reference(t)
        assert gov.state_at(t)[4]
        assert got.x_m == want.x_m and got.y_m == want.y_m
        assert got.vx_mps == pytest.approx(want.vx_mps, abs=1e-12)


def test_the_paper_round_is_retimed_from_a_standing_car():
    gov, s = _governor("TESLA_MODEL_3", "round")
    assert s.reference(0.0).vx_mps > 16.0  # what the scenario asks at t = 0
    tau, _, v, _a, locked = gov.state_at(0.0)
    assert (tau, v, locked) == (0.0, 0.0, False)
    t_lock = next(r[0] for r in gov.rows() if r[-1] == 1.0)
    assert 5.0 < t_lock < 20.0


def test_the_run_folder_keeps_the_retimed_reference(tmp_path):
    from controller_app.law.governor import PLAN_COLUMNS
    from hil.common.runfolder import RETIMED_REFERENCE, load_reference_table, load_samples
    from hil.runner.setup import GOVERNOR_PLAN, write_law_outputs

    s = get_scenario("round")
    law = prepare_law(make_controller("et-acc-car"), s.reference, 5.0, s.initial_state)
    write_law_outputs(law, tmp_path)
    table = load_reference_table(tmp_path / RETIMED_REFERENCE)  # as finalize reads it
    plan = load_samples(tmp_path, GOVERNOR_PLAN)
    assert tuple(plan) == PLAN_COLUMNS and table["t_s"].size == plan["t_s"].size == 501
    rows = np.array(law.reference_rows())
    assert np.array_equal(table["x_m"], rows[:, ROW_COLUMNS.index("x_m")])
    assert np.array_equal(plan["tau_s"], rows[:, ROW_COLUMNS.index("tau_s")])
    assert write_law_outputs(make_controller("et-acc"), tmp_path / "none") is None


# ------------------------------------------------------------------ the laws
coord = st.floats(-50.0, 50.0)
measurements = st.builds(Measurement, coord, coord, st.floats(-20.0, 20.0), st.floats(-5.0, 30.0),
                         st.floats(-3.0, 3.0), st.floats(-3.0, 3.0))
references = st.builds(Reference, coord, coord, st.floats(-20.0, 20.0), st.floats(-20.0, 20.0),
                       st.floats(-20.0, 20.0), st.floats(-20.0, 20.0))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(ENVELOPE_CONTROLLERS), st.sampled_from(CARS),
       st.lists(st.tuples(measurements, references), min_size=2, max_size=60))
def test_a_car_law_never_asks_for_more_than_the_envelope(name, car, samples):
    """Any finite inputs: finite commands within the range (× margin), and a held
    command moves by at most rate × frame per transmission, transmissions at
    least a frame (+ the gateway's sample) apart (event) or rate × sample per
    sample (periodic)."""
    law = make_controller(name, **law_knowledge(name, car))
    env, margin = law.params.envelope, law.params.envelope_margin
    c = law.constants if name == "et-acc-car" else law.constants.base
    held_t = held_d = 0.0
    last_d = -math.inf
    for k, (m, ref) in enumerate(samples):
        t = k * DT
        out = law.step(t, m, ref)
        assert math.isfinite(out.traction_n) and math.isfinite(out.steering_rad)
        a = out.traction_n / env.mass_kg
        assert margin * env.accel_min_mps2 - 1e-12 <= a <= margin * env.accel_max_mps2 + 1e-12
        assert abs(out.steering_rad) <= margin * env.steer_max_rad + 1e-12
        u = max(m.u_mps, 0.0)
        rate = margin * steer_rate_limit(env, u)
        frame = env.steer_frame_s if name == "et-acc-car" else DT
        assert abs(out.steering_rad - held_d) <= rate * frame + 1e-12
        if name == "et-acc-car" and out.steering_sent and k > 0:
            assert t - last_d >= env.steer_frame_s + DT - 1e-6 or (held_d == 0.0 and last_d < 0)
        if out.traction_sent:
            step = a - held_t
            assert step <= c.accel_step_up + 1e-12 and -step <= c.accel_step_down + 1e-12
        if out.steering_sent:
            last_d = t
        held_t, held_d = a, out.steering_rad
        if name == "stanley":
            assert out.traction_sent and out.steering_sent


def test_the_first_command_is_step_limited_and_stanley_sends_every_sample():
    law = make_controller("et-acc-car", **law_knowledge("et-acc-car", "FORD_ESCAPE_MK4"))
    m = Measurement(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    ref = Reference(0.0, 5.0, 0.0, 0.0, 0.0, 0.0)  # 5 m to the left
    out = law.step(0.0, m, ref)
    env = law.params.envelope
    assert out.steering_sent and 0.0 < out.steering_rad <= (
        law.params.envelope_margin * steer_rate_limit(env, 0.0) * env.steer_frame_s + 1e-15)
    second = law.step(DT, m, ref)  # within a frame of the first: nothing
    assert not second.steering_sent and second.steering_rad == out.steering_rad
    sends = [k for k in range(2, 40) if law.step(k * DT, m, ref).steering_sent]
    assert sends == [6, 12, 18, 24, 30, 36]  # every 60 ms (the 50 ms frame + a sample)
    stanley = make_controller("stanley", **law_knowledge("stanley", "FORD_ESCAPE_MK4"))
    outs = [stanley.step(k * DT, m, ref) for k in range(10)]
    assert all(o.traction_sent and o.steering_sent for o in outs)
    steps = np.diff([0.0] + [o.steering_rad for o in outs])
    assert np.all(np.abs(steps) <= law.params.envelope_margin * steer_rate_limit(env, 0.0) * DT
                  * (1 + 1e-12))


def test_the_steering_gain_ignores_the_yaw_rates_rounding():
    """ĝ's dead zone (the dead-zone modification): a prediction error r − ĝ p
    within half the LSB of the measured yaw rate (the Tesla's: 0.04 km/h of rear
    wheel speed difference over its 1.58 m track) moves ĝ not at all; beyond it
    ĝ moves by the normalised gradient of the excess only."""
    from controller_app.law import et_acc_car as car

    c = car_law_constants(make_params("et-acc-car", **law_knowledge("et-acc-car",
                                                                    "TESLA_MODEL_3")))
    lsb = 0.04 / 3.6 / 1.58
    assert car_envelope("TESLA_MODEL_3").yaw_rate_resolution_radps == pytest.approx(lsb,
                                                                                    rel=1e-12)
    assert c.gain_dead == pytest.approx(0.5 * lsb, rel=1e-12)
    u, held, t = 1.25, 0.29, 20.0
    pred = u * held / (c.wheelbase * (1.0 - c.slip_factor * u * u))  # ĝ = 1

    def gain_after(r: float) -> float:
        state = [0.0] * car.STATE_SIZE
        state[car.S_STARTED], state[car.S_T_PREV], state[car.S_GAIN] = 1.0, t - DT, 1.0
        state[car.S_D_HELD], state[car.S_D_SENT], state[car.S_A_SENT] = held, 1.0, 1.0
        state[car.S_RES] = c.res0
        diag = [0.0] * car.DIAG_SIZE
        car.car_law_core(state, diag, list(c), t, 0.0, 0.0, 0.0, u, 0.0, r,
                         0.0, 0.0, 0.0, 0.1, u, 0.0)
        return state[car.S_GAIN]

    for share in (-0.999, -0.5, 0.0, 0.5, 0.999):
        assert gain_after(pred + share * c.gain_dead) == 1.0
    excess = 0.01
    step = c.g_gain * pred * excess * DT / (pred * pred + c.gain_p0 * c.gain_p0)
    assert gain_after(pred + c.gain_dead + excess) - 1.0 == pytest.approx(step, rel=1e-9)
    assert gain_after(pred - c.gain_dead - excess) - 1.0 == pytest.approx(-step, rel=1e-9)


def test_adaptation_is_held_while_its_command_is_saturated():
    """A car that does not move whatever it is asked: the along-track error
    saturates the acceleration, the cross-track error the steering; neither
    adaptive estimate winds up."""
    law = make_controller("et-acc-car", **law_knowledge("et-acc-car", "TESLA_MODEL_3"))
    ref_of = get_scenario("round-smooth").reference
    m = Measurement(-30.0, -8.0, 0.0, 1.0, 0.0, 0.0)  # far behind and outside, rolling
    prior = law.params.adaptation.resistance_prior_mps2
    for k in range(500):
        out = law.step(k * DT, m, ref_of(10.0))
    i = out.internals
    assert i["accel_unsaturated_mps2"] > law.params.envelope.accel_max_mps2
    assert abs(i["steering_unsaturated_rad"]) > i["steering_limit_rad"]
    assert i["accel_adaptation_held"] == 1.0 and i["steer_adaptation_held"] == 1.0
    assert i["resistance_hat_mps2"] == prior and i["curvature_bias_hat_per_m"] == 0.0


def test_the_law_tracks_what_it_is_given_without_a_governor_and_resets():
    law = make_controller("et-acc-car")
    s = get_scenario("round-smooth")
    outs = [law.step(k * DT, Measurement(*s.initial_state), s.reference(k * DT))
            for k in range(20)]
    law.reset()
    again = [law.step(k * DT, Measurement(*s.initial_state), s.reference(k * DT))
             for k in range(20)]
    assert outs == again
    assert law.governor is None and law.reference_rows() is None
    prepare_law(law, s.reference, s.duration_s, s.initial_state)
    assert law.governor is not None
    law.record_internals = False
    assert law.step(0.0, Measurement(*s.initial_state), s.reference(0.0)).internals == {}


@pytest.mark.parametrize("name", ENVELOPE_CONTROLLERS)
def test_non_finite_input_is_refused_before_any_state_changes(name):
    law = make_controller(name)
    m = Measurement(0.0, 0.0, 0.0, 1.0, 0.0, 0.0)
    ref = Reference(1.0, 0.0, 1.0, 0.0, 0.0, 0.0)
    law.step(0.0, m, ref)
    before = list(law.state)
    with pytest.raises(ValueError, match="non-finite"):
        law.step(DT, m._replace(v_mps=math.nan), ref)
    with pytest.raises(ValueError, match="non-finite"):
        law.step(DT, m, ref._replace(ax_mps2=math.inf))
    assert law.state == before


@pytest.mark.parametrize("car", CARS)
def test_the_controller_process_is_told_the_car_on_its_command_line(car):
    """``hil run --car`` as processes passes the envelope as ``--param NAME=repr(value)``
    (hil.runner.processes): parsed and set up as ``hil controller`` does (no --car:
    the link's DBC envelope under the given values), it is the car's."""
    from hil.runner.cli import parse_overrides
    from hil.runner.options import RunOptions
    from hil.runner.setup import prepare

    items = [f"{k}={v!r}" for k, v in law_knowledge("et-acc-car", car).items()]
    setup = prepare(RunOptions(scenario="round-smooth", controller="et-acc-car",
                               controller_overrides=parse_overrides(items)))
    assert setup.make_law().params.envelope == car_envelope(car)
