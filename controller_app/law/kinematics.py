"""Kinematic layer shared by ET-ACC, ET-DAC and RDC: errors (6), L̇_e (7),
virtual controls (8) and (40), with the documented regularisations.
Pure scalar math (called 100 times a second)."""
from __future__ import annotations

import math
from typing import NamedTuple

from controller_app.law.params import KinematicParams
from controller_app.law.types import Measurement, Reference

TWO_PI = 2.0 * math.pi


def wrap_angle(angle_rad: float) -> float:
    """Wrap to [−π, π)."""
    return (angle_rad + math.pi) % TWO_PI - math.pi


def inverse_cos(cos_e: float, floor: float) -> float:
    """Regularised 1/cos ψ_e of (8): exactly 1/c for c ≥ c0, c/c0² on
    0 < c < c0 (continuous, at most 1/c0), 0 for c ≤ 0 (target abeam or
    behind: no speed demand from (8) until the heading loop has turned the
    car towards the target). c0 = ``floor``."""
    if cos_e >= floor:
        return 1.0 / cos_e
    if cos_e <= 0.0:
        return 0.0
    return cos_e / (floor * floor)


class KinematicErrors(NamedTuple):
    x_error_m: float  # x_e = x_d − x
    y_error_m: float  # y_e = y_d − y
    distance_error_m: float  # L_e = sqrt(x_e² + y_e²)
    desired_heading_rad: float  # ψ_d, (6) read as atan2(y_e, x_e)
    heading_error_rad: float  # ψ_e = wrap(ψ − ψ_d)
    steer_heading_error_rad: float  # ψ_e of the heading channel (= ψ_e unless look-ahead)
    desired_heading_rate_radps: float  # ψ̇_d (regularised)
    alpha_u_mps: float  # α_u, (8) (regularised)
    alpha_r_radps: float  # α_r, (40)
    speed_error_mps: float  # u_e = u − α_u
    yaw_rate_error_radps: float  # r_e = r − α_r


def kinematic_errors(m: Measurement, ref: Reference, p: KinematicParams,
                     rate_filter_state: float | None = None,
                     rate_filter_weight: float = 1.0) -> KinematicErrors:
    """Errors and virtual controls at one sample.

    ``rate_filter_state``/``rate_filter_weight``: ψ̇_d entering (40) is the
    first-order low-pass filtered value f + w·(ψ̇_d − f) with w = 1 − e^(−dt/τ)
    (w = 1: unfiltered). ``desired_heading_rate_radps`` is the value used.
    """
    x_e = ref.x_m - m.x_m
    y_e = ref.y_m - m.y_m
    l_sq = x_e * x_e + y_e * y_e
    l_e = math.sqrt(l_sq)
    # (6): arctan(y_e/x_e) + (π/2)(1 − sign x_e) sign y_e is atan2 except at
    # x_e = 0 (where it gives π instead of ±π/2); atan2(0, 0) = 0 is finite.
    psi_d = math.atan2(y_e, x_e)
    psi_e = wrap_angle(m.psi_rad - psi_d)
    cos_psi, sin_psi = math.cos(m.psi_rad), math.sin(m.psi_rad)
    cos_d, sin_d = math.cos(psi_d), math.sin(psi_d)
    # earth-frame vehicle velocity from (5)
    x_dot = m.u_mps * cos_psi - m.v_mps * sin_psi
    y_dot = m.u_mps * sin_psi + m.v_mps * cos_psi
    x_e_dot = ref.vx_mps - x_dot
    y_e_dot = ref.vy_mps - y_dot
    # Heading channel (39)-(40): aim at the target, or (lookahead_m > 0, ours)
    # at a point ℓ ahead of it along its velocity, so the aim direction stays
    # well conditioned as L_e → 0.
    x_a, y_a, x_a_dot, y_a_dot = x_e, y_e, x_e_dot, y_e_dot
    speed_d = math.hypot(ref.vx_mps, ref.vy_mps)
    if p.lookahead_m > 0.0 and speed_d > 1e-6:
        ux, uy = ref.vx_mps / speed_d, ref.vy_mps / speed_d
        a_par = ref.ax_mps2 * ux + ref.ay_mps2 * uy
        x_a += p.lookahead_m * ux
        y_a += p.lookahead_m * uy
        x_a_dot += p.lookahead_m * (ref.ax_mps2 - a_par * ux) / speed_d
        y_a_dot += p.lookahead_m * (ref.ay_mps2 - a_par * uy) / speed_d
    if p.pursuit_origin_back_m > 0.0:  # LOS from p behind the CG (ours)
        pb = p.pursuit_origin_back_m
        x_a += pb * cos_psi
        y_a += pb * sin_psi
        x_a_dot -= pb * sin_psi * m.r_radps
        y_a_dot += pb * cos_psi * m.r_radps
    psi_a = (math.atan2(y_a, x_a) if (p.lookahead_m > 0.0 or p.pursuit_origin_back_m > 0.0)
             else psi_d)
    psi_ea = wrap_angle(m.psi_rad - psi_a)
    # ψ̇_d = d/dt atan2(y_e, x_e) = (x_e ẏ_e − y_e ẋ_e)/L_e², regularised
    psi_d_dot = (x_a * y_a_dot - y_a * x_a_dot) / (x_a * x_a + y_a * y_a
                                                  + p.l_reg_m * p.l_reg_m)
    if rate_filter_state is not None:
        psi_d_dot = rate_filter_state + rate_filter_weight * (psi_d_dot - rate_filter_state)
    # (8): α_u = [k_L L_e + cos ψ_d ẋ_d + sin ψ_d ẏ_d + v sin ψ_e] / cos ψ_e,
    # with cos ψ_e floored (singular at |ψ_e| = π/2)
    # (follow_distance_m = d0 > 0, ours: regulate L_e to d0 instead of 0)
    distance_term = p.k_l * (l_e - p.follow_distance_m)
    if p.distance_sat_m > 0.0:  # bounded speed demand (ours)
        distance_term = p.k_l * p.distance_sat_m * math.tanh(
            (l_e - p.follow_distance_m) / p.distance_sat_m)
    alpha_u = (distance_term + cos_d * ref.vx_mps + sin_d * ref.vy_mps
               + m.v_mps * math.sin(psi_e)) * inverse_cos(math.cos(psi_e), p.cos_floor)
    # (40): α_r = −k_ψ ψ_e + ψ̇_d
    if p.heading_sat_rad > 0.0:  # smooth bound of the k_ψ ψ_e demand (ours)
        alpha_r = -p.k_psi * p.heading_sat_rad * math.tanh(psi_ea / p.heading_sat_rad) + psi_d_dot
    else:
        alpha_r = -p.k_psi * psi_ea + psi_d_dot
    return KinematicErrors(x_e, y_e, l_e, psi_d, psi_e, psi_ea, psi_d_dot, alpha_u, alpha_r,
                           m.u_mps - alpha_u, m.r_radps - alpha_r)


def distance_error_rate(m: Measurement, ref: Reference, psi_d: float, psi_e: float) -> float:
    """(7): L̇_e = cos ψ_d ẋ_d + sin ψ_d ẏ_d − u cos ψ_e + v sin ψ_e."""
    return (math.cos(psi_d) * ref.vx_mps + math.sin(psi_d) * ref.vy_mps
            - m.u_mps * math.cos(psi_e) + m.v_mps * math.sin(psi_e))


def kinematic_internals(k: KinematicErrors, speed_error_mps: float, yaw_rate_error_radps: float,
                        traction_law_n: float, steering_law_rad: float) -> dict[str, float]:
    """The diagnostics every law reports (``ControlOutput.internals``): the
    errors (6)-(8)/(40), u_e, r_e, and the continuous laws ω_u, ω_r."""
    return {
        "distance_error_m": k.distance_error_m,
        "heading_error_rad": k.heading_error_rad,
        "desired_heading_rad": k.desired_heading_rad,
        "desired_heading_rate_radps": k.desired_heading_rate_radps,
        "alpha_u_mps": k.alpha_u_mps,
        "alpha_r_radps": k.alpha_r_radps,
        "speed_error_mps": speed_error_mps,
        "yaw_rate_error_radps": yaw_rate_error_radps,
        "traction_law_n": traction_law_n,
        "steering_law_rad": steering_law_rad,
    }
