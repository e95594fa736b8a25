"""Kinematic layer of the control law against finite differences: (6)-(9),
(39)-(41), and the regularisations (docs/controller.md)."""
from __future__ import annotations

import dataclasses
import math

import pytest

from controller_app.law.kinematics import (
    distance_error_rate,
    inverse_cos,
    kinematic_errors,
    wrap_angle,
)
from controller_app.law.params import KinematicParams
from controller_app.law.types import Measurement, Reference

EXACT = KinematicParams(l_reg_m=0.0)  # no ψ̇_d regularisation: the analytic derivative


def advance(m: Measurement, ref: Reference, dt: float) -> tuple[Measurement, Reference]:
    """First-order kinematic motion of vehicle ((5), first three rows) and target."""
    c, s = math.cos(m.psi_rad), math.sin(m.psi_rad)
    m2 = m._replace(x_m=m.x_m + dt * (m.u_mps * c - m.v_mps * s),
                    y_m=m.y_m + dt * (m.u_mps * s + m.v_mps * c),
                    psi_rad=m.psi_rad + dt * m.r_radps)
    r2 = ref._replace(x_m=ref.x_m + dt * ref.vx_mps + 0.5 * dt * dt * ref.ax_mps2,
                      y_m=ref.y_m + dt * ref.vy_mps + 0.5 * dt * dt * ref.ay_mps2,
                      vx_mps=ref.vx_mps + dt * ref.ax_mps2, vy_mps=ref.vy_mps + dt * ref.ay_mps2)
    return m2, r2


CASES = [
    (Measurement(0.0, 0.0, math.radians(45.0), 1.0, 0.1, 0.05),
     Reference(0.0, 5.0, 16.26, 0.0, -15.0, 0.158)),
    (Measurement(3.0, -2.0, 2.5, 4.0, -0.3, 0.4), Reference(5.0, 1.0, -1.0, 2.0, 0.2, -0.1)),
    (Measurement(10.0, 10.0, -7.0, 0.5, 0.0, -0.2), Reference(9.0, 12.0, 0.3, 1.2, 0.0, 0.0)),
]


def central_difference(fn, m, ref, h=1e-6):
    mp, rp = advance(m, ref, h)
    mm, rm = advance(m, ref, -h)
    return (fn(mp, rp) - fn(mm, rm)) / (2.0 * h)


@pytest.mark.parametrize("m, ref", CASES)
def test_distance_error_rate_is_the_derivative_of_le(m, ref):
    k = kinematic_errors(m, ref, EXACT)
    numeric = central_difference(lambda a, b: kinematic_errors(a, b, EXACT).distance_error_m,
                                 m, ref)
    analytic = distance_error_rate(m, ref, k.desired_heading_rad, k.heading_error_rad)  # (7)
    assert analytic == pytest.approx(numeric, rel=1e-6, abs=1e-7)


@pytest.mark.parametrize("m, ref", CASES)
def test_desired_heading_rate_is_the_derivative_of_psi_d(m, ref):
    k = kinematic_errors(m, ref, EXACT)

    def psi_d(a, b):
        # unwrap around the base value so the difference does not jump by 2π
        return k.desired_heading_rad + wrap_angle(
            kinematic_errors(a, b, EXACT).desired_heading_rad - k.desired_heading_rad)
    assert k.desired_heading_rate_radps == pytest.approx(central_difference(psi_d, m, ref),
                                                         rel=1e-6, abs=1e-7)


ALIGNED = [CASES[0], (Measurement(3.0, -2.0, 0.9, 4.0, -0.3, 0.4),
                      Reference(5.0, 1.0, -1.0, 2.0, 0.2, -0.1))]


@pytest.mark.parametrize("m, ref", ALIGNED)
def test_virtual_control_alpha_u_gives_the_designed_le_dynamics(m, ref):
    """(8) into (7) gives (9) with u_e = 0: L̇_e = −k_L L_e (where cos ψ_e ≥ c0)."""
    k = kinematic_errors(m, ref, EXACT)
    assert math.cos(k.heading_error_rad) >= EXACT.cos_floor
    on_alpha = m._replace(u_mps=k.alpha_u_mps)
    k2 = kinematic_errors(on_alpha, ref, EXACT)
    assert k2.speed_error_mps == pytest.approx(0.0, abs=1e-12)
    rate = distance_error_rate(on_alpha, ref, k2.desired_heading_rad, k2.heading_error_rad)
    assert rate == pytest.approx(-EXACT.k_l * k2.distance_error_m, rel=1e-9)


@pytest.mark.parametrize("m, ref", CASES)
def test_virtual_control_alpha_r_gives_the_designed_heading_dynamics(m, ref):
    """(40) into (39): with r = α_r (r_e = 0), ψ̇_e = −k_ψ ψ_e (41)."""
    k = kinematic_errors(m, ref, EXACT)
    on_alpha = m._replace(r_radps=k.alpha_r_radps)
    k0 = kinematic_errors(on_alpha, ref, EXACT)
    assert k0.yaw_rate_error_radps == pytest.approx(0.0, abs=1e-9)
    numeric = central_difference(
        lambda a, b: wrap_angle(kinematic_errors(a, b, EXACT).heading_error_rad
                                - k0.heading_error_rad), on_alpha, ref)
    assert numeric == pytest.approx(-EXACT.k_psi * k0.heading_error_rad, rel=1e-5, abs=1e-7)


def test_atan2_reading_of_6_at_zero_x_error():
    """(6) as printed gives π at x_e = 0, y_e > 0; atan2 gives π/2 (the paper's start)."""
    k = kinematic_errors(Measurement(0.0, 0.0, math.radians(45.0), 0.0, 0.0, 0.0),
                         Reference(0.0, 5.0, 16.26, 0.0, 0.0, 0.0), KinematicParams())
    assert k.desired_heading_rad == pytest.approx(math.pi / 2)
    assert k.heading_error_rad == pytest.approx(-math.pi / 4)


def test_heading_error_is_wrapped_but_psi_is_not():
    ref = Reference(10.0, 0.0, 1.0, 0.0, 0.0, 0.0)
    k = kinematic_errors(Measurement(0.0, 0.0, 4.0 * math.pi + 0.1, 1.0, 0.0, 0.0), ref,
                         KinematicParams())
    assert k.heading_error_rad == pytest.approx(0.1)


def test_inverse_cos_regularisation_is_continuous_and_bounded():
    c0 = 0.5
    assert inverse_cos(1.0, c0) == 1.0
    assert inverse_cos(c0, c0) == pytest.approx(1.0 / c0)
    assert inverse_cos(c0 - 1e-12, c0) == pytest.approx(1.0 / c0)
    assert inverse_cos(0.0, c0) == 0.0 and inverse_cos(-0.7, c0) == 0.0
    assert all(0.0 <= inverse_cos(c / 100.0, c0) <= 1.0 / c0 for c in range(-100, 101))


def test_psi_d_rate_regularisation_bounds_the_one_over_le_squared_factor():
    ref = Reference(1e-4, 0.0, 0.0, 1.0, 0.0, 0.0)  # target 0.1 mm ahead, moving sideways
    m = Measurement(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    exact = kinematic_errors(m, ref, EXACT).desired_heading_rate_radps
    reg = kinematic_errors(m, ref, KinematicParams(l_reg_m=0.1)).desired_heading_rate_radps
    assert exact == pytest.approx(1e4)  # |v|/L_e
    assert abs(reg) <= 1.0 / (2.0 * 0.1) + 1e-12  # |L v|/(L² + l²) ≤ |v|/(2 l)
    at_target = kinematic_errors(Measurement(1.0, 2.0, 0.3, 1.0, 0.0, 0.0),
                                 Reference(1.0, 2.0, 1.0, 0.0, 0.0, 0.0), KinematicParams())
    assert all(math.isfinite(v) for v in at_target)


def test_rate_filter_weight_one_is_unfiltered():
    m, ref = CASES[1]
    k = kinematic_errors(m, ref, KinematicParams())
    kf = kinematic_errors(m, ref, KinematicParams(), rate_filter_state=123.0,
                          rate_filter_weight=1.0)
    half = kinematic_errors(m, ref, KinematicParams(), rate_filter_state=0.0,
                            rate_filter_weight=0.5)
    assert kf.desired_heading_rate_radps == pytest.approx(k.desired_heading_rate_radps)
    assert half.desired_heading_rate_radps == pytest.approx(0.5 * k.desired_heading_rate_radps)


def test_lookahead_zero_is_the_paper_and_positive_changes_only_the_heading_channel():
    m, ref = CASES[1]
    base = kinematic_errors(m, ref, KinematicParams())
    ahead = kinematic_errors(m, ref, dataclasses.replace(KinematicParams(), lookahead_m=1.0))
    assert base.steer_heading_error_rad == base.heading_error_rad
    assert ahead.heading_error_rad == base.heading_error_rad
    assert ahead.alpha_u_mps == base.alpha_u_mps
    assert ahead.steer_heading_error_rad != base.heading_error_rad


@pytest.mark.parametrize("m, ref", CASES)
def test_pursuit_origin_behind_the_cg_rate_is_the_derivative_of_its_los_angle(m, ref):
    """pursuit_origin_back_m = p: the heading channel's line of sight starts
    p behind the CG along the body axis; ψ̇_a must be the true derivative."""
    p = dataclasses.replace(EXACT, pursuit_origin_back_m=1.0)
    k = kinematic_errors(m, ref, p)
    psi_a0 = m.psi_rad - k.steer_heading_error_rad

    def psi_a(a, b):
        ka = kinematic_errors(a, b, p)
        return psi_a0 + wrap_angle(a.psi_rad - ka.steer_heading_error_rad - psi_a0)
    assert k.desired_heading_rate_radps == pytest.approx(central_difference(psi_a, m, ref),
                                                         rel=1e-6, abs=1e-7)
    # the LOS angle itself: direction from the rear point to the target
    xr = m.x_m - math.cos(m.psi_rad)
    yr = m.y_m - math.sin(m.psi_rad)
    assert wrap_angle(psi_a0 - math.atan2(ref.y_m - yr, ref.x_m - xr)) \
        == pytest.approx(0.0, abs=1e-12)


def test_pursuit_origin_zero_is_the_paper_and_positive_changes_only_the_heading_channel():
    m, ref = CASES[1]
    base = kinematic_errors(m, ref, KinematicParams())
    back = kinematic_errors(m, ref,
                            dataclasses.replace(KinematicParams(), pursuit_origin_back_m=1.63))
    assert back.heading_error_rad == base.heading_error_rad  # the metric's ψ_e: CG to target
    assert back.alpha_u_mps == base.alpha_u_mps
    assert back.steer_heading_error_rad != base.steer_heading_error_rad


def test_follow_distance_shifts_only_the_distance_term_of_8():
    """follow_distance_m = d0: (8) regulates L_e to d0 (α_u lower by k_L d0/cos ψ_e)."""
    m, ref = ALIGNED[1]
    base = kinematic_errors(m, ref, KinematicParams())
    k = kinematic_errors(m, ref, dataclasses.replace(KinematicParams(), follow_distance_m=0.3))
    expected = base.alpha_u_mps - 3.0 * 0.3 / math.cos(base.heading_error_rad)
    assert math.cos(base.heading_error_rad) >= KinematicParams().cos_floor  # exact 1/cos branch
    assert k.alpha_u_mps == pytest.approx(expected, rel=1e-12)
    assert k.alpha_r_radps == base.alpha_r_radps
    assert k.speed_error_mps == pytest.approx(m.u_mps - expected, rel=1e-12)


def test_distance_saturation_bounds_the_speed_demand_of_8_and_is_linear_near_zero():
    """distance_sat_m = L_s: k_L L_s tanh(L_e/L_s) in place of k_L L_e."""
    m, ref = ALIGNED[1]
    base = kinematic_errors(m, ref, KinematicParams())
    inv_cos = 1.0 / math.cos(base.heading_error_rad)
    assert math.cos(base.heading_error_rad) >= KinematicParams().cos_floor
    sat = kinematic_errors(m, ref, dataclasses.replace(KinematicParams(), distance_sat_m=1.0))
    l_e = base.distance_error_m
    assert l_e > 2.0  # saturated regime
    expected = base.alpha_u_mps - 3.0 * (l_e - math.tanh(l_e)) * inv_cos
    assert sat.alpha_u_mps == pytest.approx(expected, rel=1e-12)
    assert sat.alpha_r_radps == base.alpha_r_radps
    wide = kinematic_errors(m, ref, dataclasses.replace(KinematicParams(), distance_sat_m=1e4))
    assert wide.alpha_u_mps == pytest.approx(base.alpha_u_mps, rel=1e-6)
