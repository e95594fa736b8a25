"""Vehicle model (5) of the paper, with Table 1, and a fixed-step RK4.

Pure math: no can, zenoh or clock imports. State and input are explicit;
time is passed in. See docs/controller.md for the reading of the OCR'd
equations and for the evidence behind the low-speed treatment and the
sign of the steering term in the u̇ equation.

State vector (index: symbol, unit):
    0: x [m], 1: y [m], 2: ψ [rad] (never wrapped), 3: u [m/s],
    4: v [m/s], 5: r [rad/s]
Input: T [N] (traction > 0, braking < 0), δ [rad] (front steering angle).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

STATE_NAMES = ("x_m", "y_m", "psi_rad", "u_mps", "v_mps", "r_radps")


@dataclass(frozen=True)
class VehicleParams:
    """Table 1 of the paper, plus the explicit low-speed treatment."""

    mass_kg: float = 1480.0  # m, mass of the full vehicle [kg]
    cg_height_m: float = 0.53  # h, height of the centre of gravity [m]
    yaw_inertia_kgm2: float = 2350.0  # I, moment of inertia about z [kg·m²]
    gravity_mps2: float = 9.81  # g [m/s²]
    rolling_friction: float = 0.02  # f, rotating (rolling) friction coefficient [-]
    cg_to_front_m: float = 1.05  # a, front axle to CG [m]
    cg_to_rear_m: float = 1.63  # b, rear axle to CG [m]
    cornering_front_npr: float = 135000.0  # C_f, front cornering stiffness [N/rad]
    cornering_rear_npr: float = 95000.0  # C_r, rear cornering stiffness [N/rad]
    lift_coeff: float = 0.005  # k_1, aerodynamic lift parameter [N·s²/m²]
    drag_coeff: float = 0.41  # k_2, aerodynamic drag parameter [N·s²/m²]
    # Every 1/u tyre term of (5) uses max(u, tyre_speed_floor_mps): the
    # linear tyre model is singular at u = 0 (u(0) = 0 in both experiments).
    tyre_speed_floor_mps: float = 5.0  # [m/s]
    # Sign of the C_f·δ·(v + a r)/u term in the u̇ equation of (5); printed
    # as +1, -1 reproduces Table 3's MCI values (docs/controller.md).
    steer_term_sign: float = -1.0  # [-]


def derivative(t: float, state: np.ndarray, traction_n: float, steering_rad: float,
               params: VehicleParams) -> np.ndarray:
    """Right-hand side of model (5): d/dt [x, y, ψ, u, v, r]. ``t`` is unused
    (the model is time-invariant) but kept for the updfcn(t, x, u, p) shape."""
    p = params
    _, _, psi, u, v, r = state
    inv_u = 1.0 / max(u, p.tyre_speed_floor_mps)
    a, b = p.cg_to_front_m, p.cg_to_rear_m
    cf, cr = p.cornering_front_npr, p.cornering_rear_npr
    cos_psi, sin_psi = math.cos(psi), math.sin(psi)
    dx = u * cos_psi - v * sin_psi
    dy = u * sin_psi + v * cos_psi
    dpsi = r
    du = v * r - p.rolling_friction * p.gravity_mps2 + (
        (p.rolling_friction * p.lift_coeff - p.drag_coeff) * u * u
        + traction_n
        + p.steer_term_sign * cf * steering_rad * (v + a * r) * inv_u
    ) / p.mass_kg
    dv = -u * r + (
        -v * inv_u * (cf + cr) + cf * steering_rad + traction_n * steering_rad
        + r * inv_u * (b * cr - a * cf)
    ) / p.mass_kg
    dr = (
        -p.rolling_friction * p.mass_kg * p.cg_height_m * u * r
        + v * inv_u * (b * cr - a * cf)
        - r * inv_u * (b * b * cr + a * a * cf)
        + a * cf * steering_rad + a * traction_n * steering_rad
    ) / p.yaw_inertia_kgm2
    return np.array((dx, dy, dpsi, du, dv, dr))


def rk4_step(t: float, state: np.ndarray, traction_n: float, steering_rad: float,
             dt_s: float, params: VehicleParams) -> np.ndarray:
    """One classical Runge-Kutta 4 step of model (5) with the input held (ZOH)."""
    k1 = derivative(t, state, traction_n, steering_rad, params)
    k2 = derivative(t + 0.5 * dt_s, state + 0.5 * dt_s * k1, traction_n, steering_rad, params)
    k3 = derivative(t + 0.5 * dt_s, state + 0.5 * dt_s * k2, traction_n, steering_rad, params)
    k4 = derivative(t + dt_s, state + dt_s * k3, traction_n, steering_rad, params)
    return state + (dt_s / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
