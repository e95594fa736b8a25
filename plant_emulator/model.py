"""Vehicle model (5) of the paper, with Table 1, and a fixed-step RK4.

Pure math: no can, zenoh or clock imports. State and input are explicit;
time is passed in. See docs/model.md for the reading of the OCR'd
equations and for the evidence behind the low-speed treatment, the sign of
the steering term in the u̇ equation and the yaw-damping term.

State vector (index: symbol, unit):
    0: x [m], 1: y [m], 2: ψ [rad] (never wrapped), 3: u [m/s],
    4: v [m/s], 5: r [rad/s]
Input: T [N] (traction > 0, braking < 0), δ [rad] (front steering angle).

One source of truth: the right-hand side is written once, in scalar form,
in :func:`_rhs` over coefficients precomputed from :class:`VehicleParams`
(:func:`model_coefficients`). The numpy API (:func:`derivative`,
:func:`rk4_step`) and the fast offline path (:func:`rk4_advance`, plain
floats, several held-input steps per call) both call it; a unit test
checks that they agree to rounding.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, NamedTuple

import numpy as np

from hil.common.jit import compiled, kernel

logger = logging.getLogger(__name__)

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
    # 0 disables the floor (the model exactly as printed; singular at u=0).
    tyre_speed_floor_mps: float = 5.0  # [m/s]
    # Sign of the C_f·δ·(v + a r)/u term in the u̇ equation of (5); printed
    # as +1, -1 reproduces Table 3's MCI values (docs/model.md).
    steer_term_sign: float = -1.0  # [-]
    # Sign of a²C_f in the yaw-damping term −r/u·(b²C_r ± a²C_f) of the ṙ
    # equation: (5) prints "−", (43) prints "+" (the physical, always
    # damping reading). docs/model.md compares both.
    yaw_damping_front_sign: float = 1.0  # [-]

    def __post_init__(self) -> None:
        for name in ("mass_kg", "yaw_inertia_kgm2"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"VehicleParams.{name} must be finite and > 0, got {value!r}")
        if not (math.isfinite(self.tyre_speed_floor_mps) and self.tyre_speed_floor_mps >= 0.0):
            raise ValueError("VehicleParams.tyre_speed_floor_mps must be finite and >= 0, "
                             f"got {self.tyre_speed_floor_mps!r}")
        for name in ("steer_term_sign", "yaw_damping_front_sign"):
            if getattr(self, name) not in (-1.0, 1.0):
                raise ValueError(f"VehicleParams.{name} must be +1 or -1, "
                                 f"got {getattr(self, name)!r}")


class ModelCoefficients(NamedTuple):
    """Lumped constants of (5), precomputed once per parameter set."""

    inv_m: float  # 1/m [1/kg]
    inv_i: float  # 1/I [1/(kg·m²)]
    fg: float  # f·g [m/s²]
    aero: float  # f·k_1 − k_2 [N·s²/m²]
    steer_cf: float  # ±C_f, u̇ steering term [N/rad]
    cf: float  # C_f [N/rad]
    cf_plus_cr: float  # C_f + C_r [N/rad]
    b_cr_minus_a_cf: float  # b·C_r − a·C_f [N·m/rad]
    yaw_damping: float  # b²·C_r ± a²·C_f [N·m²/rad]
    a: float  # a [m]
    a_cf: float  # a·C_f [N·m/rad]
    fmh: float  # f·m·h [kg·m]
    floor: float  # tyre speed floor [m/s]


@lru_cache(maxsize=64)
def model_coefficients(params: VehicleParams) -> ModelCoefficients:
    p = params
    a, b = p.cg_to_front_m, p.cg_to_rear_m
    cf, cr = p.cornering_front_npr, p.cornering_rear_npr
    return ModelCoefficients(
        inv_m=1.0 / p.mass_kg,
        inv_i=1.0 / p.yaw_inertia_kgm2,
        fg=p.rolling_friction * p.gravity_mps2,
        aero=p.rolling_friction * p.lift_coeff - p.drag_coeff,
        steer_cf=p.steer_term_sign * cf,
        cf=cf,
        cf_plus_cr=cf + cr,
        b_cr_minus_a_cf=b * cr - a * cf,
        yaw_damping=b * b * cr + p.yaw_damping_front_sign * a * a * cf,
        a=a,
        a_cf=a * cf,
        fmh=p.rolling_friction * p.mass_kg * p.cg_height_m,
        floor=p.tyre_speed_floor_mps,
    )


# positions of the coefficients in the plain tuple the compiled path passes
# (numba unboxes a tuple ~10x faster than the NamedTuple): read by name, so
# the order of ModelCoefficients' fields is free
(_INV_M, _INV_I, _FG, _AERO, _STEER_CF, _CF, _CF_PLUS_CR, _B_CR_MINUS_A_CF, _YAW_DAMPING, _A,
 _A_CF, _FMH, _FLOOR) = (ModelCoefficients._fields.index(name) for name in (
    "inv_m", "inv_i", "fg", "aero", "steer_cf", "cf", "cf_plus_cr", "b_cr_minus_a_cf",
    "yaw_damping", "a", "a_cf", "fmh", "floor"))


@kernel
def _rhs(psi: float, u: float, v: float, r: float, traction_n: float, steering_rad: float,
         c: ModelCoefficients, cos=math.cos, sin=math.sin
         ) -> tuple[float, float, float, float, float, float]:
    """Model (5), scalar form: (ẋ, ẏ, ψ̇, u̇, v̇, ṙ). The only copy of the math.
    ``c``: :class:`ModelCoefficients` or the plain tuple of its values."""
    inv_m, inv_i, fg, aero = c[_INV_M], c[_INV_I], c[_FG], c[_AERO]
    steer_cf, cf, cf_plus_cr = c[_STEER_CF], c[_CF], c[_CF_PLUS_CR]
    b_cr_minus_a_cf, yaw_damping, a, a_cf = c[_B_CR_MINUS_A_CF], c[_YAW_DAMPING], c[_A], c[_A_CF]
    fmh, floor = c[_FMH], c[_FLOOR]
    inv_u = 1.0 / (u if u > floor else floor)  # 1/max(u, floor)
    t_delta = traction_n * steering_rad  # T·δ
    # (5) row 4: u̇ = v r − f g + m⁻¹[(f k₁ − k₂) u² + T ± C_f δ (v + a r)/u]
    du = v * r - fg + inv_m * (aero * u * u + traction_n
                               + steer_cf * steering_rad * (v + a * r) * inv_u)
    # (5) row 5: v̇ = −u r + m⁻¹[−v/u (C_f + C_r) + C_f δ + T δ + r/u (b C_r − a C_f)]
    dv = -u * r + inv_m * (-v * inv_u * cf_plus_cr + cf * steering_rad + t_delta
                           + r * inv_u * b_cr_minus_a_cf)
    # (5) row 6: ṙ = I⁻¹[−f m h u r + v/u (b C_r − a C_f) − r/u (b² C_r ± a² C_f) + a C_f δ + a T δ]
    dr = inv_i * (-fmh * u * r + v * inv_u * b_cr_minus_a_cf - r * inv_u * yaw_damping
                  + a_cf * steering_rad + a * t_delta)
    # (5) rows 1-3: ẋ = u cos ψ − v sin ψ, ẏ = u sin ψ + v cos ψ, ψ̇ = r
    cos_psi = cos(psi)
    sin_psi = sin(psi)
    return (u * cos_psi - v * sin_psi, u * sin_psi + v * cos_psi, r, du, dv, dr)


def derivative(t: float, state: np.ndarray, traction_n: float, steering_rad: float,
               params: VehicleParams) -> np.ndarray:
    """Right-hand side of model (5): d/dt [x, y, ψ, u, v, r]. ``t`` is unused
    (the model is time-invariant) but kept for the updfcn(t, x, u, p) shape."""
    _, _, psi, u, v, r = (float(s) for s in state)
    try:
        return np.array(_rhs(psi, u, v, r, float(traction_n), float(steering_rad),
                             model_coefficients(params)))
    except ZeroDivisionError:
        raise _singular(u, params) from None


def _singular(u: float, params: VehicleParams) -> ValueError:
    return ValueError(f"model (5) is singular at u={u!r} m/s with tyre_speed_floor_mps="
                      f"{params.tyre_speed_floor_mps}: the 1/u tyre terms need u > 0 "
                      "or a positive floor")


@kernel
def _rk4_core(state, traction_n, steering_rad, dt_s, n_steps, c):
    """``n_steps`` RK4 steps over plain floats with the input held. A kernel
    (:mod:`hil.common.jit`): this source runs as it is (pure Python) and,
    when numba is there, compiled with :func:`_rhs` compiled inside it."""
    x, y, psi, u, v, r = state
    h = dt_s
    h2 = 0.5 * dt_s
    h6 = dt_s / 6.0
    T = traction_n
    d = steering_rad
    for _ in range(n_steps):
        x1, y1, p1, u1, v1, r1 = _rhs(psi, u, v, r, T, d, c)
        x2, y2, p2, u2, v2, r2 = _rhs(psi + h2 * p1, u + h2 * u1, v + h2 * v1, r + h2 * r1,
                                      T, d, c)
        x3, y3, p3, u3, v3, r3 = _rhs(psi + h2 * p2, u + h2 * u2, v + h2 * v2, r + h2 * r2,
                                      T, d, c)
        x4, y4, p4, u4, v4, r4 = _rhs(psi + h * p3, u + h * u3, v + h * v3, r + h * r3,
                                      T, d, c)
        x += h6 * (x1 + 2.0 * (x2 + x3) + x4)
        y += h6 * (y1 + 2.0 * (y2 + y3) + y4)
        psi += h6 * (p1 + 2.0 * (p2 + p3) + p4)
        u += h6 * (u1 + 2.0 * (u2 + u3) + u4)
        v += h6 * (v1 + 2.0 * (v2 + v3) + v4)
        r += h6 * (r1 + 2.0 * (r2 + r3) + r4)
    return (x, y, psi, u, v, r)


_rk4_core_python = _rk4_core
_UNSET = object()
# the compiled twin once asked for (None: pure Python); Any: numba's dispatcher
_rk4_core_jit: Any = _UNSET


def jit_available() -> bool:
    """True when :func:`rk4_advance` runs compiled (numba installed, ``HIL_NO_JIT``
    unset, the compile or cache load worked); compiles or loads it now."""
    return _jit_core() is not None


def _rk4_signature(numba):
    """(x, y, ψ, u, v, r), T, δ, dt, n, the ModelCoefficients as a plain tuple."""
    f = numba.float64
    return (numba.types.UniTuple(f, 6), f, f, f, numba.int64,
            numba.types.UniTuple(f, len(ModelCoefficients._fields)))


def _jit_core():
    global _rk4_core_jit  # noqa: PLW0603 - one compiled twin per process, made on first use
    if _rk4_core_jit is _UNSET:
        _rk4_core_jit = compiled(_rk4_core, _rk4_signature)
    return _rk4_core_jit


def _coefficients(params: VehicleParams | ModelCoefficients) -> ModelCoefficients:
    return params if isinstance(params, ModelCoefficients) else model_coefficients(params)


def rk4_advance_python(state: tuple[float, ...], traction_n: float, steering_rad: float,
                       dt_s: float, n_steps: int,
                       params: VehicleParams | ModelCoefficients) -> tuple[float, ...]:
    """:func:`rk4_advance` always on the pure-Python path."""
    c = _coefficients(params)
    try:
        return _rk4_core_python(tuple(float(s) for s in state), float(traction_n),
                                float(steering_rad),
                                float(dt_s), int(n_steps), c)
    except ZeroDivisionError:
        raise _singular_floor(c) from None


def rk4_advance(state: tuple[float, ...], traction_n: float, steering_rad: float,
                dt_s: float, n_steps: int,
                params: VehicleParams | ModelCoefficients) -> tuple[float, ...]:
    """``n_steps`` classical RK4 steps of ``dt_s`` with the input held (ZOH),
    on plain floats: the fast offline path. Compiled by numba when it is
    installed (``HIL_NO_JIT=1`` forces the pure-Python path; both run the
    same :func:`_rhs` source, a unit test checks them against :func:`rk4_step`).
    ``params`` may be the precomputed :func:`model_coefficients` (hot loops).
    Returns the new state as a 6-tuple."""
    global _rk4_core_jit  # noqa: PLW0603 - dropped (None) if the compiled twin fails
    core = _rk4_core_jit if _rk4_core_jit is not _UNSET else _jit_core()
    if core is None:
        return rk4_advance_python(state, traction_n, steering_rad, dt_s, n_steps, params)
    c = _coefficients(params)
    x, y, psi, u, v, r = state  # floats, so numba compiles one signature only
    try:  # a plain tuple: numba unboxes it ~10x faster than the NamedTuple
        return core((float(x), float(y), float(psi), float(u), float(v), float(r)),
                             float(traction_n), float(steering_rad),
                             float(dt_s), int(n_steps), tuple(c))
    except ZeroDivisionError:
        raise _singular_floor(c) from None
    except Exception as exc:  # noqa: BLE001 - compiling or loading the JIT cache failed
        # e.g. EOFError from numba's on-disk cache written by a concurrent process:
        # the pure-Python path is the same source (_rhs), so fall back to it for good.
        logger.warning("numba RK4 unavailable (%s: %s); using the pure-Python path",
                       type(exc).__name__, exc)
        _rk4_core_jit = None
        return rk4_advance_python(state, traction_n, steering_rad, dt_s, n_steps, params)


def _singular_floor(c: ModelCoefficients) -> ValueError:
    return ValueError(f"model (5) is singular: u <= 0 m/s with tyre speed floor {c.floor} m/s; "
                      "the 1/u tyre terms need u > 0 or a positive floor")


def rk4_step(t: float, state: np.ndarray, traction_n: float, steering_rad: float,
             dt_s: float, params: VehicleParams) -> np.ndarray:
    """One classical Runge-Kutta 4 step of model (5) with the input held (ZOH)."""
    k1 = derivative(t, state, traction_n, steering_rad, params)
    k2 = derivative(t + 0.5 * dt_s, state + 0.5 * dt_s * k1, traction_n, steering_rad, params)
    k3 = derivative(t + 0.5 * dt_s, state + 0.5 * dt_s * k2, traction_n, steering_rad, params)
    k4 = derivative(t + dt_s, state + dt_s * k3, traction_n, steering_rad, params)
    return state + (dt_s / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def lumped_dynamics(state, traction_n: float, steering_rad: float,
                    params: VehicleParams) -> tuple[float, float]:
    """(μ_u, μ_r) of (11) and (43): the parts of u̇ and ṙ that are not the
    control terms, μ_u = u̇ − T/m and μ_r = ṙ − a (C_f + T) δ / I, from the
    same right-hand side as the plant. Used to plot the true f_u and f_r."""
    c = model_coefficients(params)
    _, _, psi, u, v, r = (float(s) for s in state)
    _, _, _, du, _, dr = _rhs(psi, u, v, r, float(traction_n), float(steering_rad), c)
    mu_u = du - c.inv_m * traction_n
    mu_r = dr - c.inv_i * (c.a_cf + c.a * traction_n) * steering_rad
    return mu_u, mu_r
