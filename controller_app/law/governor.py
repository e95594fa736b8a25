"""Reference governor: the scenario's path, re-timed to what the car can do.

Pure math (numpy + stdlib), no can, zenoh or clock imports; time passed in.

A scenario is a time law p_o(t) along a path. Where it asks for more than
the car can give — the paper's ``round`` starts at 16.3 m/s from a standing
car, ``round-smooth`` steps its acceleration at t = 0 — the governor keeps
the **path** and changes only the **timing**: the governed reference is
p_o(τ(t)), exactly on the original path, with τ(t) the original time it has
reached. Along the path it moves at speed v (σ(τ) = |ṗ_o(τ)| is the
original's) within:

* speed v ≤ v_max, and v ≤ √(a_lat,max / |κ|) (lateral acceleration),
  v ≤ κ̇_max(v) / |dκ/ds| (curvature rate: what the steering can follow),
  each cap met in advance at a braking deceleration (a backward pass), and
  looked at where the governor will be once its braking has built up (the
  jerk limit's a_brake/j_max, plus its speed loop's 1/k_v);
* tangential acceleration in [−a_brake, a_max], jerk ≤ j_max.

The limits are the car's envelope (``controller_app.law.envelope``) times a
margin (the feedback keeps the rest), and never beyond the comfort figures
of ISO 15622 (ACC: 2 m/s², 3.5 m/s², 2.5 m/s³) and ISO 11270 (lane keeping:
3 m/s² lateral) — ``GovernorParams``.

Law of motion, every 10 ms: while the original is feasible and the governor
is on it (|Δs| < 1 mm, |Δv| < 1 mm/s, |Δa| < 0.02 m/s²) it is **locked**:
τ = t, the governed reference *is* the scenario's. Otherwise it chases the
original's arc length s_o(t): v_des = σ(t) + k_s (s_o(t) − s) within the
caps, a_des = k_v (v_des − v) + w·a_o(t) (the original's acceleration as a
feed-forward, faded out with the distance behind it, w = 1/(1 + (Δs/1 m)²)),
a within its range, moved by at most j_max·h per step, v ≥ 0 (trapezoidal
integration); τ follows from s through the original's s(τ) table. This
law of motion is one kernel (:func:`governor_advance`, :mod:`hil.common.jit`:
compiled by numba from this source or run as it is, the same values); it
depends on the scenario and the envelope only, so the plan is computed up to
the run's duration when the governor is made, and a sample looks it up.

The table of the governed run (:meth:`ReferenceGovernor.rows`, :data:`ROW_COLUMNS`)
is what the run folder keeps: ``reference_retimed.csv`` (t, x, y and their
derivatives, :data:`REFERENCE_COLUMNS`) and ``reference_governor.csv`` (the
scenario time τ reached, the arc length, speed, acceleration, heading,
curvature, the speed cap and whether it is locked, :data:`PLAN_COLUMNS`).
"""
from __future__ import annotations

import copy
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from controller_app.law.envelope import ActuatorEnvelope, curvature_rate_limit
from controller_app.law.pathframe import TANGENT_SPEED_MPS, PathPoint
from controller_app.law.types import Reference
from hil.common.jit import compiled, kernel

if TYPE_CHECKING:
    from controller_app.law.types import Vector

STEP_S = 0.01  # the governor's grid (the law's sample period) [s]
HORIZON_S = 10.0  # the original is looked at this far beyond the run [s]
LOCK_DS_M = 1e-3  # |s − s_o| to lock onto the original [m]
LOCK_DV_MPS = 1e-3  # |v − σ| [m/s]
LOCK_DA_MPS2 = 0.02  # |a − a_o| [m/s²]
#: the governed reference as the run folder's reference tables have it
#: (``reference_retimed.csv``, hil.common.runfolder.REFERENCE_COLUMNS)
REFERENCE_COLUMNS = ("t_s", "x_m", "y_m", "vx_mps", "vy_mps", "ax_mps2", "ay_mps2")
#: the governor's own record of it (``reference_governor.csv``)
PLAN_COLUMNS = ("t_s", "tau_s", "s_m", "speed_mps", "accel_mps2", "heading_rad",
                "curvature_per_m", "speed_cap_mps", "locked")
ROW_COLUMNS = (*REFERENCE_COLUMNS, *PLAN_COLUMNS[1:])


@dataclass(frozen=True)
class GovernorParams:
    """Gains, margins and comfort limits of the governor."""

    envelope_share: float = 0.8  # share of the envelope the reference may use [-]
    accel_comfort_mps2: float = 2.0  # ISO 15622 a_max [m/s²]
    brake_comfort_mps2: float = 3.5  # ISO 15622 mean deceleration [m/s²]
    jerk_comfort_mps3: float = 2.5  # ISO 15622 [m/s³]
    lat_accel_comfort_mps2: float = 3.0  # ISO 11270 [m/s²]
    # the backward pass brakes for a cap ahead at this share of the braking limit
    # (the jerk limit needs the rest) [-]
    brake_plan_share: float = 0.5
    catch_up_gain: float = 0.5  # k_s [1/s]
    catch_up_speed_gain: float = 2.0  # k_v [1/s]
    feedforward_distance_m: float = 1.0  # the original's acceleration fades out over [m]

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"GovernorParams.{name} must be finite and > 0, got {value!r}")
        if self.envelope_share > 1.0 or self.brake_plan_share > 1.0:
            raise ValueError("GovernorParams.envelope_share and brake_plan_share must be <= 1")


@dataclass(frozen=True)
class GovernorLimits:
    """The limits the governed reference stays within (from an envelope)."""

    speed_max_mps: float  # [m/s]
    accel_max_mps2: float  # [m/s²]
    brake_max_mps2: float  # > 0 [m/s²]
    jerk_max_mps3: float  # [m/s³]
    lat_accel_max_mps2: float  # [m/s²]
    envelope: ActuatorEnvelope  # for the speed-dependent curvature rate
    margin: float  # applied to the curvature rate [-]

    @classmethod
    def of(cls, env: ActuatorEnvelope, p: GovernorParams) -> GovernorLimits:
        m = p.envelope_share
        return cls(speed_max_mps=env.speed_max_mps,
                   accel_max_mps2=min(m * env.accel_max_mps2, p.accel_comfort_mps2),
                   brake_max_mps2=min(-m * env.accel_min_mps2, p.brake_comfort_mps2),
                   jerk_max_mps3=min(m * env.jerk_up_max_mps3, m * env.jerk_down_max_mps3,
                                     p.jerk_comfort_mps3),
                   lat_accel_max_mps2=min(m * env.lat_accel_max_mps2, p.lat_accel_comfort_mps2),
                   envelope=env, margin=m)

    def curvature_rate(self, speed_mps: float) -> float:
        return self.margin * curvature_rate_limit(self.envelope, speed_mps)


def _speed_cap_for_curvature_rate(limits: GovernorLimits, dkappa_ds: float) -> float:
    """Largest v with v·|dκ/ds| <= κ̇_max(v) (κ̇_max falls with v: bisection)."""
    g = abs(dkappa_ds)
    hi = limits.speed_max_mps
    if g <= 0.0 or hi * g <= limits.curvature_rate(hi):
        return hi
    lo = 0.0
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if mid * g <= limits.curvature_rate(mid):
            lo = mid
        else:
            hi = mid
    return lo


class OriginalPath:
    """The scenario's time law on the governor's grid: arc length s(τ), speed
    σ(τ), tangential acceleration, heading, curvature, and the speed cap
    (computed once per scenario, numpy)."""

    def __init__(self, reference: Callable[[float], Reference], end_s: float,
                 limits: GovernorLimits, initial_heading_rad: float, p: GovernorParams,
                 *, jit: bool = True) -> None:
        self.reference = reference
        n = int(math.ceil(end_s / STEP_S)) + 1
        self.tau = np.arange(n) * STEP_S
        # the scenario at every grid point, each Reference consumed as it comes (11,000
        # long-lived tuples a run made the cyclic collector scan the heap: 27 ms a time)
        table = np.fromiter((value for t in self.tau.tolist() for value in reference(t)),
                            dtype=np.float64, count=6 * n).reshape(n, 6)
        self.x, self.y = table[:, 0], table[:, 1]  # where the governed plan is on the grid
        vx, vy, ax, ay = table[:, 2], table[:, 3], table[:, 4], table[:, 5]
        speed = np.hypot(vx, vy)
        moving = speed > TANGENT_SPEED_MPS
        safe = np.where(moving, speed, 1.0)
        heading = np.where(moving, np.arctan2(vy, vx),
                           np.where(np.hypot(ax, ay) > 1e-9, np.arctan2(ay, ax), np.nan))
        curvature = np.where(moving, (vx * ay - vy * ax) / safe ** 3, np.nan)
        self.heading = _fill(heading, initial_heading_rad)
        self.curvature = _fill(curvature, 0.0)
        self.speed = speed
        self.accel = np.where(moving, (vx * ax + vy * ay) / safe, np.hypot(ax, ay))
        # arc length: trapezoid of σ (a position jump such as (73)'s is no path length)
        self.s = np.concatenate(([0.0], np.cumsum(0.5 * STEP_S * (speed[1:] + speed[:-1]))))
        # speed caps: lateral acceleration, curvature rate, v_max; then braking ahead
        cap = np.full(n, limits.speed_max_mps)
        k_abs = np.abs(self.curvature)
        bent = k_abs > 1e-9
        cap[bent] = np.minimum(cap[bent], np.sqrt(limits.lat_accel_max_mps2 / k_abs[bent]))
        ds = np.gradient(self.s)
        dk = np.gradient(self.curvature)
        with np.errstate(divide="ignore", invalid="ignore"):
            dk_ds = np.where(ds > 1e-9, dk / ds, 0.0)
        for i in np.nonzero(np.abs(dk_ds) > 1e-9)[0]:
            cap[i] = min(cap[i], _speed_cap_for_curvature_rate(limits, float(dk_ds[i])))
        if speed[-1] <= TANGENT_SPEED_MPS:  # the path ends: stop there
            cap[-1] = 0.0
        brake = p.brake_plan_share * limits.brake_max_mps2
        twin = compiled(brake_ahead, _brake_signature) if jit else None
        if twin is not None:
            twin(cap, self.s, brake, 2.0)
        else:  # lists: Python floats index and compute fastest
            caps = cap.tolist()
            brake_ahead(caps, self.s.tolist(), brake, 2.0)
            cap = np.array(caps)
        self.cap = cap

    def index(self, t_s: float) -> int:
        return grid_index(t_s, self.tau.size)

    def tau_at(self, s_m: float) -> float:
        """The first original time at which the arc length reaches s (linear)."""
        return float(arc_time(self.s, self.tau, self.tau.size, s_m))

    def interpolate(self, values: np.ndarray, tau_s: float) -> float:
        return float(grid_interpolate(values, tau_s, self.tau.size))


def _fill(values: np.ndarray, first: float) -> np.ndarray:
    """NaN replaced by the previous finite value; before the first finite value,
    that value (a path starting at rest), ``first`` where there is none."""
    known = ~np.isnan(values)
    last = np.maximum.accumulate(np.where(known, np.arange(values.size), -1))
    out = np.where(last >= 0, values[np.maximum(last, 0)], first)
    finite = np.nonzero(known)[0]
    if finite.size:
        out[:finite[0]] = values[finite[0]]
    return out


# ------------------------------------------------------------------ the kernels
# What runs per 10 ms grid point, written once (hil.common.jit): the plan's
# law of motion over flat vectors (lists on the Python path, float64 arrays
# compiled). The original's vectors (OriginalPath, one per scenario):
# tau, s_o, speed, accel, cap, heading, curvature; the plan's (one value per
# grid point reached): plan_tau, plan_s, plan_v, plan_a, plan_locked (1/0),
# plan_grid (the original's grid point where locked, else −1), plan_heading,
# plan_curv; the constants g:
(G_ACCEL_MAX, G_BRAKE_MAX, G_JERK_MAX, G_CATCH_UP, G_CATCH_UP_SPEED, G_FEEDFORWARD_M, G_LEAD_S,
 G_SQUARE,  # 2.0: (Δs/d)² as pow(·, 2), as the Python reference computes it
 G_V0) = range(9)
G_SIZE = 9


@kernel
def brake_ahead(cap, s_o, brake: float, square: float) -> int:
    """Each speed cap lowered to what braking at ``brake`` [m/s²] from the next
    one allows over the arc between them (a backward pass; ``square`` = 2.0,
    v² as pow(v, 2) as the reference computes it); returns 0."""
    for i in range(len(cap) - 2, -1, -1):
        reach = math.sqrt(cap[i + 1] ** square + 2.0 * brake * (s_o[i + 1] - s_o[i]))
        if reach < cap[i]:
            cap[i] = reach
    return 0


def _brake_signature(numba):
    vector = numba.float64[::1]
    return (vector, vector, numba.float64, numba.float64)


@kernel
def grid_index(t_s: float, size: int) -> int:
    """The grid point nearest t, within [0, size − 1]."""
    return min(max(int(round(t_s / STEP_S)), 0), size - 1)


@kernel
def grid_interpolate(values, tau_s: float, size: int) -> float:
    """``values`` (on the grid) at τ, linear, held beyond the ends."""
    x = tau_s / STEP_S
    i = min(max(int(math.floor(x)), 0), size - 2)
    frac = min(max(x - i, 0.0), 1.0)
    return values[i] + frac * (values[i + 1] - values[i])


@kernel
def arc_time(s_o, tau, size: int, s_m: float) -> float:
    """The first original time at which the arc length ``s_o`` reaches s (linear)."""
    if s_m <= s_o[0]:
        return 0.0
    if s_m >= s_o[size - 1]:
        return tau[size - 1]
    lo, hi = 0, size  # bisect_left: the first i with s_o[i] >= s_m
    while lo < hi:
        mid = (lo + hi) // 2
        if s_o[mid] < s_m:
            lo = mid + 1
        else:
            hi = mid
    s0, s1 = s_o[lo - 1], s_o[lo]
    frac = (s_m - s0) / (s1 - s0) if s1 > s0 else 1.0
    return tau[lo - 1] + frac * STEP_S


@kernel
def original_feasible(i: int, size: int, g, speed, accel, cap) -> bool:
    """The original can be followed from grid point i to i + 1."""
    if i + 1 >= size:
        return False
    a0, a1 = accel[i], accel[i + 1]
    dv = speed[i + 1] - speed[i]  # a speed step (a CSV's start) is no acceleration
    accel_max, brake_max = g[G_ACCEL_MAX], g[G_BRAKE_MAX]
    return (-brake_max <= a1 <= accel_max
            and -brake_max * STEP_S - 1e-9 <= dv <= accel_max * STEP_S + 1e-9
            and abs(a1 - a0) <= g[G_JERK_MAX] * STEP_S + 1e-12
            and speed[i + 1] <= cap[i + 1] + 1e-9)


@kernel
def lock_if_on(i: int, size: int, g, tau, s_o, speed, accel, cap, plan_tau, plan_s, plan_v,
               plan_a, plan_locked, plan_grid) -> int:
    """Lock grid point i of the plan onto the original where it is on it and
    the original is feasible there; returns 0."""
    j = grid_index(i * STEP_S, size)
    if (abs(plan_s[i] - s_o[j]) < LOCK_DS_M and abs(plan_v[i] - speed[j]) < LOCK_DV_MPS
            and abs(plan_a[i] - accel[j]) < LOCK_DA_MPS2
            and original_feasible(j, size, g, speed, accel, cap)):
        plan_tau[i], plan_s[i] = tau[j], s_o[j]
        plan_v[i], plan_a[i] = speed[j], accel[j]
        plan_locked[i], plan_grid[i] = 1.0, float(j)
    return 0


@kernel
def governor_step(i: int, size: int, g, tau, s_o, speed, accel, cap, plan_tau, plan_s, plan_v,
                  plan_a, plan_locked, plan_grid) -> int:
    """Grid point i + 1 of the plan from grid point i (the module's law of motion); returns 0."""
    h = STEP_S
    t_next = (i + 1) * h
    if plan_locked[i] != 0.0 and original_feasible(grid_index(i * h, size), size, g, speed,
                                                   accel, cap):
        j = grid_index(t_next, size)
        plan_tau[i + 1], plan_s[i + 1] = tau[j], s_o[j]
        plan_v[i + 1], plan_a[i + 1] = speed[j], accel[j]
        plan_locked[i + 1], plan_grid[i + 1] = 1.0, float(j)
        return 0
    s, v, a, tau_i = plan_s[i], plan_v[i], plan_a[i], plan_tau[i]
    j = grid_index(i * h, size)
    behind = s_o[j] - s
    # the cap here and where the governor will be once its braking has built up
    # (the jerk limit delays it by a_brake/j_max): a cap ahead is met in time
    ahead = arc_time(s_o, tau, size, s + v * g[G_LEAD_S])
    speed_cap = min(grid_interpolate(cap, tau_i, size), grid_interpolate(cap, ahead, size))
    v_des = min(max(speed[j] + g[G_CATCH_UP] * behind, 0.0), speed_cap)
    weight = 1.0 / (1.0 + (behind / g[G_FEEDFORWARD_M]) ** g[G_SQUARE])
    a_des = g[G_CATCH_UP_SPEED] * (v_des - v) + weight * accel[j]
    a_des = min(max(a_des, -g[G_BRAKE_MAX]), g[G_ACCEL_MAX])
    jerk_step = g[G_JERK_MAX] * h
    a_new = min(max(a_des, a - jerk_step), a + jerk_step)
    if v + 0.5 * h * (a + a_new) < 0.0:  # come to rest, never reverse
        a_new = -2.0 * v / h - a
    v_new = max(v + 0.5 * h * (a + a_new), 0.0)
    s_new = s + 0.5 * h * (v + v_new)
    plan_tau[i + 1] = arc_time(s_o, tau, size, s_new)
    plan_s[i + 1], plan_v[i + 1], plan_a[i + 1] = s_new, v_new, a_new
    plan_locked[i + 1], plan_grid[i + 1] = 0.0, -1.0
    lock_if_on(i + 1, size, g, tau, s_o, speed, accel, cap, plan_tau, plan_s, plan_v, plan_a,
               plan_locked, plan_grid)
    return 0


@kernel
def governor_advance(count: int, upto: int, g, tau, s_o, speed, accel, cap, heading, curvature,
                     plan_tau, plan_s, plan_v, plan_a, plan_locked, plan_grid, plan_heading,
                     plan_curv) -> int:
    """The plan extended from its ``count`` grid points to grid point ``upto``
    (included), with the path's heading and curvature at each τ reached;
    returns the new count."""
    size = len(tau)
    if count == 0:  # at rest (or the initial speed) at the start of the path
        plan_tau[0], plan_s[0], plan_v[0], plan_a[0] = 0.0, 0.0, g[G_V0], 0.0
        plan_locked[0], plan_grid[0] = 0.0, -1.0
        lock_if_on(0, size, g, tau, s_o, speed, accel, cap, plan_tau, plan_s, plan_v, plan_a,
                   plan_locked, plan_grid)
        plan_heading[0] = grid_interpolate(heading, plan_tau[0], size)
        plan_curv[0] = grid_interpolate(curvature, plan_tau[0], size)
        count = 1
    while count <= upto:
        governor_step(count - 1, size, g, tau, s_o, speed, accel, cap, plan_tau, plan_s, plan_v,
                      plan_a, plan_locked, plan_grid)
        plan_heading[count] = grid_interpolate(heading, plan_tau[count], size)
        plan_curv[count] = grid_interpolate(curvature, plan_tau[count], size)
        count += 1
    return count


def _advance_signature(numba):
    vector = numba.float64[::1]
    return (numba.int64, numba.int64) + (vector,) * 16


class ReferenceGovernor:
    """The re-timed reference of one scenario for one envelope (module docstring).
    Computed on the 10 ms grid, deterministically: the original's tables once
    (:class:`OriginalPath`), the plan up to the run's duration at once and
    further as far as it is asked, by :func:`governor_advance` (compiled by
    numba, or its pure-Python run with ``jit=False`` / ``HIL_NO_JIT=1``: the
    same values); per sample :meth:`point` is a look-up."""

    def __init__(self, reference: Callable[[float], Reference], duration_s: float,
                 envelope: ActuatorEnvelope, initial_speed_mps: float = 0.0,
                 initial_heading_rad: float = 0.0, params: GovernorParams | None = None,
                 *, jit: bool = True) -> None:
        if not (math.isfinite(duration_s) and duration_s > 0.0):
            raise ValueError(f"governor duration must be > 0 s, got {duration_s!r}")
        self.params = params or GovernorParams()
        self.limits = lim = GovernorLimits.of(envelope, self.params)
        self.path = path = OriginalPath(reference, duration_s + HORIZON_S, self.limits,
                                        initial_heading_rad, self.params, jit=jit)
        self.duration_s = float(duration_s)
        p = self.params
        g = [0.0] * G_SIZE
        g[G_ACCEL_MAX], g[G_BRAKE_MAX], g[G_JERK_MAX] = (
            lim.accel_max_mps2, lim.brake_max_mps2, lim.jerk_max_mps3)
        g[G_CATCH_UP], g[G_CATCH_UP_SPEED] = p.catch_up_gain, p.catch_up_speed_gain
        g[G_FEEDFORWARD_M] = p.feedforward_distance_m
        g[G_LEAD_S] = (p.brake_plan_share * lim.brake_max_mps2 / lim.jerk_max_mps3
                       + 1.0 / p.catch_up_speed_gain)
        g[G_SQUARE] = 2.0
        g[G_V0] = max(float(initial_speed_mps), 0.0)
        twin = compiled(governor_advance, _advance_signature) if jit else None
        self.compiled = twin is not None
        self._advance_kernel = twin if twin is not None else governor_advance
        original = (path.tau, path.s, path.speed, path.accel, path.cap, path.heading,
                    path.curvature)
        size = path.tau.size - 1  # the most grid points the plan reaches (_ensure's limit)
        # float64 arrays compiled, plain lists on the Python path
        self._g: Vector
        self._plan: tuple[Vector, ...]
        self._original: tuple[Vector, ...]
        if self.compiled:
            self._g = np.array(g, dtype=np.float64)
            self._original = tuple(np.ascontiguousarray(a, dtype=np.float64) for a in original)
            self._plan = tuple(np.zeros(size, dtype=np.float64) for _ in range(8))
        else:  # lists: Python floats index and compute fastest
            self._g = [float(x) for x in g]
            self._original = tuple(a.tolist() for a in original)
            self._plan = tuple([0.0] * size for _ in range(8))
        self._count = 0
        self._x_o, self._y_o = path.x.tolist(), path.y.tolist()
        # the governed reference at each grid point reached: x, y, θ, κ, σ, σ̇ (floats,
        # which the cyclic collector does not track; a PathPoint is made when asked)
        self._points: tuple[list[float], ...] = ([], [], [], [], [], [])
        self._ensure(int(round(self.duration_s / STEP_S)))

    # ---------------------------------------------------------------- stepping
    def _ensure(self, i: int) -> None:
        """The plan up to grid point i (at most the original's last but one)."""
        upto = min(i, self.path.tau.size - 2)
        if upto < self._count:
            return
        start = self._count
        self._count = self._advance_kernel(start, upto, self._g, *self._original, *self._plan)
        tau, _, v, a, _, grid, heading, curvature = (
            (x[start:self._count] if isinstance(x, list) else x[start:self._count].tolist())
            for x in self._plan)
        reference, x_o, y_o = self.path.reference, self._x_o, self._y_o
        xs, ys, headings, curvatures, speeds, accels = self._points
        for k in range(len(tau)):
            # exactly on the scenario's path: at τ itself, or where τ is the original's
            # grid point, the scenario there (the same call, made once)
            if grid[k] < 0.0:
                ref = reference(tau[k])
                xs.append(ref.x_m)
                ys.append(ref.y_m)
            else:
                xs.append(x_o[int(grid[k])])
                ys.append(y_o[int(grid[k])])
        headings += heading
        curvatures += curvature
        speeds += v
        accels += a

    def __deepcopy__(self, memo: dict) -> ReferenceGovernor:
        """A copy that extends its plan on its own (the node's warm-up steps a
        copy of the law); the original's tables are never written after they
        are built, so they are shared."""
        twin = copy.copy(self)
        memo[id(self)] = twin
        twin._plan = tuple(list(x) if isinstance(x, list) else x.copy() for x in self._plan)
        twin._points = tuple(list(column) for column in self._points)
        return twin

    @staticmethod
    def _grid(t_s: float) -> int:
        return max(int(math.floor(t_s / STEP_S + 1e-9)), 0)

    # ------------------------------------------------------------------ output
    def state_at(self, t_s: float) -> tuple[float, float, float, float, bool]:
        """(τ, s, v, a, locked) at t (the grid point at or before t)."""
        i = self._grid(t_s)
        if i >= self._count:
            self._ensure(i)
        i = min(i, self._count - 1)
        tau, s, v, a, locked = self._plan[:5]
        return float(tau[i]), float(s[i]), float(v[i]), float(a[i]), bool(locked[i])

    def point(self, t_s: float) -> PathPoint:
        """The governed reference at t with the path's geometry there."""
        i = self._grid(t_s)
        if i >= self._count:
            self._ensure(i)
        i = min(i, self._count - 1)
        xs, ys, headings, curvatures, speeds, accels = self._points
        return PathPoint(xs[i], ys[i], headings[i], curvatures[i], speeds[i], accels[i])

    def reference(self, t_s: float) -> Reference:
        """The governed reference as a :class:`Reference` (x, y and derivatives)."""
        pt = self.point(t_s)
        c, s = math.cos(pt.heading_rad), math.sin(pt.heading_rad)
        v, a, k = pt.speed_mps, pt.accel_mps2, pt.curvature_per_m
        return Reference(pt.x_m, pt.y_m, v * c, v * s, a * c - k * v * v * s, a * s + k * v * v * c)

    def rows(self, until_s: float | None = None) -> list[tuple[float, ...]]:
        """The governed run on its grid (:data:`ROW_COLUMNS`), t from 0 to ``until_s``
        (the run's duration by default)."""
        end = self.duration_s if until_s is None else float(until_s)
        n = int(round(end / STEP_S)) + 1
        out: list[tuple[float, ...]] = []
        cap, size = self._original[4], self.path.tau.size
        for i in range(n):
            t = i * STEP_S
            tau, s, v, a, locked = self.state_at(t)
            ref = self.reference(t)
            pt = self.point(t)
            out.append((t, ref.x_m, ref.y_m, ref.vx_mps, ref.vy_mps, ref.ax_mps2, ref.ay_mps2,
                        tau, s, v, a, pt.heading_rad, pt.curvature_per_m,
                        float(grid_interpolate(cap, tau, size)), float(locked)))
        return out


__all__ = [
    "PLAN_COLUMNS",
    "REFERENCE_COLUMNS",
    "ROW_COLUMNS",
    "STEP_S",
    "GovernorLimits",
    "GovernorParams",
    "ReferenceGovernor",
]
