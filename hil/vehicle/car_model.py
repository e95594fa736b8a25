"""The emulated car's motion: opendbc's linear single-track model at every speed.

Pure math (floats in, floats out, time passed in): no can, no clock.

Why not model (5) with the car's parameters? Model (5) evaluates every 1/u
tyre term at max(u, 5 m/s) (docs/model.md): below 5 m/s it yaws up to 10×
more than the car for the same road-wheel angle (3.95× at the 1.26 m/s of
``round-smooth``). The paper's plant emulator keeps that reading for the
paper's tables; the car emulator follows the car.

State and inputs are model (5)'s: (x, y, ψ, u, v, r), drive force T [N] and
road-wheel angle δ [rad], left +.

* **Lateral** (v, r): the linear single-track model of opendbc's
  ``create_dyn_state_matrices`` (the one its ``VehicleModel`` solves for
  ``calc_curvature``) with the car port's m, I, a, b, C_f, C_r, **no speed
  floor**, plus model (5)'s front drive-force tilt (T·δ/m in v̇, a·T·δ/I in ṙ):

      v̇ = −(C_f + C_r)/(m u)·v − [(a C_f − b C_r)/(m u) + u]·r + (C_f + T)/m·δ
      ṙ = −(a C_f − b C_r)/(I u)·v − (a² C_f + b² C_r)/(I u)·r + a (C_f + T)/I·δ

  Its steady state for a held δ is r = u·δ·(1 + T/C_f·…)/(L (1 − K u²)),
  K = m (a C_f − b C_r)/(L² C_f C_r) (opendbc's ``calc_slip_factor``): opendbc's
  ``VehicleModel.yaw_rate`` to within the T/C_f share of the drive force
  (< 0.5 % for both cars up to 30 m/s; tests/unit/test_vehicle_car_model.py
  pins it per speed).
* **Low speed**: the 1/u terms make the lateral modes fast (eigenvalues
  ≈ −300/u 1/s for both cars) but never singular in the solution: over each
  integration step, with u frozen, (v, r) is advanced **exactly**,
  x(t + h) = x_ss + e^{A h}(x(t) − x_ss), with e^{A h} in closed form
  (:func:`transition`) and x_ss = −A⁻¹ B w in closed form
  (:func:`lateral_steady_state`, regular at u = 0). As u → 0 the modes
  converge within microseconds and the car moves on the kinematic single
  track (r = u δ / L, v = b r: CommonRoad's low-speed model) without a
  switch; at u = 0 it has no lateral motion at all. The estimator
  (``hil.vehicle.estimator``) uses the same matrices and discretisation.
* **Longitudinal**: model (5)'s row 4 without its 1/u term:
  u̇ = v r − f g + [(f k₁ − k₂) u² + T − F_yf δ]/m, with the cornering
  resistance of the quasi-static front lateral force F_yf = (b/L)·m·u·r
  (exact in steady cornering, regular at standstill). f, g, k₁, k₂ from
  Table 1.
* **Kinematics**: ẋ = u cos ψ − v sin ψ, ẏ = u sin ψ + v cos ψ, ψ̇ = r.

One step of h: the lateral state h/2 exactly (u at the step's start), the
kinematics and u by RK4 with (v, r) held at their mid-step value, the lateral
state h/2 exactly (u at the step's end): Strang splitting, second order.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, NamedTuple

#: below this speed (v, r) is set to its steady state x_ss directly (the
#: exact solution's limit; e^{A h} underflows to 0 long before) [m/s]
FROZEN_SPEED_MPS = 1e-6


@dataclass(frozen=True)
class CarModelParams:
    """The emulated car: the car port's figures (CarParams) and Table 1's resistances."""

    mass_kg: float  # m, CarParams.mass [kg]
    yaw_inertia_kgm2: float  # I, CarParams.rotationalInertia [kg·m²]
    cg_to_front_m: float  # a, CarParams.centerToFront [m]
    cg_to_rear_m: float  # b = wheelbase − a [m]
    cornering_front_npr: float  # C_f, CarParams.tireStiffnessFront (axle) [N/rad]
    cornering_rear_npr: float  # C_r, CarParams.tireStiffnessRear (axle) [N/rad]
    rolling_friction: float = 0.02  # f, Table 1 [-]
    gravity_mps2: float = 9.81  # g [m/s²]
    lift_coeff: float = 0.005  # k₁, Table 1 [N·s²/m²]
    drag_coeff: float = 0.41  # k₂, Table 1 [N·s²/m²]

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            if not (isinstance(value, float | int) and math.isfinite(value)):
                raise ValueError(f"CarModelParams.{name} must be a finite number, got {value!r}")
        for name in ("mass_kg", "yaw_inertia_kgm2", "cg_to_front_m", "cg_to_rear_m",
                     "cornering_front_npr", "cornering_rear_npr"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"CarModelParams.{name} must be > 0, got {getattr(self, name)!r}")

    @property
    def wheelbase_m(self) -> float:
        return self.cg_to_front_m + self.cg_to_rear_m

    @property
    def slip_factor_s2pm2(self) -> float:
        """K of opendbc's ``calc_slip_factor``: m (a C_f − b C_r)/(L² C_f C_r) [s²/m²]
        (negative: understeer)."""
        L = self.wheelbase_m
        return (self.mass_kg * (self.cg_to_front_m * self.cornering_front_npr
                                - self.cg_to_rear_m * self.cornering_rear_npr)
                / (L * L * self.cornering_front_npr * self.cornering_rear_npr))

    @classmethod
    def from_port(cls, port_params: Any, **overrides: Any) -> CarModelParams:
        """From :class:`hil.vehicle.carport.CarPortParams`; ``overrides`` by field
        name (e.g. a perturbed mass for a robustness sweep)."""
        p = port_params
        base = cls(mass_kg=p.mass_kg, yaw_inertia_kgm2=p.yaw_inertia_kgm2,
                   cg_to_front_m=p.center_to_front_m, cg_to_rear_m=p.center_to_rear_m,
                   cornering_front_npr=p.tire_stiffness_front_npr,
                   cornering_rear_npr=p.tire_stiffness_rear_npr)
        return replace(base, **overrides)

    def scaled(self, **factors: float) -> CarModelParams:
        """These parameters with fields multiplied: ``scaled(mass_kg=1.2)``."""
        return replace(self, **{k: getattr(self, k) * float(f) for k, f in factors.items()})


class Coefficients(NamedTuple):
    """Lumped constants, computed once per parameter set."""

    inv_m: float  # 1/m [1/kg]
    inv_i: float  # 1/I [1/(kg·m²)]
    a: float  # a [m]
    cf: float  # C_f [N/rad]
    a11: float  # u·A[0,0] = −(C_f + C_r)/m [N/(rad·kg)]
    a12_m: float  # u·A[0,1] + u² = −(a C_f − b C_r)/m
    a21: float  # u·A[1,0] = −(a C_f − b C_r)/I
    a22: float  # u·A[1,1] = −(a² C_f + b² C_r)/I
    fg: float  # f·g [m/s²]
    aero_per_m: float  # (f k₁ − k₂)/m [1/m]
    rear_share: float  # b/L [-]


def coefficients(p: CarModelParams) -> Coefficients:
    a, b = p.cg_to_front_m, p.cg_to_rear_m
    cf, cr = p.cornering_front_npr, p.cornering_rear_npr
    return Coefficients(
        inv_m=1.0 / p.mass_kg, inv_i=1.0 / p.yaw_inertia_kgm2, a=a, cf=cf,
        a11=-(cf + cr) / p.mass_kg, a12_m=-(a * cf - b * cr) / p.mass_kg,
        a21=-(a * cf - b * cr) / p.yaw_inertia_kgm2,
        a22=-(a * a * cf + b * b * cr) / p.yaw_inertia_kgm2,
        fg=p.rolling_friction * p.gravity_mps2,
        aero_per_m=(p.rolling_friction * p.lift_coeff - p.drag_coeff) / p.mass_kg,
        rear_share=b / (a + b))


def lateral_input(traction_n: float, steering_rad: float, c: Coefficients) -> tuple[float, float]:
    """B·w: ((C_f + T) δ/m, a (C_f + T) δ/I)."""
    force = (c.cf + traction_n) * steering_rad
    return force * c.inv_m, c.a * force * c.inv_i


def lateral_steady_state(u_mps: float, traction_n: float, steering_rad: float,
                         c: Coefficients) -> tuple[float, float]:
    """x_ss = −A⁻¹ B w = −u (u A)⁻¹ B w: (v_ss, r_ss) for a held δ and T at speed u;
    regular at u = 0 (0, 0)."""
    b1, b2 = lateral_input(traction_n, steering_rad, c)
    a12 = c.a12_m - u_mps * u_mps
    det = c.a11 * c.a22 - a12 * c.a21  # C_f C_r L²/(m I)·(1 − K u²)
    return (-u_mps * (c.a22 * b1 - a12 * b2) / det, -u_mps * (c.a11 * b2 - c.a21 * b1) / det)


def transition(u_mps: float, tau_s: float, c: Coefficients) -> tuple[float, float, float, float]:
    """e^{A τ} of the lateral model at speed u > 0, in closed form
    (Cayley-Hamilton): with A's eigenvalues s ± q, e^{Aτ} = f₀ I + f₁ (A − s I),
    f₀ = e^{sτ} cosh qτ, f₁ = e^{sτ} sinh(qτ)/q (cos, sin for complex q), written
    as e^{(s±q)τ} when qτ is large so that nothing overflows (s ± q < 0: both
    cars understeer, A is stable). Returns (Φ00, Φ01, Φ10, Φ11)."""
    inv_u = 1.0 / u_mps
    m00, m01 = c.a11 * inv_u, (c.a12_m - u_mps * u_mps) * inv_u
    m10, m11 = c.a21 * inv_u, c.a22 * inv_u
    s = 0.5 * (m00 + m11)
    half = 0.5 * (m00 - m11)
    q2 = half * half + m01 * m10
    if q2 > 0.0:
        q = math.sqrt(q2)
        qt = q * tau_s
        if qt > 20.0:
            e_plus, e_minus = math.exp((s + q) * tau_s), math.exp((s - q) * tau_s)
            f0 = 0.5 * (e_plus + e_minus)
            f1 = 0.5 * (e_plus - e_minus) / q
        else:
            e = math.exp(s * tau_s)
            f0 = e * math.cosh(qt)
            f1 = e * (math.sinh(qt) / q if qt > 1e-12 else tau_s)
    elif q2 < 0.0:
        q = math.sqrt(-q2)
        e = math.exp(s * tau_s)
        f0 = e * math.cos(q * tau_s)
        f1 = e * math.sin(q * tau_s) / q
    else:
        e = math.exp(s * tau_s)
        f0, f1 = e, e * tau_s
    return (f0 + f1 * (m00 - s), f1 * m01, f1 * m10, f0 + f1 * (m11 - s))


def lateral_step(v: float, r: float, u_mps: float, traction_n: float, steering_rad: float,
                 tau_s: float, c: Coefficients) -> tuple[float, float]:
    """(v, r) after τ with u, T, δ held: exact for the linear model."""
    v_ss, r_ss = lateral_steady_state(u_mps, traction_n, steering_rad, c)
    if u_mps <= FROZEN_SPEED_MPS:
        return v_ss, r_ss
    p00, p01, p10, p11 = transition(u_mps, tau_s, c)
    dv, dr = v - v_ss, r - r_ss
    return v_ss + p00 * dv + p01 * dr, r_ss + p10 * dv + p11 * dr


def lateral_rates(v: float, r: float, u_mps: float, traction_n: float, steering_rad: float,
                  c: Coefficients) -> tuple[float, float]:
    """(v̇, ṙ) = A x + B w at u (A x = (u A) x / u); at u <= FROZEN_SPEED_MPS the
    state is its steady state and both are 0."""
    if u_mps <= FROZEN_SPEED_MPS:
        return 0.0, 0.0
    b1, b2 = lateral_input(traction_n, steering_rad, c)
    inv_u = 1.0 / u_mps
    dv = (c.a11 * v + c.a12_m * r) * inv_u - u_mps * r + b1
    dr = (c.a21 * v + c.a22 * r) * inv_u + b2
    return dv, dr


def longitudinal_accel(u: float, v: float, r: float, traction_n: float, steering_rad: float,
                       c: Coefficients) -> float:
    """u̇ = v r − f g + (f k₁ − k₂) u²/m + T/m − (b/L) u r δ (module docstring)."""
    return (v * r - c.fg + c.aero_per_m * u * u + traction_n * c.inv_m
            - c.rear_share * u * r * steering_rad)


def derivative(state: tuple[float, ...], traction_n: float, steering_rad: float,
               c: Coefficients) -> tuple[float, float, float, float, float, float]:
    """(ẋ, ẏ, ψ̇, u̇, v̇, ṙ) at a state (for sensors: a_y = v̇ + u r)."""
    _, _, psi, u, v, r = state
    dv, dr = lateral_rates(v, r, u, traction_n, steering_rad, c)
    cos_psi, sin_psi = math.cos(psi), math.sin(psi)
    return (u * cos_psi - v * sin_psi, u * sin_psi + v * cos_psi, r,
            longitudinal_accel(u, v, r, traction_n, steering_rad, c), dv, dr)


def advance(state: tuple[float, ...], traction_n: float, steering_rad: float, dt_s: float,
            n_steps: int, c: Coefficients) -> tuple[float, float, float, float, float, float]:
    """``n_steps`` steps of ``dt_s`` with T and δ held (module docstring)."""
    x, y, psi, u, v, r = (float(s) for s in state)
    T, d = float(traction_n), float(steering_rad)
    h, h2, h6 = dt_s, 0.5 * dt_s, dt_s / 6.0
    cos, sin = math.cos, math.sin
    for _ in range(n_steps):
        v, r = lateral_step(v, r, max(u, 0.0), T, d, h2, c)
        # RK4 of (x, y, ψ, u) with (v, r) held at their mid-step value
        du1 = longitudinal_accel(u, v, r, T, d, c)
        u2 = u + h2 * du1
        du2 = longitudinal_accel(u2, v, r, T, d, c)
        u3 = u + h2 * du2
        du3 = longitudinal_accel(u3, v, r, T, d, c)
        u4 = u + h * du3
        du4 = longitudinal_accel(u4, v, r, T, d, c)
        p1 = psi
        p2 = psi + h2 * r
        p4 = psi + h * r
        c1, s1 = cos(p1), sin(p1)
        c2, s2 = cos(p2), sin(p2)
        c4, s4 = cos(p4), sin(p4)
        x += h6 * ((u * c1 - v * s1) + 2.0 * ((u2 * c2 - v * s2) + (u3 * c2 - v * s2))
                   + (u4 * c4 - v * s4))
        y += h6 * ((u * s1 + v * c1) + 2.0 * ((u2 * s2 + v * c2) + (u3 * s2 + v * c2))
                   + (u4 * s4 + v * c4))
        psi += h * r
        u += h6 * (du1 + 2.0 * (du2 + du3) + du4)
        v, r = lateral_step(v, r, max(u, 0.0), T, d, h2, c)
    return (x, y, psi, u, v, r)


__all__ = [
    "FROZEN_SPEED_MPS",
    "CarModelParams",
    "Coefficients",
    "advance",
    "coefficients",
    "derivative",
    "lateral_rates",
    "lateral_steady_state",
    "lateral_step",
    "longitudinal_accel",
    "transition",
]
