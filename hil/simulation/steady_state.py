"""Closed-form steady circular motion of model (5) (docs/model.md).

On a circle of radius R driven at constant speed V the state (u, v, r) is
constant with r = V/R and u² + v² = V². Writing D = (C_f + T)·δ, the v̇ = 0
and ṙ = 0 rows of (5) are *linear* in (D, v):

    D − v (C_f + C_r)/U          = m u r − r (b C_r − a C_f)/U
    a D + v (b C_r − a C_f)/U    = f m h u r + r (b² C_r ± a² C_f)/U

with U = max(u, floor). The u̇ = 0 row with δ = D/(C_f + T) is then a
quadratic in T:

    (T − K)(C_f + T) + s C_f D (v + a r)/U = 0,   K = m (f g − v r) − (f k₁ − k₂) u²

(s = steer_term_sign); the root that tends to K as the steering term
vanishes is the physical one. u = sqrt(V² − v²) is found by a short
fixed-point iteration (v ≪ V). Pure math, no I/O.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from plant_emulator.model import VehicleParams


class SteadyCircle(NamedTuple):
    u_mps: float  # longitudinal velocity [m/s]
    v_mps: float  # lateral velocity [m/s]
    r_radps: float  # yaw rate [rad/s]
    traction_n: float  # T [N]
    steering_rad: float  # δ [rad]


def steady_circle(radius_m: float, speed_mps: float, params: VehicleParams,
                  iterations: int = 50) -> SteadyCircle:
    """T and δ that hold model (5) on a circle (counter-clockwise, r > 0)."""
    if not (radius_m > 0.0 and speed_mps > 0.0):
        raise ValueError("radius_m and speed_mps must be > 0")
    p = params
    m, a, b = p.mass_kg, p.cg_to_front_m, p.cg_to_rear_m
    cf, cr = p.cornering_front_npr, p.cornering_rear_npr
    yaw_damping = b * b * cr + p.yaw_damping_front_sign * a * a * cf
    r = speed_mps / radius_m
    u = speed_mps
    v = 0.0
    for _ in range(iterations):
        big_u = max(u, p.tyre_speed_floor_mps)
        lhs = np.array([[1.0, -(cf + cr) / big_u],
                        [a, (b * cr - a * cf) / big_u]])
        rhs = np.array([m * u * r - r * (b * cr - a * cf) / big_u,
                        p.rolling_friction * m * p.cg_height_m * u * r + r * yaw_damping / big_u])
        d_lumped, v = np.linalg.solve(lhs, rhs)
        u = math.sqrt(max(speed_mps * speed_mps - v * v, 0.0))
    big_u = max(u, p.tyre_speed_floor_mps)
    k = m * (p.rolling_friction * p.gravity_mps2 - v * r) - (
        p.rolling_friction * p.lift_coeff - p.drag_coeff) * u * u
    q = p.steer_term_sign * cf * d_lumped * (v + a * r) / big_u
    disc = (cf - k) ** 2 + 4.0 * (k * cf - q)
    if disc < 0.0:
        raise ValueError("no real steady traction on this circle for these parameters")
    traction = 0.5 * (-(cf - k) + math.sqrt(disc))
    steering = d_lumped / (cf + traction)
    return SteadyCircle(u, float(v), r, float(traction), float(steering))


def steady_circle_table() -> str:
    """The steady-circle evidence of docs/model.md for every reading of (5)."""
    speed = 2.0 * math.pi * 10.0 / 50.0  # Section 6.1: 2π·10 m in 50 s
    lines = [f"steady circle R = 10 m, V = {speed:.4f} m/s (Table 3: MCI-T 859.486 N, "
             "MCI-δ 0.067 rad)",
             f"{'steer sign':>10s} {'floor m/s':>9s} {'yaw a²Cf':>8s} {'u m/s':>7s} {'v m/s':>8s} "
             f"{'T N':>10s} {'δ rad':>8s}"]
    for sign in (1.0, -1.0):
        for floor in (0.0, 5.0):
            for yaw in (1.0, -1.0):
                p = VehicleParams(steer_term_sign=sign, tyre_speed_floor_mps=floor,
                                  yaw_damping_front_sign=yaw)
                s = steady_circle(10.0, speed, p)
                lines.append(f"{sign:+10.0f} {floor:9.1f} {'+' if yaw > 0 else '-':>8s} "
                             f"{s.u_mps:7.4f} {s.v_mps:8.5f} {s.traction_n:10.1f} "
                             f"{s.steering_rad:8.5f}")
    return "\n".join(lines)
