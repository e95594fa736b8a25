"""Kinematic layer shared by ET-ACC, ET-DAC and RDC: errors (6), L̇_e (7),
virtual controls (8) and (40), with the documented regularisations.
Pure scalar math (called 100 times a second)."""
from __future__ import annotations

import math
from functools import lru_cache
from typing import TYPE_CHECKING, NamedTuple

from hil.common.jit import kernel

if TYPE_CHECKING:
    from controller_app.law.params import KinematicParams
    from controller_app.law.types import Measurement, Reference

TWO_PI = 2.0 * math.pi


@kernel
def wrap_angle(angle_rad: float) -> float:
    """Wrap to [−π, π)."""
    return (angle_rad + math.pi) % TWO_PI - math.pi


@kernel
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


# KinematicParams as the flat tuple the kernel takes: read by name, so the
# dataclass's field order is free
KINEMATIC_FIELDS = ("k_l", "k_psi", "cos_floor", "l_reg_m", "lookahead_m",
                    "pursuit_origin_back_m", "heading_sat_rad", "follow_distance_m",
                    "distance_sat_m")


@lru_cache(maxsize=64)
def kinematic_values(p: KinematicParams) -> tuple[float, ...]:
    """The fields of ``p`` the kernel reads, in :data:`KINEMATIC_FIELDS` order."""
    return tuple(float(getattr(p, name)) for name in KINEMATIC_FIELDS)


@kernel
def kinematics_kernel(x, y, psi, u, v, r, x_d, y_d, vx_d, vy_d, ax_d, ay_d,
                      k_l, k_psi, cos_floor, l_reg, lookahead, pursuit_back, heading_sat,
                      follow_distance, distance_sat, filtered, rate_state, rate_weight):
    """:func:`kinematic_errors` over plain floats (a kernel, :mod:`hil.common.jit`):
    the 11 values of :class:`KinematicErrors`, in order. The only copy of (6)-(8), (40)."""
    x_e = x_d - x
    y_e = y_d - y
    l_sq = x_e * x_e + y_e * y_e
    l_e = math.sqrt(l_sq)
    # (6): arctan(y_e/x_e) + (π/2)(1 − sign x_e) sign y_e is atan2 except at
    # x_e = 0 (where it gives π instead of ±π/2); atan2(0, 0) = 0 is finite.
    psi_d = math.atan2(y_e, x_e)
    psi_e = wrap_angle(psi - psi_d)
    cos_psi = math.cos(psi)
    sin_psi = math.sin(psi)
    cos_d = math.cos(psi_d)
    sin_d = math.sin(psi_d)
    # earth-frame vehicle velocity from (5)
    x_dot = u * cos_psi - v * sin_psi
    y_dot = u * sin_psi + v * cos_psi
    x_e_dot = vx_d - x_dot
    y_e_dot = vy_d - y_dot
    # Heading channel (39)-(40): aim at the target, or (lookahead > 0, ours)
    # at a point ℓ ahead of it along its velocity, so the aim direction stays
    # well conditioned as L_e → 0.
    x_a = x_e
    y_a = y_e
    x_a_dot = x_e_dot
    y_a_dot = y_e_dot
    if lookahead > 0.0:
        speed_d = math.sqrt(vx_d * vx_d + vy_d * vy_d)
        if speed_d > 1e-6:
            ux = vx_d / speed_d
            uy = vy_d / speed_d
            a_par = ax_d * ux + ay_d * uy
            x_a += lookahead * ux
            y_a += lookahead * uy
            x_a_dot += lookahead * (ax_d - a_par * ux) / speed_d
            y_a_dot += lookahead * (ay_d - a_par * uy) / speed_d
    if pursuit_back > 0.0:  # LOS from p behind the CG (ours)
        x_a += pursuit_back * cos_psi
        y_a += pursuit_back * sin_psi
        x_a_dot -= pursuit_back * sin_psi * r
        y_a_dot += pursuit_back * cos_psi * r
    psi_a = math.atan2(y_a, x_a) if (lookahead > 0.0 or pursuit_back > 0.0) else psi_d
    psi_ea = wrap_angle(psi - psi_a)
    # ψ̇_d = d/dt atan2(y_e, x_e) = (x_e ẏ_e − y_e ẋ_e)/L_e², regularised
    psi_d_dot = (x_a * y_a_dot - y_a * x_a_dot) / (x_a * x_a + y_a * y_a + l_reg * l_reg)
    if filtered:
        psi_d_dot = rate_state + rate_weight * (psi_d_dot - rate_state)
    # (8): α_u = [k_L L_e + cos ψ_d ẋ_d + sin ψ_d ẏ_d + v sin ψ_e] / cos ψ_e,
    # with cos ψ_e floored (singular at |ψ_e| = π/2)
    # (follow_distance = d0 > 0, ours: regulate L_e to d0 instead of 0)
    distance_term = k_l * (l_e - follow_distance)
    if distance_sat > 0.0:  # bounded speed demand (ours)
        distance_term = k_l * distance_sat * math.tanh((l_e - follow_distance) / distance_sat)
    alpha_u = (distance_term + cos_d * vx_d + sin_d * vy_d
               + v * math.sin(psi_e)) * inverse_cos(math.cos(psi_e), cos_floor)
    # (40): α_r = −k_ψ ψ_e + ψ̇_d
    if heading_sat > 0.0:  # smooth bound of the k_ψ ψ_e demand (ours)
        alpha_r = -k_psi * heading_sat * math.tanh(psi_ea / heading_sat) + psi_d_dot
    else:
        alpha_r = -k_psi * psi_ea + psi_d_dot
    return (x_e, y_e, l_e, psi_d, psi_e, psi_ea, psi_d_dot, alpha_u, alpha_r,
            u - alpha_u, r - alpha_r)


def kinematic_errors(m: Measurement, ref: Reference, p: KinematicParams,
                     rate_filter_state: float | None = None,
                     rate_filter_weight: float = 1.0) -> KinematicErrors:
    """Errors and virtual controls at one sample.

    ``rate_filter_state``/``rate_filter_weight``: ψ̇_d entering (40) is the
    first-order low-pass filtered value f + w·(ψ̇_d − f) with w = 1 − e^(−dt/τ)
    (w = 1: unfiltered). ``desired_heading_rate_radps`` is the value used.
    """
    filtered = rate_filter_state is not None
    return KinematicErrors(*kinematics_kernel(
        *m, *ref, *kinematic_values(p), filtered,
        rate_filter_state if filtered else 0.0, rate_filter_weight))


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
