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
integration); τ follows from s through the original's s(τ) table.

The table of the governed run (:meth:`ReferenceGovernor.rows`, :data:`ROW_COLUMNS`)
is what the run folder keeps: ``reference_retimed.csv`` (t, x, y and their
derivatives, :data:`REFERENCE_COLUMNS`) and ``reference_governor.csv`` (the
scenario time τ reached, the arc length, speed, acceleration, heading,
curvature, the speed cap and whether it is locked, :data:`PLAN_COLUMNS`).
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from controller_app.law.envelope import ActuatorEnvelope, curvature_rate_limit
from controller_app.law.pathframe import TANGENT_SPEED_MPS, PathPoint
from controller_app.law.types import Reference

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
    def of(cls, env: ActuatorEnvelope, p: GovernorParams) -> "GovernorLimits":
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
    σ(τ), tangential acceleration, heading, curvature, and the speed cap."""

    def __init__(self, reference: Callable[[float], Reference], end_s: float,
                 limits: GovernorLimits, initial_heading_rad: float, p: GovernorParams) -> None:
        self.reference = reference
        n = int(math.ceil(end_s / STEP_S)) + 1
        self.tau = np.arange(n) * STEP_S
        refs = [reference(float(t)) for t in self.tau]
        vx = np.array([r.vx_mps for r in refs])
        vy = np.array([r.vy_mps for r in refs])
        ax = np.array([r.ax_mps2 for r in refs])
        ay = np.array([r.ay_mps2 for r in refs])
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
        self.s_list = self.s.tolist()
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
        for i in range(n - 2, -1, -1):
            reach = math.sqrt(cap[i + 1] ** 2 + 2.0 * brake * (self.s[i + 1] - self.s[i]))
            if reach < cap[i]:
                cap[i] = reach
        self.cap = cap

    def index(self, t_s: float) -> int:
        return min(max(int(round(t_s / STEP_S)), 0), self.tau.size - 1)

    def tau_at(self, s_m: float) -> float:
        """The first original time at which the arc length reaches s (linear)."""
        s = self.s_list
        if s_m <= s[0]:
            return 0.0
        if s_m >= s[-1]:
            return float(self.tau[-1])
        i = bisect.bisect_left(s, s_m)  # s[i-1] < s_m <= s[i]
        s0, s1 = s[i - 1], s[i]
        frac = (s_m - s0) / (s1 - s0) if s1 > s0 else 1.0
        return float(self.tau[i - 1] + frac * STEP_S)

    def interpolate(self, values: np.ndarray, tau_s: float) -> float:
        x = tau_s / STEP_S
        i = min(max(int(math.floor(x)), 0), self.tau.size - 2)
        frac = min(max(x - i, 0.0), 1.0)
        return float(values[i] + frac * (values[i + 1] - values[i]))


def _fill(values: np.ndarray, first: float) -> np.ndarray:
    """NaN replaced by the previous finite value (``first`` before any)."""
    out = values.copy()
    last = first
    for i in range(out.size):
        if math.isnan(out[i]):
            out[i] = last
        else:
            last = out[i]
    # before the first finite value: the first finite value (a path starting at rest)
    finite = np.nonzero(~np.isnan(values))[0]
    if finite.size:
        out[:finite[0]] = values[finite[0]]
    return out


class ReferenceGovernor:
    """The re-timed reference of one scenario for one envelope (module docstring).
    Computed on the 10 ms grid as far as it is asked, deterministically."""

    def __init__(self, reference: Callable[[float], Reference], duration_s: float,
                 envelope: ActuatorEnvelope, initial_speed_mps: float = 0.0,
                 initial_heading_rad: float = 0.0, params: GovernorParams | None = None) -> None:
        if not (math.isfinite(duration_s) and duration_s > 0.0):
            raise ValueError(f"governor duration must be > 0 s, got {duration_s!r}")
        self.params = params or GovernorParams()
        self.limits = GovernorLimits.of(envelope, self.params)
        self.path = OriginalPath(reference, duration_s + HORIZON_S, self.limits,
                                 initial_heading_rad, self.params)
        self.duration_s = float(duration_s)
        v0 = max(float(initial_speed_mps), 0.0)
        # state on the grid: τ, s, v, a, locked
        self._tau = [0.0]
        self._s = [0.0]
        self._v = [v0]
        self._a = [0.0]
        self._locked = [False]
        self._maybe_lock(0)

    # ---------------------------------------------------------------- stepping
    def _feasible(self, i: int) -> bool:
        """The original can be followed from grid point i to i + 1."""
        path, lim = self.path, self.limits
        if i + 1 >= path.tau.size:
            return False
        a0, a1 = path.accel[i], path.accel[i + 1]
        dv = path.speed[i + 1] - path.speed[i]  # a speed step (a CSV's start) is no acceleration
        return (-lim.brake_max_mps2 <= a1 <= lim.accel_max_mps2
                and -lim.brake_max_mps2 * STEP_S - 1e-9 <= dv <= lim.accel_max_mps2 * STEP_S + 1e-9
                and abs(a1 - a0) <= lim.jerk_max_mps3 * STEP_S + 1e-12
                and path.speed[i + 1] <= path.cap[i + 1] + 1e-9)

    def _maybe_lock(self, i: int) -> None:
        path = self.path
        j = path.index(i * STEP_S)
        if (abs(self._s[i] - path.s[j]) < LOCK_DS_M and abs(self._v[i] - path.speed[j]) < LOCK_DV_MPS
                and abs(self._a[i] - path.accel[j]) < LOCK_DA_MPS2 and self._feasible(j)):
            self._tau[i], self._s[i] = float(path.tau[j]), float(path.s[j])
            self._v[i], self._a[i] = float(path.speed[j]), float(path.accel[j])
            self._locked[i] = True

    def _step(self) -> None:
        i = len(self._tau) - 1
        path, lim, p = self.path, self.limits, self.params
        h = STEP_S
        t_next = (i + 1) * h
        if self._locked[i] and self._feasible(path.index(i * h)):
            j = path.index(t_next)
            self._tau.append(float(path.tau[j]))
            self._s.append(float(path.s[j]))
            self._v.append(float(path.speed[j]))
            self._a.append(float(path.accel[j]))
            self._locked.append(True)
            return
        s, v, a, tau = self._s[i], self._v[i], self._a[i], self._tau[i]
        j = path.index(i * h)
        behind = float(path.s[j]) - s
        # the cap here and where the governor will be once its braking has built up
        # (the jerk limit delays it by a_brake/j_max): a cap ahead is met in time
        lead_s = p.brake_plan_share * lim.brake_max_mps2 / lim.jerk_max_mps3 + 1.0 / p.catch_up_speed_gain
        ahead = path.tau_at(s + v * lead_s)
        cap = min(path.interpolate(path.cap, tau), path.interpolate(path.cap, ahead))
        v_des = min(max(float(path.speed[j]) + p.catch_up_gain * behind, 0.0), cap)
        weight = 1.0 / (1.0 + (behind / p.feedforward_distance_m) ** 2)
        a_des = p.catch_up_speed_gain * (v_des - v) + weight * float(path.accel[j])
        a_des = min(max(a_des, -lim.brake_max_mps2), lim.accel_max_mps2)
        jerk_step = lim.jerk_max_mps3 * h
        a_new = min(max(a_des, a - jerk_step), a + jerk_step)
        if v + 0.5 * h * (a + a_new) < 0.0:  # come to rest, never reverse
            a_new = -2.0 * v / h - a
        v_new = max(v + 0.5 * h * (a + a_new), 0.0)
        s_new = s + 0.5 * h * (v + v_new)
        self._tau.append(path.tau_at(s_new))
        self._s.append(s_new)
        self._v.append(v_new)
        self._a.append(a_new)
        self._locked.append(False)
        self._maybe_lock(i + 1)

    def _ensure(self, i: int) -> None:
        limit = self.path.tau.size - 2
        while len(self._tau) <= min(i, limit):
            self._step()

    # ------------------------------------------------------------------ output
    def state_at(self, t_s: float) -> tuple[float, float, float, float, bool]:
        """(τ, s, v, a, locked) at t (the grid point at or before t)."""
        i = max(int(math.floor(t_s / STEP_S + 1e-9)), 0)
        self._ensure(i)
        i = min(i, len(self._tau) - 1)
        return self._tau[i], self._s[i], self._v[i], self._a[i], self._locked[i]

    def point(self, t_s: float) -> PathPoint:
        """The governed reference at t with the path's geometry there."""
        tau, _, v, a, _ = self.state_at(t_s)
        path = self.path
        ref = path.reference(tau)  # exactly on the scenario's path
        return PathPoint(ref.x_m, ref.y_m, path.interpolate(path.heading, tau),
                         path.interpolate(path.curvature, tau), v, a)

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
        out = []
        for i in range(n):
            t = i * STEP_S
            tau, s, v, a, locked = self.state_at(t)
            ref = self.reference(t)
            pt = self.point(t)
            out.append((t, ref.x_m, ref.y_m, ref.vx_mps, ref.vy_mps, ref.ax_mps2, ref.ay_mps2,
                        tau, s, v, a, pt.heading_rad, pt.curvature_per_m,
                        self.path.interpolate(self.path.cap, tau), float(locked)))
        return out


__all__ = ["GovernorLimits", "GovernorParams", "PLAN_COLUMNS", "REFERENCE_COLUMNS", "ROW_COLUMNS",
           "ReferenceGovernor", "STEP_S"]
