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


class KinematicErrors(NamedTuple):
    x_error_m: float  # x_e = x_d − x
    y_error_m: float  # y_e = y_d − y
    distance_error_m: float  # L_e = sqrt(x_e² + y_e²)
    desired_heading_rad: float  # ψ_d, (6) read as atan2(y_e, x_e)
    heading_error_rad: float  # ψ_e = wrap(ψ − ψ_d)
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
    # ψ̇_d = d/dt atan2(y_e, x_e) = (x_e ẏ_e − y_e ẋ_e)/L_e², regularised
    psi_d_dot = (x_e * y_e_dot - y_e * x_e_dot) / (l_sq + p.l_reg_m * p.l_reg_m)
    if rate_filter_state is not None:
        psi_d_dot = rate_filter_state + rate_filter_weight * (psi_d_dot - rate_filter_state)
    # (8): α_u = [k_L L_e + cos ψ_d ẋ_d + sin ψ_d ẏ_d + v sin ψ_e] / cos ψ_e,
    # with cos ψ_e floored (singular at |ψ_e| = π/2)
    cos_e = max(math.cos(psi_e), p.cos_floor)
    alpha_u = (p.k_l * l_e + cos_d * ref.vx_mps + sin_d * ref.vy_mps
               + m.v_mps * math.sin(psi_e)) / cos_e
    # (40): α_r = −k_ψ ψ_e + ψ̇_d
    alpha_r = -p.k_psi * psi_e + psi_d_dot
    return KinematicErrors(x_e, y_e, l_e, psi_d, psi_e, psi_d_dot, alpha_u, alpha_r,
                           m.u_mps - alpha_u, m.r_radps - alpha_r)


def distance_error_rate(m: Measurement, ref: Reference, psi_d: float, psi_e: float) -> float:
    """(7): L̇_e = cos ψ_d ẋ_d + sin ψ_d ẏ_d − u cos ψ_e + v sin ψ_e."""
    return (math.cos(psi_d) * ref.vx_mps + math.sin(psi_d) * ref.vy_mps
            - m.u_mps * math.cos(psi_e) + m.v_mps * math.sin(psi_e))
