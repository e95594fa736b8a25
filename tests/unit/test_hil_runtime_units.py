"""Unit tests of the HIL runtime's pure parts: clocks, bus configuration,
command limiter, plausibility, heartbeat supervision, rate-limited logs."""
from __future__ import annotations

import argparse
import logging
import math
import time

import pytest

from hil.common.bus import (
    BusConfigError,
    add_bus_arguments,
    create_bus,
    is_test_bus,
    resolve_bus_config,
)
from hil.common.clock import MonotonicClock, SimulatedClock
from hil.common.codec import Codec
from hil.common.looptiming import SendTimer, histogram, percentiles
from hil.common.ratelimit import RateLimitedLog
from hil.link.safety import (
    ArmingRefused,
    CommandLimiter,
    CommandLimits,
    Plausibility,
    StateSample,
    check_arming,
    implausibility,
)
from hil.link.supervision import HeartbeatSupervisor
from plant_emulator.safety import SafeStateParams, safe_steering_rad, safe_traction_n
from tests.linkids import STATE_PERIOD_S, lsb


# ------------------------------------------------------------------ clocks
def test_simulated_clock_moves_only_when_told() -> None:
    clock = SimulatedClock()
    assert clock.now() == 0.0
    clock.sleep_until(0.25)
    assert clock.now() == 0.25
    clock.sleep_until(0.1)  # in the past: returns at once, no jump back
    assert clock.now() == 0.25
    assert clock.advance(0.5) == 0.75
    with pytest.raises(ValueError):
        clock.set(0.5)


def test_monotonic_clock_deadlines_are_absolute_and_scaled() -> None:
    clock = MonotonicClock(time_scale=0.5)
    start = clock.now()
    clock.sleep_until(start + 0.01)  # 10 ms simulated = 20 ms wall
    assert clock.now() >= start + 0.01
    assert clock.wall_seconds(0.01) == pytest.approx(0.02)
    deadline = clock.now() - 1.0
    before = time.monotonic()
    clock.sleep_until(deadline)  # past deadline: no sleep
    assert time.monotonic() - before < 0.005


@pytest.mark.parametrize("scale", [0.0, -1.0, 1.5, float("nan")])
def test_monotonic_clock_rejects_bad_time_scale(scale: float) -> None:
    with pytest.raises(ValueError, match="time_scale"):
        MonotonicClock(time_scale=scale)


# --------------------------------------------------------------------- bus
def _args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_bus_arguments(parser)
    return parser.parse_args(argv)


@pytest.fixture
def no_can_env(monkeypatch, tmp_path):
    for name in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.chdir(tmp_path)  # no can.conf here
    monkeypatch.setenv("HOME", str(tmp_path))
    import can
    monkeypatch.setattr(can, "rc", {})


def test_bus_from_options(no_can_env) -> None:
    config = resolve_bus_config(_args(["-i", "virtual", "-c", "x1"]))
    assert (config["interface"], config["channel"]) == ("virtual", "x1")
    bus = create_bus(_args(["-i", "virtual", "-c", "x1"]))
    try:
        assert type(bus).__name__ == "VirtualBus"
    finally:
        bus.shutdown()


def test_bus_from_environment(no_can_env, monkeypatch) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "socketcan")
    monkeypatch.setenv("CAN_CHANNEL", "vcan7")
    monkeypatch.setenv("CAN_BITRATE", "250000")
    config = resolve_bus_config(_args([]))
    assert (config["interface"], config["channel"], config["bitrate"]) == \
        ("socketcan", "vcan7", 250000)
    # options win over the environment
    assert resolve_bus_config(_args(["-c", "vcan0"]))["channel"] == "vcan0"


@pytest.mark.parametrize("name,value,message", [
    ("CAN_INTERFACE", "socketcann", 'Unknown interface type "socketcann" (from --interface, '
                                    "CAN_INTERFACE or can.conf)"),
    ("CAN_BITRATE", "abc", "bitrate 'abc' (from --bitrate, CAN_BITRATE or can.conf) is not"),
    ("CAN_BITRATE", "-5", "bitrate -5 (from"),
    ("CAN_CONFIG", "{bad", "CAN_CONFIG (JSON bus options in the environment) does not parse"),
])
def test_bad_bus_environment_is_an_error_not_a_fallback(no_can_env, monkeypatch, name, value,
                                                        message) -> None:
    monkeypatch.setenv(name, value)
    with pytest.raises(BusConfigError) as info:
        resolve_bus_config(_args([]), default_interface="virtual")
    assert message in str(info.value)


def test_bus_from_can_conf(no_can_env, tmp_path) -> None:
    (tmp_path / "can.conf").write_text("[default]\ninterface = virtual\nchannel = fromconf\n")
    config = resolve_bus_config(_args([]))
    assert (config["interface"], config["channel"]) == ("virtual", "fromconf")


def test_missing_config_is_a_clear_error_unless_a_default_is_given(no_can_env) -> None:
    with pytest.raises(BusConfigError, match="--interface"):
        resolve_bus_config(_args([]))
    assert resolve_bus_config(_args([]), default_interface="virtual")["interface"] == "virtual"


def test_unknown_interface_and_refused_interfaces(no_can_env, monkeypatch) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "no_such_interface")
    with pytest.raises(BusConfigError, match='Unknown interface type "no_such_interface"'):
        resolve_bus_config(_args([]))
    monkeypatch.delenv("CAN_INTERFACE")
    with pytest.raises(BusConfigError, match="refused"):
        resolve_bus_config(_args(["-i", "udp_multicast"]))
    with pytest.raises(BusConfigError, match="--channel"):
        resolve_bus_config(_args(["-i", "socketcan"]))


def test_socketcan_without_kernel_support_is_a_clear_error(no_can_env) -> None:
    try:
        bus = create_bus(_args(["-i", "socketcan", "-c", "vcan_does_not_exist"]))
    except BusConfigError as exc:
        assert "cannot open CAN bus" in str(exc)
    else:  # pragma: no cover - a host with that interface
        bus.shutdown()
        pytest.skip("the host has this socketcan interface")


def test_is_test_bus_and_arming_rule() -> None:
    assert is_test_bus("virtual", "anything")
    assert is_test_bus("socketcan", "vcan0") and is_test_bus("socketcan", "vcan12")
    assert not is_test_bus("socketcan", "can0")
    assert not is_test_bus("pcan", "PCAN_USBBUS1")
    assert not is_test_bus(None, None)
    check_arming("socketcan", "vcan0", arm=False)
    check_arming("socketcan", "can0", arm=True)
    with pytest.raises(ArmingRefused):
        check_arming("socketcan", "can0", arm=False)


# ----------------------------------------------------------------- limits
def test_limiter_saturates_then_rate_limits_against_the_last_sent_value() -> None:
    limits = CommandLimits(-1000.0, 2000.0, 10000.0, 0.5, 1.0)
    limiter = CommandLimiter(limits)
    # first value: from 0 N with one sample period allowed: 10 kN/s * 0.01 s = 100 N
    assert limiter.limit("traction", 5000.0, 0.0, 0.01) == pytest.approx(100.0)
    assert limiter.saturated["traction"] == 1 and limiter.rate_limited["traction"] == 1
    limiter.commit("traction", 100.0, 0.0)
    # 1 s later (event-triggered: silent in between) the full range is allowed
    assert limiter.limit("traction", 1500.0, 1.0, 0.01) == 1500.0
    limiter.commit("traction", 1500.0, 1.0)
    assert limiter.limit("traction", -5000.0, 1.01, 0.01) == pytest.approx(1400.0)
    # steering saturates symmetric
    assert limiter.limit("steering", -0.9, 5.0, 0.01) == pytest.approx(-0.01)
    limiter.commit("steering", -0.01, 5.0)
    assert limiter.limit("steering", 0.3, 5.01, 0.01) == pytest.approx(0.0)
    assert limiter.limit("steering", 0.9, 7.0, 0.01) == pytest.approx(0.5)  # saturated


def test_limits_validation_and_dbc_narrowing() -> None:
    with pytest.raises(ValueError):
        CommandLimits(traction_min_n=10.0, traction_max_n=0.0)
    with pytest.raises(ValueError):
        CommandLimits(steering_rate_radps=float("nan"))
    narrowed = CommandLimits(-1e9, 1e9, 1.0, 5.0, 1.0).within((-20000.0, 20000.0), (-1.0, 1.0))
    assert (narrowed.traction_min_n, narrowed.traction_max_n, narrowed.steering_max_rad) == \
        (-20000.0, 20000.0, 1.0)
    vehicle = CommandLimits.vehicle()
    assert vehicle.traction_max_n < CommandLimits().traction_max_n


# ------------------------------------------------------------ plausibility
def _sample(**kw) -> StateSample:
    base = {"x_m": 1.0, "y_m": 2.0, "psi_rad": 0.5, "u_mps": 10.0, "v_mps": 0.1, "r_radps": 0.2}
    base.update(kw)
    return StateSample(**base)


def _next(previous: StateSample, dt: float = 0.01, **kw) -> StateSample:
    """The sample one period later with every velocity held: position and
    heading exactly what the trapezoid rule integrates (a consistent sample)."""
    c, s = math.cos(previous.psi_rad), math.sin(previous.psi_rad)
    vx = previous.u_mps * c - previous.v_mps * s
    vy = previous.u_mps * s + previous.v_mps * c
    psi = previous.psi_rad + dt * previous.r_radps
    c1, s1 = math.cos(psi), math.sin(psi)
    vx1 = previous.u_mps * c1 - previous.v_mps * s1
    vy1 = previous.u_mps * s1 + previous.v_mps * c1
    sample = StateSample(previous.x_m + dt * (vx + vx1) / 2, previous.y_m + dt * (vy + vy1) / 2,
                         psi, previous.u_mps, previous.v_mps, previous.r_radps)
    return sample._replace(**kw)


def test_plausibility_tolerances_come_from_the_error_model() -> None:
    rules = Plausibility()
    dt = rules.sample_period_s
    lsb_x, lsb_u = lsb("PlantPose", "PosX"), lsb("PlantMotion", "LongVelocity")
    lsb_psi, lsb_r = lsb("PlantMotion", "Heading"), lsb("PlantMotion", "YawRate")
    assert dt == STATE_PERIOD_S
    # J·Δt²/8 + jerk·Δt³/12 + LSB_x + Δt·(LSB_u + v_max·LSB_ψ/2)
    assert rules.position_tolerance_m == pytest.approx(
        400.0 * dt ** 2 / 8 + 12500.0 * dt ** 3 / 12 + lsb_x + dt * (lsb_u + 45.0 * lsb_psi / 2))
    assert rules.heading_tolerance_rad == pytest.approx(
        130.0 * dt ** 2 / 8 + 7800.0 * dt ** 3 / 12 + lsb_psi + dt * lsb_r)
    with pytest.raises(ValueError):
        Plausibility(max_accel_mps2=0.0)


def test_plausibility_rules() -> None:
    rules = Plausibility()
    a = _sample()
    tol = rules.position_tolerance_m
    assert implausibility(None, a, rules) is None
    assert implausibility(a, _next(a), rules) is None
    assert implausibility(a, _next(a)._replace(x_m=_next(a).x_m + 0.99 * tol), rules) is None
    assert implausibility(a, _next(a)._replace(x_m=_next(a).x_m + 1.01 * tol), rules) \
        == "position_jump"
    psi_tol = rules.heading_tolerance_rad
    assert implausibility(a, _next(a)._replace(psi_rad=_next(a).psi_rad + 1.01 * psi_tol),
                          rules) == "heading_jump"
    assert implausibility(a, _next(a, x_m=float("nan")), rules) == "nan_state"
    assert implausibility(a, _next(a, u_mps=60.0), rules) == "speed_out_of_range"
    assert implausibility(a, _next(a, u_mps=15.0), rules) == "speed_jump"  # > 400 m/s² · Δt
    assert implausibility(a, _next(a, r_radps=3.0), rules) == "yaw_rate_jump"  # > 250 · Δt
    # a velocity that does not integrate to the position step
    assert implausibility(a, _next(a, u_mps=11.5), rules) == "position_jump"


def test_plausibility_skips_what_a_saturated_sensor_cannot_know() -> None:
    rules = Plausibility()
    a = _sample(u_mps=Codec().limits("PlantMotion", "u_mps")[0])  # the DBC LongVelocity floor
    moved = _next(a)._replace(x_m=_next(a).x_m - 0.01)  # the true u was below -5 m/s
    assert implausibility(a, moved, rules) == "position_jump"
    assert implausibility(a, moved, rules, saturated=frozenset({"u_mps"})) is None
    far = moved._replace(x_m=a.x_m + 1.0)  # beyond √2·45 m/s for 10 ms
    assert implausibility(a, far, rules, saturated=frozenset({"u_mps"})) == "position_jump"


# -------------------------------------------------------------- supervisor
def test_supervisor_states() -> None:
    sup = HeartbeatSupervisor(0.0, 0.1, 3)
    sup.check_timeouts(0.3)
    assert sup.state == "waiting"  # exactly at the timeout: not yet
    sup.on_heartbeat(0.31, "idle", False)
    assert sup.check_timeouts(0.31) == "safe"
    assert (sup.state, sup.fault) == ("safe", "never_armed")
    assert sup.on_heartbeat(0.4, "running", True) == "arming"  # idle came before: arming edge
    assert sup.safe_outputs and not sup.commands_applied  # still the safe outputs
    assert sup.on_command(0.41, "traction") is None  # one fresh command is not enough
    assert sup.on_command(0.42, "traction") is None
    assert sup.on_command(0.43, "steering") == "active"
    assert sup.commands_applied and not sup.safe_outputs
    sup.on_heartbeat(0.5, "running", True)
    sup.check_timeouts(0.8)
    assert sup.state == "active"
    sup.check_timeouts(0.8001)
    assert (sup.state, sup.fault) == ("safe", "heartbeat_lost")
    sup.on_heartbeat(0.9, "running", True)
    assert sup.state == "safe"  # no silent resume
    assert sup.on_command(0.95, "traction") is None and not sup.accepts_commands
    sup.on_heartbeat(1.0, "idle", False)
    assert sup.state == "safe"
    assert sup.on_heartbeat(1.1, "running", True) == "arming"
    sup.on_command(1.11, "steering")
    sup.on_command(1.12, "traction")
    assert sup.state == "active"
    assert sup.on_heartbeat(1.2, "fault", False) == "safe"
    assert (sup.state, sup.fault) == ("safe", "controller_fault")
    with pytest.raises(ValueError):
        HeartbeatSupervisor(0.0, 0.0)
    with pytest.raises(ValueError, match="unknown command"):
        sup.on_command(1.3, "throttle")


def test_supervisor_first_arming_from_waiting() -> None:
    sup = HeartbeatSupervisor(0.0, 0.1, 3)
    assert sup.on_heartbeat(0.05, "running", True) == "arming"
    assert not sup.safe_outputs and not sup.commands_applied  # nothing applied yet
    assert sup.on_heartbeat(0.06, "idle", False) == "waiting"  # the controller went back
    assert sup.on_heartbeat(0.07, "running", True) == "arming"
    assert sup.on_command(0.07, "steering") is None
    assert sup.on_command(0.07, "traction") == "active"


def test_supervisor_arming_without_commands_times_out() -> None:
    sup = HeartbeatSupervisor(0.0, 0.1, 3)
    sup.on_heartbeat(0.05, "running", True)
    sup.on_command(0.06, "traction")  # steering never arrives
    sup.on_heartbeat(0.15, "running", True)
    sup.on_heartbeat(0.25, "running", True)
    assert sup.check_timeouts(0.35) is None  # exactly the timeout after arming: not yet
    assert sup.check_timeouts(0.3501) == "safe"
    assert (sup.state, sup.fault) == ("safe", "no_command")


def test_supervisor_arming_after_safe_keeps_safe_outputs_until_fresh() -> None:
    sup = HeartbeatSupervisor(0.0, 0.1, 3)
    sup.on_heartbeat(0.0, "running", True)
    sup.on_command(0.0, "traction")
    sup.on_command(0.0, "steering")
    sup.on_heartbeat(0.1, "stopping", True)
    assert (sup.state, sup.fault) == ("safe", "controller_stopping")
    sup.on_heartbeat(0.2, "idle", False)
    sup.on_heartbeat(0.3, "running", True)
    assert sup.state == "arming" and sup.safe_outputs and sup.safe_state
    assert sup.on_heartbeat(0.31, "idle", False) == "safe"  # back out of the handshake
    assert sup.fault == "controller_stopping"


def test_safe_traction_never_positive_then_bounded_braking() -> None:
    params = SafeStateParams(brake_force_n=3000.0, brake_rate_nps=6000.0)
    # propulsion removed at once: from +20 kN the first safe step is already braking
    assert safe_traction_n(20000.0, 5.0, 0.001, params) == -6.0
    assert safe_traction_n(1000.0, 5.0, 0.001, params) == -6.0
    assert safe_traction_n(-6.0, 5.0, 0.001, params) == -12.0
    assert safe_traction_n(-2999.0, 5.0, 0.001, params) == -3000.0
    # a harder braking than the bound relaxes to it at the same rate
    assert safe_traction_n(-8000.0, 5.0, 0.001, params) == -7994.0
    assert safe_traction_n(-3000.0, 0.0, 0.001, params) == 0.0  # stopped
    assert safe_traction_n(20000.0, 0.0, 0.001, params) == 0.0
    with pytest.raises(ValueError):
        SafeStateParams(brake_force_n=math.inf)
    with pytest.raises(ValueError, match="steering_rule"):
        SafeStateParams(steering_rule="straighten")


def test_safe_steering_rules() -> None:
    hold = SafeStateParams()
    assert safe_steering_rad(0.3, 0.001, hold) == 0.3
    ret = SafeStateParams(steering_rule="return", steering_return_rate_radps=100.0)
    assert safe_steering_rad(0.3, 0.001, ret) == pytest.approx(0.2, abs=1e-15)
    assert safe_steering_rad(-0.3, 0.001, ret) == pytest.approx(-0.2, abs=1e-15)
    assert safe_steering_rad(0.05, 0.001, ret) == 0.0  # never overshoots past 0


# ------------------------------------------------------------------- misc
def test_rate_limited_log(caplog) -> None:
    log = RateLimitedLog(logging.getLogger("t.rl"), interval_s=1.0)
    with caplog.at_level(logging.WARNING):
        assert log.warning("k", 0.0, "x %d", 1)
        assert not log.warning("k", 0.5, "x %d", 2)
        assert not log.warning("k", 0.9, "x %d", 3)
        assert log.warning("other", 0.9, "y")
        assert log.warning("k", 1.0, "x %d", 4)
    messages = [r.getMessage() for r in caplog.records]
    assert messages == ["x 1", "y", "x 4 (2 similar lines suppressed)"]


def test_send_timer_counts_overruns_and_stalls() -> None:
    timer = SendTimer(0.010, capacity=10, counters=False)
    # cycle 1: on time; 2: 3 ms late; 3: 12 ms late, its frame and the next one
    # (overdue) sent in the same cycle
    for lateness, errors in ((0.0, [0.0001]), (0.003, [0.003]), (0.012, [0.012, 0.002])):
        timer.woke(lateness)
        for error in errors:
            timer.sent(error)
        timer.cycle_done()
    report = timer.report()
    assert report["wakeups"] == 3 and report["frames"] == report["cycles"] == 4
    assert report["overruns"] == 1  # later than one period (10 ms)
    assert report["stalls"] == {">2ms": 2, ">10ms": 1}  # per cycle, by its worst frame
    assert sum(report["stall_causes"].values()) == 2
    assert report["max_lateness_ms"] == pytest.approx(12.0)
    assert report["send_error_ms"]["max"] == pytest.approx(12.0)
    assert sum(report["send_error_histogram"]["counts"]) == 4
    assert percentiles([])["count"] == 0
    # every value lands in a bin, also outside the edges
    assert sum(histogram([0.0, 1e-7, 0.5, 100.0])["counts"]) == 4


def test_reservoir_is_exact_until_full_then_bounded() -> None:
    from hil.common.looptiming import Reservoir

    small = Reservoir(capacity=100)
    for k in range(100):
        small.add(k * 1e-3)
    assert small.percentiles() == percentiles([k * 1e-3 for k in range(100)])
    big = Reservoir(capacity=100, seed=1)
    for k in range(10_000):
        big.add(k * 1e-3)
    report = big.percentiles()
    assert report["count"] == 10_000 and report["max"] == pytest.approx(9999.0)
    assert big._values.size == 100  # the buffer never grows
    assert 3000 < report["p50"] < 7000  # a uniform sample of 0..10 s
