"""The path frame (along-track, cross-track, heading against the path's
tangent), its indices, the re-timed reference and the divergence verdict, on
hand-made geometry whose answers are known in closed form."""
from __future__ import annotations

import math

import numpy as np
import pytest

from controller_app.law.reference import SmoothRoundReference
from hil.simulation.metrics import (
    DIVERGENCE_BOUND_M,
    DIVERGENCE_HOLD_S,
    PATH_METRIC_KEYS,
    RETIMED_KEYS,
    divergence_message,
    divergence_verdict,
    path_curvature,
    path_frame_errors,
    path_metrics,
    path_tangent,
    reference_samples,
    retimed_indices,
    tracking_errors,
    tracking_indices,
    wrap_angle,
)

T = np.arange(5000) * 0.01  # 50 s at 0.01 s
CIRCLE = SmoothRoundReference(10.0, 50.0, 2.0, 3.0)  # round-smooth: R = 10 m, centre (0, 10)


def straight(t, speed=2.0, y=1.0):
    """x_d = speed·t along y = const, heading +x."""
    n = np.size(t)
    return (speed * np.asarray(t), np.full(n, y), np.full(n, speed), np.zeros(n),
            np.zeros(n), np.zeros(n))


def test_straight_path_errors_are_the_offsets():
    x_d, y_d, vx, vy, ax, ay = straight(T)
    along, cross, heading = path_frame_errors(x_d - 3.0, y_d + 0.5, np.full(T.size, 0.1),
                                              x_d, y_d, vx, vy, ax, ay)
    assert np.allclose(along, -3.0, rtol=0, atol=1e-12)  # 3 m behind
    assert np.allclose(cross, 0.5, rtol=0, atol=1e-12)  # left of the path
    assert np.allclose(heading, 0.1, rtol=0, atol=1e-12)


def _on_circle(t, lag_rad, radius_offset_m=0.0):
    """A vehicle on the circle of CIRCLE (R + offset), lag_rad behind the
    reference point, heading along the circle."""
    ref = np.array([tuple(CIRCLE(tk)) for tk in t])
    angle = np.arctan2(ref[:, 1] - 10.0, ref[:, 0]) - lag_rad
    r = 10.0 + radius_offset_m
    return ref, r * np.cos(angle), 10.0 + r * np.sin(angle), angle + math.pi / 2


@pytest.mark.parametrize("lag_deg", [0.0, 10.0, 45.0, 120.0])
def test_on_a_circle_the_cross_track_is_the_distance_to_it_whatever_the_lag(lag_deg):
    """The tangent line alone would say R(1 − cos φ) (0.2 m for round-smooth's
    2 m lead); the osculating circle gives the distance to the path."""
    t = T[T >= 0.5]  # the target moves (its curvature is defined)
    lag = math.radians(lag_deg)
    ref, x, y, psi = _on_circle(t, lag)
    along, cross, heading = path_frame_errors(x, y, psi, *ref.T)
    assert np.max(np.abs(cross)) < 1e-9
    assert np.allclose(along, -10.0 * lag, rtol=0, atol=1e-9)  # the arc behind
    assert np.max(np.abs(heading)) < 1e-9  # along the tangent where the car is
    # outside the left turn by 0.3 m: 0.3 m right of the path
    ref, x, y, psi = _on_circle(t, lag, radius_offset_m=0.3)
    along, cross, heading = path_frame_errors(x, y, psi, *ref.T)
    assert np.allclose(cross, -0.3, rtol=0, atol=1e-9)
    assert np.allclose(along, -10.0 * lag, rtol=0, atol=1e-9)


def test_the_heading_error_does_not_flip_when_the_vehicle_passes_the_point():
    """ψ_e of (6) flips by π as the vehicle passes the reference point; e_ψ
    (against the tangent) stays what the heading is."""
    t = np.linspace(0.0, 1.0, 101)
    x_d, y_d, vx, vy, ax, ay = straight(t, speed=0.0, y=0.02)  # a point at (0, 0.02)
    vx[:] = 1.0  # the path's direction is +x
    x = np.linspace(-0.5, 0.5, t.size)  # the vehicle drives past it
    psi = np.full(t.size, 0.05)
    _, psi_e = tracking_errors(x, np.zeros_like(x), psi, x_d, y_d)
    assert abs(psi_e[-1] - psi_e[0]) > 3.0  # (6) turns by about π within 4 cm
    _, cross, heading = path_frame_errors(x, np.zeros_like(x), psi, x_d, y_d, vx, vy, ax, ay)
    assert np.allclose(heading, 0.05, rtol=0, atol=1e-15)
    assert np.allclose(cross, -0.02, rtol=0, atol=1e-15)


def test_the_tangent_at_rest_comes_from_the_acceleration_and_is_held():
    # round-smooth at t = 0: at rest, accelerating along +x (tangent 0), later the circle
    ref = np.array([tuple(CIRCLE(tk)) for tk in (0.0, 1.0)])
    theta = path_tangent(*ref[:, 2:6].T)
    assert ref[0, 2] == ref[0, 3] == 0.0
    assert theta[0] == pytest.approx(math.atan2(ref[0, 5], ref[0, 4]), abs=0)
    # a target that stops (no velocity, no acceleration) keeps its last tangent;
    # one that starts so has its first
    vx = np.array([0.0, 0.0, 1.0, 0.0, 0.0])
    vy = np.array([0.0, 0.0, 1.0, 0.0, 0.0])
    zero = np.zeros(5)
    assert np.allclose(path_tangent(vx, vy, zero, zero), math.pi / 4, rtol=0, atol=1e-15)
    assert np.array_equal(path_tangent(zero, zero, zero, zero), zero)  # never defined: 0
    # curvature: 1/R on the circle, 0 on the straight, 0 at rest
    assert path_curvature(*ref[1, 2:6]) == pytest.approx(0.1, rel=1e-12)
    assert path_curvature(0.0, 0.0, 1.0, 2.0) == 0.0


def test_path_metrics_by_hand():
    along = np.where(T < 5.0, 99.0, -2.0)  # the start-up is bypassed, as (72) does
    cross = np.where(T < 25.0, 0.1, -0.3)
    heading = np.full(T.size, 2 * math.pi + 0.2)  # wrapped
    m = path_metrics(T, along, cross, heading)
    assert set(m) == set(PATH_METRIC_KEYS)
    assert m["cross_track_mean_m"] == pytest.approx((20.0 * 0.1 + 25.0 * 0.3) / 45.0, rel=1e-12)
    assert m["cross_track_max_m"] == 0.3
    assert m["along_track_mean_m"] == pytest.approx(2.0, rel=1e-12)
    assert m["along_track_bias_m"] == pytest.approx(-2.0, rel=1e-12)
    assert m["heading_path_mean_rad"] == pytest.approx(0.2, rel=1e-9)
    with pytest.raises(ValueError, match="NaN"):
        path_metrics(T, along, np.where(T > 30, np.nan, cross), heading)
    with pytest.raises(ValueError, match="no sample at or after"):
        path_metrics(T[:100], along[:100], cross[:100], heading[:100])


def test_a_reference_table_at_its_own_times_is_the_callable():
    t = T[::7]
    from_callable = reference_samples(t, CIRCLE)
    table = {"t_s": t, **{name: from_callable[:, i] for i, name in enumerate(
        ("x_m", "y_m", "vx_mps", "vy_mps", "ax_mps2", "ay_mps2"))}}
    assert np.array_equal(reference_samples(t, table), from_callable)
    # without velocities and accelerations: central differences of the table
    short = {k: table[k] for k in ("t_s", "x_m", "y_m")}
    derived = reference_samples(t, short)
    assert np.array_equal(derived[:, :2], from_callable[:, :2])
    assert np.array_equal(derived[:, 2], np.gradient(table["x_m"], t))
    # between the rows: linear; outside: the end values
    mid = reference_samples([0.5 * (t[3] + t[4]), t[-1] + 10.0], table)
    assert mid[0, 0] == pytest.approx(0.5 * (table["x_m"][3] + table["x_m"][4]), abs=1e-15)
    assert np.array_equal(mid[1], from_callable[-1])
    with pytest.raises(ValueError, match="strictly increasing"):
        reference_samples(t, {**short, "t_s": t[::-1]})


def test_indices_against_a_re_timed_reference():
    """A vehicle that follows a slower timing of the path exactly: against the
    scenario it lags (along-track), against that timing its errors are 0."""
    def retimed(t_s: float):  # the circle at 80 % of the scenario's time
        return tuple(CIRCLE(0.8 * t_s))[:2] \
            + tuple(0.8 * v for v in tuple(CIRCLE(0.8 * t_s))[2:4]) \
            + tuple(0.64 * a for a in tuple(CIRCLE(0.8 * t_s))[4:6])

    ref_retimed = reference_samples(T, retimed)
    x, y = ref_retimed[:, 0], ref_retimed[:, 1]
    psi = path_tangent(*ref_retimed[:, 2:6].T)
    on_retimed = retimed_indices(T, x, y, psi, retimed)
    assert set(on_retimed) == set(RETIMED_KEYS.values())
    for key in ("mte_le_retimed_m", "cross_track_mean_retimed_m", "along_track_mean_retimed_m",
                "heading_path_mean_retimed_rad"):
        assert on_retimed[key] < 1e-12, key
    on_scenario = tracking_indices(T, x, y, psi, reference_samples(T, CIRCLE))
    assert on_scenario["along_track_bias_m"] < -1.0  # behind the scenario's timing
    assert on_scenario["cross_track_max_m"] < 1e-9  # ... on its path all the same
    # the table form of the same timing gives the same numbers at its own times
    table = {"t_s": T, **{name: ref_retimed[:, i] for i, name in enumerate(
        ("x_m", "y_m", "vx_mps", "vy_mps", "ax_mps2", "ay_mps2"))}}
    assert retimed_indices(T, x, y, psi, table) == on_retimed


def _le(hold_s: float, start_s: float = 12.0, value: float = 10.5) -> np.ndarray:
    """L_e = 1 m, above the bound on [start, start + hold)."""
    le = np.ones(T.size)
    le[(T >= start_s - 1e-9) & (T < start_s + hold_s - 1e-9)] = value
    return le


def test_the_divergence_verdict_needs_the_bound_held_for_the_hold_time():
    assert (DIVERGENCE_BOUND_M, DIVERGENCE_HOLD_S) == (10.0, 3.0)
    assert divergence_verdict(T, _le(2.99))["diverged_at_s"] is None
    verdict = divergence_verdict(T, _le(3.0))
    assert verdict["diverged_at_s"] == 12.0
    assert verdict["above_bound_s"] == pytest.approx(3.0, abs=1e-9)
    assert verdict["max_distance_error_m"] == 10.5
    assert divergence_verdict(T, _le(3.0, value=10.0))["diverged_at_s"] is None  # at, not above
    # before 5 s it does not count; a stretch that started earlier counts from 5 s
    assert divergence_verdict(T, _le(4.0, start_s=0.0))["diverged_at_s"] is None
    assert divergence_verdict(T, _le(8.5, start_s=0.0))["diverged_at_s"] == 5.0
    # NaN (a state that left the numbers) is above the bound
    le = np.ones(T.size)
    le[T >= 40.0] = np.nan
    assert divergence_verdict(T, le)["diverged_at_s"] == 40.0
    # the end of the run cuts a stretch: the last sample holds one interval
    assert divergence_verdict(T, _le(10.0, start_s=47.0))["diverged_at_s"] == 47.0
    assert divergence_verdict(T, _le(10.0, start_s=47.02))["diverged_at_s"] is None
    # two short stretches do not add up
    assert divergence_verdict(T, np.maximum(_le(2.0, 10.0), _le(2.0, 12.5)))[
        "diverged_at_s"] is None
    message = divergence_message({**verdict, "reference": "scenario"})
    assert "diverged" in message and "12.00 s" in message and "\n" not in message


def test_wrapped_heading_of_the_path_frame_is_in_range():
    ref, x, y, psi = _on_circle(T[T >= 0.5], 0.3)
    _, _, heading = path_frame_errors(x, y, psi + 7 * math.pi, *ref.T)
    assert np.all((heading >= -math.pi) & (heading < math.pi))
    assert np.allclose(np.abs(heading), math.pi, atol=1e-9)
    assert np.array_equal(heading, wrap_angle(heading))
