"""hil.vehicle.estimator: dead reckoning + bicycle observer against exact answers
and against the emulated car's ground truth (hil.vehicle.car_model) of the
car's own round (Tesla round-smooth, Ford round-r60, 50 s) driven by
et-acc-car, through each car's sensor quantisation (opendbc's packer and
signal tables).

Error model of the round test (dead reckoning from the true start pose, the
sensors sampled every dt = 10 ms at the state they describe):

* heading: ψ̂_k − ψ_k = D_k + R_k, with D_k the trapezoidal sum of the sensor
  errors e_r = r_meas − r (computable exactly from the truth) and R_k the
  trapezoid rule's own error on the true r, |R_k| <= dt²/12 · Σ|Δṙ| (the
  total variation of ṙ within the held-command intervals), doubled for the
  mean-value step;
* position: |V̂ − V| <= |(e_u, e_v)| + |e_ψ|·|(u, v)| for the velocity in the
  earth frame, so |p̂_k − p_k| <= Σ_trap(|(e_u, e_v)| + |e_ψ||(u, v)|)·dt plus
  the trapezoid error of the true velocity, dt²/6 · Σ|ΔV̇|;
* a priori (no truth needed): |e_r| <= one LSB of wheel-speed difference over
  the track (Tesla: 0.04 km/h / 1.58 m = 7.03e-3 rad/s), half an LSB of
  VehYaw_W_Actl (Ford: 1e-4 rad/s): |ψ̂ − ψ| <= |e_r|max · t + |R|.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("opendbc", reason="opendbc (the 'car' extra, Python >= 3.11, < 3.13) "
                    "is not installed")

from types import SimpleNamespace

from opendbc.can import CANPacker
from opendbc.car.vehicle_model import VehicleModel, dyn_ss_sol

from controller_app.law import make_controller, prepare_law
from controller_app.law.reference import get_scenario
from controller_app.law.types import Measurement
from hil.vehicle import car_model
from hil.vehicle.car_model import CarModelParams
from hil.vehicle.carport import open_car_params
from hil.vehicle.cars import get_profile
from hil.vehicle.dbcview import FrameView, saturate, signal_range
from hil.vehicle.envelope import law_knowledge
from hil.vehicle.estimator import EstimatorParams, PoseEstimator
from hil.vehicle.ford import unsaturated
from hil.vehicle.tesla import KPH_PER_MPS, wheel_speeds

DT = 0.01


def _params(car="TESLA_MODEL_3", **overrides):
    _, port = open_car_params(car)
    return EstimatorParams.from_port(port, **overrides), port


def test_straight_line_is_exact():
    params, _ = _params()
    est = PoseEstimator(params, (1.0, 2.0, 0.3))
    for k in range(1001):
        e = est.step(k * DT, 7.5, 0.0, None, 0.0)
    assert e.valid and e.source == "dead_reckoning" and e.pose_age_s is None
    assert e.v_mps == 0.0 and e.psi_rad == 0.3
    assert e.x_m == pytest.approx(1.0 + 75.0 * math.cos(0.3), abs=1e-11)
    assert e.y_m == pytest.approx(2.0 + 75.0 * math.sin(0.3), abs=1e-11)


def test_heading_integrates_the_measured_yaw_rate_exactly():
    params, _ = _params()
    est = PoseEstimator(params, (0.0, 0.0, -1.0))
    for k in range(501):
        e = est.step(k * DT, 3.0, 0.2, None, 0.0)
    assert e.psi_rad == pytest.approx(-1.0 + 0.2 * 5.0, abs=1e-12)
    assert e.r_radps == 0.2


@pytest.mark.parametrize("speed", ["fast", "slow"])
@pytest.mark.parametrize("lateral", [False, True])
def test_observer_converges_to_opendbcs_steady_state(lateral, speed):
    """Constant u and δ, measurements consistent with opendbc's steady state:
    v̂ -> its v_ss, at speed and at walking pace (no tyre speed floor)."""
    params, _port = _params("FORD_ESCAPE_MK4")
    cp, _ = open_car_params("FORD_ESCAPE_MK4")
    vm = VehicleModel(cp)
    est = PoseEstimator(params)
    u, delta = (12.0, 0.02) if speed == "fast" else (0.8, 0.3)
    v_ss, r_ss = (float(x) for x in dyn_ss_sol(delta * cp.steerRatio, u, 0.0, vm).ravel())
    for k in range(2001):
        e = est.step(k * DT, u, r_ss, u * r_ss if lateral else None, delta)
    assert e.v_mps == pytest.approx(v_ss, abs=1e-6)


def test_yaw_bias_drift_is_the_documented_figure():
    """0.1°/s of yaw-rate bias, 60 s straight at 10 m/s: 0.1047 rad of
    heading and u·b·t²/2 = 31.4 m of lateral error (docs/vehicle.md)."""
    params, _ = _params()
    est = PoseEstimator(params)
    bias = math.radians(0.1)
    for k in range(6001):
        e = est.step(k * DT, 10.0, bias, None, 0.0)
    assert e.psi_rad == pytest.approx(bias * 60.0, rel=1e-12)
    assert e.psi_rad == pytest.approx(0.10472, abs=1e-5)
    assert e.y_m == pytest.approx(10.0 * bias * 60.0 ** 2 / 2.0, rel=2e-3)


def test_external_pose_replaces_dead_reckoning_and_bad_values_are_refused():
    params, _ = _params()
    est = PoseEstimator(params)
    for k in range(100):
        est.step(k * DT, 5.0, 0.1, None, 0.0)
    est.set_external_pose(0.99, 10.0, -4.0, 2.0)
    e = est.estimate()
    assert (e.x_m, e.y_m, e.psi_rad, e.source) == (10.0, -4.0, 2.0, "external")
    assert e.pose_age_s == pytest.approx(0.0)
    before = est.estimate()
    with pytest.raises(ValueError, match="finite"):
        est.set_external_pose(1.0, float("nan"), 0.0)
    assert est.estimate() == before
    est.set_external_pose(1.0, 11.0, -4.0)  # position only: ψ kept
    assert est.estimate().psi_rad == 2.0


def test_non_finite_sensor_makes_the_estimate_invalid_without_moving_it():
    params, _ = _params()
    est = PoseEstimator(params)
    est.step(0.0, 5.0, 0.0, None, 0.0)
    good = est.step(0.01, 5.0, 0.0, None, 0.0)
    bad = est.step(0.02, float("nan"), 0.0, None, 0.0)
    assert good.valid and not bad.valid
    assert (bad.x_m, bad.y_m, bad.psi_rad) == (good.x_m, good.y_m, good.psi_rad)
    with pytest.raises(ValueError):
        EstimatorParams.from_port(open_car_params("TESLA_MODEL_3")[1],
                                  lateral_accel_min_speed_mps=0.0)


# ------------------------------------------------------- each car's round
#: each car's scenario (the Ford's curvature range needs R >= 50 m)
OWN_SCENARIO = {"TESLA_MODEL_3": "round-smooth", "FORD_ESCAPE_MK4": "round-r60"}
RUN_S = 50.0


def _round_truth(car):
    """The car's own round (50 s), driven by et-acc-car on the car's motion model
    (what the car emulator integrates), fed the truth, no port."""
    _, port = open_car_params(car)
    c = car_model.coefficients(CarModelParams.from_port(port))
    scenario = get_scenario(OWN_SCENARIO[car])
    law = prepare_law(make_controller("et-acc-car", **law_knowledge("et-acc-car", car)),
                      scenario.reference, RUN_S, scenario.initial_state)
    state = tuple(scenario.initial_state)
    log = {"t": [], "x": [], "T": [], "d": []}
    breakaway = c.fg / c.inv_m  # as the emulator: standing until T > f m g
    standing = True
    for k in range(round(RUN_S / DT)):
        t = k * DT
        out = law.step(t, Measurement(*state), scenario.reference(t))
        for key, value in zip(log, (t, state, out.traction_n, out.steering_rad)):
            log[key].append(value)
        standing = standing and out.traction_n <= breakaway
        if not standing:
            state = car_model.advance(state, out.traction_n, out.steering_rad, 0.001, 10, c)
            assert state[3] > 0.0  # these rounds never stop the car
    result = SimpleNamespace(t_s=np.array(log["t"]), state=np.array(log["x"]),
                             traction_n=np.array(log["T"]), steering_rad=np.array(log["d"]))
    return result, c, port


def _tesla_sensors(result, vp, port):
    profile = get_profile("TESLA_MODEL_3")
    packer = CANPacker(profile.dbc)
    wheels = FrameView.of(profile.dbc, "ESP_wheelSpeeds")
    epas = FrameView.of(profile.dbc, "EPAS3S_sysStatus")
    track = profile.track_width_m
    out = []
    clipped = 0
    for state, delta in zip(result.state, result.steering_rad):
        _, _, _, u, v, r = state
        speeds = wheel_speeds(u, v, r, delta, track, port.center_to_front_m)
        clipped += (u - 0.5 * track * r < 0) or (u + 0.5 * track * r < 0)
        _, data, _ = packer.make_can_msg("ESP_wheelSpeeds", 0, {
            f"ESP_wheelSpeed{k}": s * KPH_PER_MPS
            for k, s in zip(("FrL", "FrR", "ReL", "ReR"), speeds)})
        w = wheels.decode(data)
        rl, rr = w["ESP_wheelSpeedReL"] / KPH_PER_MPS, w["ESP_wheelSpeedReR"] / KPH_PER_MPS
        wheel_deg = max(-819.0, min(819.0, math.degrees(delta) * port.steer_ratio))
        _, data, _ = packer.make_can_msg("EPAS3S_sysStatus", 0, {"EPAS3S_internalSAS": -wheel_deg})
        delta_meas = math.radians(-epas.value(data, "EPAS3S_internalSAS")) / port.steer_ratio
        out.append((0.5 * (rl + rr), (rr - rl) / track, None, delta_meas))
    lsb = wheels.lsb("ESP_wheelSpeedReL") / KPH_PER_MPS
    return out, lsb / track, clipped


def _ford_sensors(result, vp, port):
    dbc = get_profile("FORD_ESCAPE_MK4").dbc
    packer = CANPacker(dbc)
    views = {n: FrameView.of(dbc, n) for n in ("Yaw_Data_FD1", "Accel_Data_FD1",
                                                "BrakeSysFeatures", "SteeringPinion_Data")}
    out = []
    for state, traction, delta in zip(result.state, result.traction_n, result.steering_rad):
        _, _, _, u, _v, r = state
        d = car_model.derivative(tuple(state), traction, delta, vp)
        ay = d[4] + u * r
        values = {}
        for name, signal, value in (("Yaw_Data_FD1", "VehYaw_W_Actl", -r),
                                    ("Accel_Data_FD1", "VehLat2_A_Actl", -ay),
                                    ("BrakeSysFeatures", "Veh_V_ActlBrk", max(u, 0.0) * 3.6),
                                    ("SteeringPinion_Data", "StePinComp_An_Est",
                                     math.degrees(delta) * port.steer_ratio)):
            _, data, _ = packer.make_can_msg(name, 0, saturate(dbc, name, {signal: value}))
            values[signal] = views[name].value(data, signal)
        yaw = unsaturated(values["VehYaw_W_Actl"], signal_range(
            views["Yaw_Data_FD1"].signal("VehYaw_W_Actl")), 0.0002)
        lateral = unsaturated(values["VehLat2_A_Actl"], signal_range(
            views["Accel_Data_FD1"].signal("VehLat2_A_Actl")), 0.01)
        out.append((values["Veh_V_ActlBrk"] / 3.6, None if yaw is None else -yaw,
                    None if lateral is None else -lateral,
                    math.radians(values["StePinComp_An_Est"]) / port.steer_ratio))
    return out, 0.5 * views["Yaw_Data_FD1"].lsb("VehYaw_W_Actl"), 0


def _trapezoid_cumsum(values, dt):
    values = np.asarray(values, dtype=float)
    return np.concatenate(([0.0], np.cumsum(0.5 * dt * (values[1:] + values[:-1]))))


@pytest.mark.parametrize("car", ["TESLA_MODEL_3", "FORD_ESCAPE_MK4"])
def test_own_round_errors_within_the_error_model(car):
    result, vp, port = _round_truth(car)
    sensors, yaw_error_max, clipped = (_tesla_sensors if car == "TESLA_MODEL_3"
                                       else _ford_sensors)(result, vp, port)
    truth = result.state
    est = PoseEstimator(EstimatorParams.from_port(port), tuple(truth[0, :3]))
    estimates = np.array([tuple(est.step(t, *s, traction_n=T))[1:7]
                          for t, s, T in zip(result.t_s, sensors, result.traction_n)])
    t = result.t_s
    # heading: predicted by the sensors' own errors + the trapezoid remainder
    assert all(s[1] is not None for s in sensors)  # the round never saturates a yaw-rate signal
    e_r = np.array([s[1] for s in sensors]) - truth[:, 5]
    predicted = _trapezoid_cumsum(e_r, DT)
    r_dot_start = np.array([car_model.derivative(tuple(s), T, d, vp)[5] for s, T, d in
                            zip(truth[:-1], result.traction_n[:-1], result.steering_rad[:-1])])
    r_dot_end = np.array([car_model.derivative(tuple(s), T, d, vp)[5] for s, T, d in
                          zip(truth[1:], result.traction_n[:-1], result.steering_rad[:-1])])
    remainder = np.concatenate(([0.0], np.cumsum(
        2.0 * DT ** 2 / 12.0 * np.abs(r_dot_end - r_dot_start))))
    heading_error = estimates[:, 2] - truth[:, 2]
    # + 1e-8 rad: the truth's ψ is the car model's midpoint rule per 1 ms around its
    # exact lateral step; where the car starts from rest (u from 0 within one
    # sample) that differs from the 10 ms trapezoid by up to 2·10⁻⁹ rad
    assert np.all(np.abs(heading_error - predicted) <= remainder + 1e-8)
    # a priori: the sensor's resolution alone (no wheel speed clipped at 0)
    if clipped == 0:
        assert np.all(np.abs(heading_error) <= yaw_error_max * t + remainder + 1e-8)
    # position: velocity error bound integrated + the trapezoid remainder of V
    e_uv = np.hypot(estimates[:, 3] - truth[:, 3], estimates[:, 4] - truth[:, 4])
    speed = np.hypot(truth[:, 3], truth[:, 4])
    vel_bound = _trapezoid_cumsum(e_uv + np.abs(heading_error) * speed, DT)
    commands = list(zip(result.traction_n[:-1], result.steering_rad[:-1]))
    v_dot_start = np.array([_earth_accel(s, T, d, vp) for s, (T, d) in zip(truth[:-1], commands)])
    v_dot_end = np.array([_earth_accel(s, T, d, vp) for s, (T, d) in zip(truth[1:], commands)])
    vel_remainder = np.concatenate(([0.0], np.cumsum(
        2.0 * DT ** 2 / 12.0 * np.hypot(*(v_dot_end - v_dot_start).T))))
    position_error = np.hypot(estimates[:, 0] - truth[:, 0], estimates[:, 1] - truth[:, 1])
    assert np.all(position_error <= vel_bound + vel_remainder + 1e-8)


def _earth_accel(state, traction, steering, vp):
    """d/dt of (ẋ, ẏ) = R(ψ)(u, v): R(ψ)(u̇ − v r, v̇ + u r)."""
    _, _, psi, u, v, r = state
    d = car_model.derivative(tuple(state), traction, steering, vp)
    ax, ay = d[3] - v * r, d[4] + u * r
    return (ax * math.cos(psi) - ay * math.sin(psi), ax * math.sin(psi) + ay * math.cos(psi))
