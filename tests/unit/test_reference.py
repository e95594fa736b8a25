"""Scenarios: analytic references, the C² spline from CSV, bad files."""
from __future__ import annotations

import math

import numpy as np
import pytest

from controller_app.law.reference import (
    SMOOTH_TRANSITION_S,
    SUDDEN_STEP_TIME_S,
    NaturalCubicSpline,
    ScenarioError,
    csv_scenario,
    get_scenario,
    round_reference,
    sudden_reference,
    sudden_smooth_reference,
)


def numeric_derivatives(fn, t, h=1e-4):
    """Central differences of position and velocity of a reference fn."""
    a, b = fn(t - h), fn(t + h)
    return ((b.x_m - a.x_m) / (2 * h), (b.y_m - a.y_m) / (2 * h),
            (b.vx_mps - a.vx_mps) / (2 * h), (b.vy_mps - a.vy_mps) / (2 * h))


def assert_consistent_derivatives(fn, times, rel=1e-5, abs_=1e-6):
    for t in times:
        ref = fn(t)
        num = numeric_derivatives(fn, t)
        assert (ref.vx_mps, ref.vy_mps, ref.ax_mps2, ref.ay_mps2) \
            == pytest.approx(num, rel=rel, abs=abs_), t


def test_round_by_hand():
    w = 2 * math.pi / 50
    r0 = round_reference(0.0)
    assert (r0.x_m, r0.y_m) == pytest.approx((0.0, 5.0))  # 15 + 0 − 15, 15 − 10
    assert r0.vx_mps == pytest.approx(10 * w + 15.0)  # the target starts at 16.3 m/s
    r = round_reference(12.5)  # quarter period, e^(−12.5) ≈ 4e-6
    assert (r.x_m, r.y_m) == pytest.approx((25.0, 15.0), abs=1e-4)
    late = [round_reference(t) for t in np.linspace(20, 50, 7)]
    assert [math.hypot(p.x_m - 15, p.y_m - 15) for p in late] == pytest.approx([10.0] * 7, abs=1e-6)
    assert_consistent_derivatives(round_reference, np.linspace(0.5, 49.5, 11))


def test_sudden_is_the_printed_step_with_zero_derivatives():
    assert sudden_reference(49.99).y_m == 5.0
    assert sudden_reference(SUDDEN_STEP_TIME_S).y_m == 15.0
    for t in (0.0, 30.0, 50.0, 80.0):
        r = sudden_reference(t)
        assert r.x_m == pytest.approx(2 * t)
        assert (r.vx_mps, r.vy_mps, r.ax_mps2, r.ay_mps2) == (2.0, 0.0, 0.0, 0.0)


def test_sudden_smooth_is_c2():
    assert_consistent_derivatives(sudden_smooth_reference,
                                  np.linspace(SUDDEN_STEP_TIME_S + 0.1,
                                              SUDDEN_STEP_TIME_S + SMOOTH_TRANSITION_S - 0.1, 9))
    for edge in (SUDDEN_STEP_TIME_S, SUDDEN_STEP_TIME_S + SMOOTH_TRANSITION_S):
        before, after = sudden_smooth_reference(edge - 1e-7), sudden_smooth_reference(edge + 1e-7)
        assert after.y_m == pytest.approx(before.y_m, abs=1e-6)
        assert after.vy_mps == pytest.approx(before.vy_mps, abs=1e-5)
        assert after.ay_mps2 == pytest.approx(before.ay_mps2, abs=1e-4)
    assert sudden_smooth_reference(100.0).y_m == 15.0


def test_spline_interpolates_and_is_c2_with_natural_ends():
    t = np.array([0.0, 1.0, 2.5, 3.0, 5.0, 6.0])
    y = np.array([0.0, 2.0, -1.0, 0.5, 3.0, 1.0])
    s = NaturalCubicSpline(t, y)
    for ti, yi in zip(t[:-1], y[:-1]):
        assert s(ti)[0] == pytest.approx(yi, abs=1e-12)
    for knot in t[1:-1]:  # value, slope and curvature continuous across knots
        left, right = s(knot - 1e-9), s(knot + 1e-9)
        assert right == pytest.approx(left, abs=1e-6)
    assert s(1e-9)[2] == pytest.approx(0.0, abs=1e-6)
    assert s(6.0 - 1e-9)[2] == pytest.approx(0.0, abs=1e-6)
    h = 1e-5
    for ti in (0.4, 1.7, 2.8, 4.1, 5.5):
        assert s(ti)[1] == pytest.approx((s(ti + h)[0] - s(ti - h)[0]) / (2 * h), rel=1e-6)
        assert s(ti)[2] == pytest.approx((s(ti + h)[1] - s(ti - h)[1]) / (2 * h),
                                         rel=1e-5, abs=1e-6)


def test_spline_reproduces_a_line_exactly():
    t = np.array([0.0, 2.0, 3.0, 7.0])
    s = NaturalCubicSpline(t, 3.0 * t + 1.0)
    for ti in (0.5, 2.5, 6.0):
        assert s(ti) == pytest.approx((3.0 * ti + 1.0, 3.0, 0.0), abs=1e-12)


def test_csv_time_samples(tmp_path):
    path = tmp_path / "lane.csv"
    times = np.linspace(0.0, 20.0, 21)
    rows = "\n".join(f"{t},{2 * t},{3 * math.sin(t / 4)}" for t in times)
    path.write_text("# a comment\nt,x,y\n" + rows + "\n")
    sc = get_scenario(str(path))
    assert sc.name == "lane" and sc.duration_s == pytest.approx(20.0)
    assert sc.initial_state[:2] == (0.0, 0.0)
    assert sc.initial_state[2] == pytest.approx(math.atan2(0.75, 2.0), abs=0.05)
    r = sc.reference(10.0)
    assert (r.x_m, r.y_m) == pytest.approx((20.0, 3 * math.sin(2.5)), abs=1e-9)
    assert_consistent_derivatives(sc.reference, [1.3, 7.7, 15.2])
    end = sc.reference(25.0)  # after the last sample: hold the end point at rest
    assert (end.x_m, end.vx_mps, end.ay_mps2) == (40.0, 0.0, 0.0)


def test_csv_waypoints_are_timed_by_chord_length(tmp_path):
    path = tmp_path / "square.csv"
    path.write_text("x,y\n0,0\n10,0\n10,10\n0,10\n")
    sc = csv_scenario(path, waypoint_speed_mps=2.0)
    assert sc.duration_s == pytest.approx(15.0)  # 30 m at 2 m/s
    assert (sc.reference(5.0).x_m, sc.reference(5.0).y_m) == pytest.approx((10.0, 0.0), abs=1e-9)
    assert (sc.reference(10.0).x_m, sc.reference(10.0).y_m) == pytest.approx((10.0, 10.0), abs=1e-9)


@pytest.mark.parametrize("content,match", [
    ("", "empty"),
    ("a,b\n1,2\n3,4\n", "header"),
    ("t,x,y\n0,0,0\n", "at least 2"),
    ("t,x,y\n0,0,0\n1,abc,2\n", "non-numeric"),
    ("t,x,y\n0,0,0\n1,nan,2\n", "NaN"),
    ("t,x,y\n0,0,0\n1,1\n", "columns"),
    ("t,x,y\n0,0,0\n2,1,1\n1,2,2\n", "strictly increasing"),
    ("t,x,y\n-1,0,0\n2,1,1\n", "t >= 0"),
    ("x,y\n0,0\n0,0\n1,1\n", "coincide"),
])
def test_bad_csv_is_a_clear_error(tmp_path, content, match):
    path = tmp_path / "bad.csv"
    path.write_text(content)
    with pytest.raises(ScenarioError, match=match) as info:
        get_scenario(str(path))
    assert "bad.csv" in str(info.value)


def test_missing_file_and_unknown_name(tmp_path):
    with pytest.raises(ScenarioError, match="cannot read"):
        get_scenario(str(tmp_path / "nope.csv"))
    with pytest.raises(ScenarioError, match="unknown scenario"):
        get_scenario("circle")
    with pytest.raises(ScenarioError, match="speed"):
        csv_scenario(tmp_path / "x.csv", waypoint_speed_mps=0.0)


def test_paper_scenarios():
    for name, duration in (("round", 50.0), ("sudden", 100.0)):
        sc = get_scenario(name)
        assert sc.duration_s == duration
        assert sc.initial_state == pytest.approx((0.0, 0.0, math.radians(45.0), 0.0, 0.0, 0.0))


def test_lane_change_from_rest_to_15_mps_then_3_5_m_left():
    from controller_app.law.reference import LANE_CHANGE, smoothstep5

    sc = get_scenario("lane-change")
    lc = sc.reference
    assert sc.initial_state == (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # at rest, heading +x
    assert sc.duration_s == 46.0 and LANE_CHANGE.change_start_s == 30.0
    start = lc(0.0)
    assert tuple(start) == (2.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # the target 2 m ahead, at rest
    # at speed after T_a = 20 s: 150 m covered (V T_a / 2), then 15 m/s straight
    assert tuple(lc(20.0)) == pytest.approx((152.0, 0.0, 15.0, 0.0, 0.0, 0.0), abs=1e-12)
    assert tuple(lc(30.0)) == pytest.approx((302.0, 0.0, 15.0, 0.0, 0.0, 0.0), abs=1e-12)
    # the lane change: 3.5 m to the left over 6 s, straight in the new lane after it
    assert lc(33.0).y_m == pytest.approx(1.75, abs=1e-12)
    assert tuple(lc(36.0)) == pytest.approx((392.0, 3.5, 15.0, 0.0, 0.0, 0.0), abs=1e-12)
    assert lc(46.0).x_m == pytest.approx(542.0, abs=1e-12)
    # analytic derivatives are those of the positions, inside every phase
    assert_consistent_derivatives(lc, np.concatenate((np.linspace(0.5, 19.5, 7),
                                                      np.linspace(30.1, 35.9, 7))))
    # C²: position, velocity and acceleration continuous at every phase boundary
    for edge in (20.0, 30.0, 36.0):
        before, after = lc(edge - 1e-7), lc(edge + 1e-7)
        assert after == pytest.approx(before, abs=1e-5), edge
    # the envelope the docs state: peak acceleration 1.41 m/s², lateral 0.56 m/s²
    t = np.linspace(0.0, 46.0, 46001)
    refs = np.array([tuple(lc(tk)) for tk in t])
    assert refs[:, 4].max() == pytest.approx(15.0 / 20.0 * 1.875, rel=1e-6)
    assert np.abs(refs[:, 5]).max() == pytest.approx(3.5 / 36.0 * 10.0 / math.sqrt(3.0),
                                                     rel=1e-4)
    assert smoothstep5(-1.0) == (0.0, 0.0, 0.0) and smoothstep5(2.0) == (1.0, 0.0, 0.0)


def test_every_scenario_help_lists_the_registry(monkeypatch):
    """--scenario's help is made from SCENARIOS: a scenario added to it shows
    in every subcommand that takes one."""
    from controller_app.law import reference
    from hil.cli.app import build_parser

    monkeypatch.setitem(reference.SCENARIOS, "figure-eight-test",
                        reference.SCENARIOS["round-smooth"])
    for command in ("run", "sim", "plant", "controller", "gateway", "car"):
        parser = build_parser(only=command)
        sub = next(a for a in parser._actions if a.dest == "command").choices[command]
        text = next(a for a in sub._actions if a.dest == "scenario").help
        for name in (*reference.SCENARIOS, "FILE.csv"):
            assert name in text, (command, name)
