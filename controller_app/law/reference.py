"""Reference trajectories (the virtual target of Section 4) as pure functions
of time returning :class:`Reference`, and the :class:`Scenario` bundle.

Scenarios
---------
``round``
    Section 6.1, 50 s: x_d = 15 + 10 sin(2πt/50) − 15 e^(−t),
    y_d = 15 − 10 cos(2πt/50); ψ(0) = 45°, every other state 0.
``sudden``
    (73), 100 s: x_d = 2t, y_d = 5 for t < 50 s else 15. This is a step, so
    Assumption 1 (C²) fails at t = 50 s. As the paper does, the step is fed
    as it is; its derivatives are those of each constant piece (ẏ_d = ÿ_d = 0
    everywhere, the Dirac at the jump is dropped). Same initial state as
    ``round``.
``sudden-smooth``
    The same lane change made C² (our addition, for comparison only): y_d
    moves from 5 to 15 m along a quintic smoothstep 10τ³ − 15τ⁴ + 6τ⁵ over
    [50, 50 + SMOOTH_TRANSITION_S] s, whose first and second derivatives
    vanish at both ends.
``round-smooth``, ``round-r60``
    Ours, for cars with real actuator limits (hil/vehicle/, docs/vehicle.md):
    the round's circle driven from rest on the circle, heading along it, the
    target ``lead`` metres ahead and speeding up as V(1 − e^(−t/τ)), so the
    demand stays within a car's acceleration (≤ V/τ) and steering-rate
    limits (the paper's entry asks 55 kN and 3 rad at t = 0). ``round-smooth``:
    R = 10 m, the paper's period 50 s (V = 1.26 m/s), lead 2 m, τ = 3 s, 50 s.
    ``round-r60``: R = 60 m (a curvature-steered Ford needs R ≥ 50 m), the
    same period (V = 7.54 m/s, 0.95 m/s² lateral), lead 5 m, τ = 5 s, two
    laps (100 s). Centre (0, R), vehicle at the origin heading +x at rest.
``lane-change``
    Ours (issue 22), a car's manoeuvre: a 3.5 m lane change to the left at
    15 m/s, C² (in fact C³) everywhere. The car starts at rest at the origin
    heading +x, as a car on a test track does, and the scenario itself brings
    it to speed: x_d = lead + ∫v, v(t) = V·S(t/T_a) (S(τ) = 10τ³ − 15τ⁴ + 6τ⁵,
    the minimum-jerk smoothstep), V = 15 m/s over T_a = 20 s (peak
    acceleration 1.41 m/s², jerk 0.22 m/s³: within both cars' ports, 2 m/s²),
    150 m; a straight run-up at V for 10 s (150 m) so the car is settled at
    speed; the lane change y_d = 3.5 m·S((t − 30 s)/6 s) over 6 s (90 m;
    peak lateral acceleration 0.56 m/s², lateral jerk 0.97 m/s³, heading
    4.2°, path curvature 0.0025 1/m and its rate 0.0043 1/m/s: 78 % of the
    Ford port's curvature-rate limit at 15 m/s, the tightest of the two cars);
    then 10 s straight in the new lane. 46 s, 540 m; lead 2 m (the target
    ahead of the car at t = 0, so ψ_d of (6) is defined).
CSV file
    A user trajectory. Either time samples (header ``t,x,y``: s, m, m) or
    waypoints (header ``x,y``: m, m; timed by chord length at a constant
    speed, ``waypoint_speed_mps``). x(t) and y(t) are natural cubic splines
    in time, hence C² (Assumption 1). Before the first and after the last
    sample the target holds the end point at rest. Lines starting with
    ``#`` are comments. The vehicle starts at the first point, at rest,
    heading along the initial tangent. Bad files raise
    :class:`ScenarioError` with the file and line.

Pure math (numpy + stdlib): no can, zenoh or clock imports.
"""
from __future__ import annotations

import bisect
import csv
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from controller_app.law.types import Reference
from hil.common.errors import UsageError

ROUND_PERIOD_S = 50.0  # 2π/ω of the round trajectory [s]
ROUND_RADIUS_M = 10.0  # circle radius [m]
SUDDEN_STEP_TIME_S = 50.0  # instant of the jump of (73) [s]
SMOOTH_TRANSITION_S = 4.0  # duration of the C² lane change of ``sudden-smooth`` [s]
PAPER_INITIAL_STATE = (0.0, 0.0, math.radians(45.0), 0.0, 0.0, 0.0)  # Section 6.1
DEFAULT_WAYPOINT_SPEED_MPS = 2.0  # target speed along CSV waypoints [m/s]


class ScenarioError(UsageError):
    """A reference / scenario cannot be built (bad CSV, unknown name)."""


@dataclass(frozen=True)
class Scenario:
    name: str
    duration_s: float  # simulated time [s]
    initial_state: tuple[float, ...]  # x, y, ψ, u, v, r (six)
    reference: Callable[[float], Reference] = field(repr=False)  # t [s] -> Reference


# ----------------------------------------------------------------- analytic
def round_reference(t_s: float) -> Reference:
    """Section 6.1: the circle of radius 10 m centred at (15, 15), entered from
    (0, 5) through the decaying term −15 e^(−t) (target speed 16.3 m/s at t=0)."""
    w = 2.0 * math.pi / ROUND_PERIOD_S  # ω [rad/s]
    s, c, e = math.sin(w * t_s), math.cos(w * t_s), math.exp(-t_s)
    R = ROUND_RADIUS_M
    return Reference(
        x_m=15.0 + R * s - 15.0 * e,
        y_m=15.0 - R * c,
        vx_mps=R * w * c + 15.0 * e,
        vy_mps=R * w * s,
        ax_mps2=-R * w * w * s - 15.0 * e,
        ay_mps2=R * w * w * c,
    )


def sudden_reference(t_s: float) -> Reference:
    """(73): x_d = 2t, y_d = 5 (t < 50 s) else 15; the step is fed as printed,
    with the derivatives of the constant pieces (0)."""
    y = 5.0 if t_s < SUDDEN_STEP_TIME_S else 15.0
    return Reference(2.0 * t_s, y, 2.0, 0.0, 0.0, 0.0)


def sudden_smooth_reference(t_s: float) -> Reference:
    """(73) with the jump replaced by a C² quintic smoothstep (our variant)."""
    tau = (t_s - SUDDEN_STEP_TIME_S) / SMOOTH_TRANSITION_S
    if tau <= 0.0:
        return Reference(2.0 * t_s, 5.0, 2.0, 0.0, 0.0, 0.0)
    if tau >= 1.0:
        return Reference(2.0 * t_s, 15.0, 2.0, 0.0, 0.0, 0.0)
    h = 10.0  # lane offset [m]
    d = SMOOTH_TRANSITION_S
    s = tau * tau * tau * (10.0 - 15.0 * tau + 6.0 * tau * tau)
    ds = 30.0 * tau * tau * (1.0 - tau) ** 2 / d
    dds = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau) / (d * d)
    return Reference(2.0 * t_s, 5.0 + h * s, 2.0, h * ds, 0.0, h * dds)


@dataclass(frozen=True)
class SmoothRoundReference:
    """The circle of radius R centred at (0, R) driven from the origin: arc
    length s(t) = lead + V (t − τ (1 − e^(−t/τ))), V = 2πR/period (C∞)."""

    radius_m: float  # R [m]
    period_s: float  # one lap at full speed [s]
    lead_m: float  # target ahead of the vehicle at t = 0, along the circle [m]
    tau_s: float  # speed-up time constant [s]

    def __call__(self, t_s: float) -> Reference:
        R = self.radius_m
        speed = 2.0 * math.pi * R / self.period_s  # V [m/s]
        e = math.exp(-t_s / self.tau_s)
        s = self.lead_m + speed * (t_s - self.tau_s * (1.0 - e))
        ds = speed * (1.0 - e)  # ṡ
        dds = speed / self.tau_s * e  # s̈
        theta = s / R
        c, si = math.cos(theta), math.sin(theta)
        return Reference(
            x_m=R * si,
            y_m=R - R * c,
            vx_mps=ds * c,
            vy_mps=ds * si,
            ax_mps2=dds * c - ds * ds * si / R,
            ay_mps2=dds * si + ds * ds * c / R,
        )


def smoothstep5(tau: float) -> tuple[float, float, float]:
    """S(τ) = 10τ³ − 15τ⁴ + 6τ⁵ on [0, 1] (0 before, 1 after) and its first two
    derivatives in τ: the minimum-jerk rest-to-rest profile."""
    if tau <= 0.0:
        return 0.0, 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0, 0.0
    return (tau ** 3 * (10.0 - 15.0 * tau + 6.0 * tau * tau),
            30.0 * tau * tau * (1.0 - tau) ** 2,
            60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau))


@dataclass(frozen=True)
class LaneChangeReference:
    """Accelerate from rest to ``speed_mps`` along +x, run up straight, change
    lanes by ``offset_m`` to the left, go on straight (module docstring)."""

    speed_mps: float = 15.0  # V, cruise speed [m/s]
    accel_time_s: float = 20.0  # T_a, rest to V [s]
    runup_s: float = 10.0  # straight at V before the lane change [s]
    change_time_s: float = 6.0  # T_lc, duration of the lane change [s]
    offset_m: float = 3.5  # lateral offset, + left [m]
    lead_m: float = 2.0  # target ahead of the car at t = 0 [m]

    @property
    def change_start_s(self) -> float:
        return self.accel_time_s + self.runup_s

    def __call__(self, t_s: float) -> Reference:
        V, Ta = self.speed_mps, self.accel_time_s
        if t_s < Ta:
            tau = max(t_s, 0.0) / Ta
            S, dS, _ = smoothstep5(tau)
            # ∫S = τ⁴ (2.5 − 3τ + τ²), times V·T_a
            x = self.lead_m + V * Ta * tau ** 4 * (2.5 - 3.0 * tau + tau * tau)
            vx, ax = V * S, V * dS / Ta
        else:
            x, vx, ax = self.lead_m + 0.5 * V * Ta + V * (t_s - Ta), V, 0.0
        T = self.change_time_s
        S, dS, ddS = smoothstep5((t_s - self.change_start_s) / T)
        h = self.offset_m
        return Reference(x, h * S, vx, h * dS / T, ax, h * ddS / (T * T))


LANE_CHANGE = LaneChangeReference()


# ------------------------------------------------------------------ splines
class NaturalCubicSpline:
    """Natural cubic spline through (t_i, y_i): C² in t, second derivative 0 at
    both ends. Scalar evaluation (bisect) for the 100 Hz loop."""

    def __init__(self, t: np.ndarray, y: np.ndarray) -> None:
        t = np.asarray(t, dtype=float)
        y = np.asarray(y, dtype=float)
        if t.ndim != 1 or t.shape != y.shape or t.size < 2:
            raise ValueError("spline needs two 1-D arrays of the same length >= 2")
        h = np.diff(t)
        if np.any(h <= 0.0):
            raise ValueError("spline knots must be strictly increasing")
        n = t.size
        m = np.zeros(n)  # second derivatives at the knots
        if n > 2:
            # tridiagonal system for m_1..m_{n-2} (m_0 = m_{n-1} = 0)
            lower = h[1:-1].copy()
            diag = 2.0 * (h[:-1] + h[1:])
            upper = h[1:-1].copy()
            rhs = 6.0 * (np.diff(y[1:]) / h[1:] - np.diff(y[:-1]) / h[:-1])
            # Thomas algorithm
            for i in range(1, n - 2):
                w = lower[i - 1] / diag[i - 1]
                diag[i] -= w * upper[i - 1]
                rhs[i] -= w * rhs[i - 1]
            sol = np.zeros(n - 2)
            sol[-1] = rhs[-1] / diag[-1]
            for i in range(n - 4, -1, -1):
                sol[i] = (rhs[i] - upper[i] * sol[i + 1]) / diag[i]
            m[1:-1] = sol
        self._t = t.tolist()
        self._y = y.tolist()
        self._m = m.tolist()
        self._h = h.tolist()

    @property
    def t_start(self) -> float:
        return self._t[0]

    @property
    def t_end(self) -> float:
        return self._t[-1]

    def __call__(self, t: float) -> tuple[float, float, float]:
        """(y, ẏ, ÿ) at t; outside the knots: the end value at rest."""
        ts = self._t
        if t <= ts[0]:
            return self._y[0], 0.0, 0.0
        if t >= ts[-1]:
            return self._y[-1], 0.0, 0.0
        i = bisect.bisect_right(ts, t) - 1
        h = self._h[i]
        a = (ts[i + 1] - t) / h
        b = (t - ts[i]) / h
        m0, m1 = self._m[i], self._m[i + 1]
        y0, y1 = self._y[i], self._y[i + 1]
        value = a * y0 + b * y1 + ((a ** 3 - a) * m0 + (b ** 3 - b) * m1) * h * h / 6.0
        slope = (y1 - y0) / h + (-(3.0 * a * a - 1.0) * m0 + (3.0 * b * b - 1.0) * m1) * h / 6.0
        curvature = a * m0 + b * m1
        return value, slope, curvature


@dataclass(frozen=True)
class SplineReference:
    """C² reference from two splines x(t), y(t); callable t -> Reference."""

    x_spline: NaturalCubicSpline
    y_spline: NaturalCubicSpline

    def __call__(self, t_s: float) -> Reference:
        x, vx, ax = self.x_spline(t_s)
        y, vy, ay = self.y_spline(t_s)
        return Reference(x, y, vx, vy, ax, ay)


def _read_csv(path: Path) -> tuple[list[str], np.ndarray]:
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(f"cannot read trajectory file {path}: {exc.strerror or exc}") from exc
    rows: list[tuple[int, list[str]]] = []
    for lineno, row in enumerate(csv.reader(text.splitlines()), start=1):
        if not row or not "".join(row).strip() or row[0].lstrip().startswith("#"):
            continue
        rows.append((lineno, [cell.strip() for cell in row]))
    if not rows:
        raise ScenarioError(f"{path}: empty trajectory file (expected a header 't,x,y' or 'x,y')")
    header_line, header = rows[0]
    header = [h.lower() for h in header]
    if header not in (["t", "x", "y"], ["x", "y"]):
        raise ScenarioError(f"{path}:{header_line}: header must be 't,x,y' (time samples, s, m, m) "
                             f"or 'x,y' (waypoints, m), got {','.join(rows[0][1])!r}")
    values = []
    for lineno, row in rows[1:]:
        if len(row) != len(header):
            raise ScenarioError(f"{path}:{lineno}: expected {len(header)} columns, got {len(row)}")
        try:
            numbers = [float(cell) for cell in row]
        except ValueError:
            raise ScenarioError(f"{path}:{lineno}: non-numeric value in {row!r}") from None
        if not all(math.isfinite(v) for v in numbers):
            raise ScenarioError(f"{path}:{lineno}: NaN or infinite value in {row!r}")
        values.append(numbers)
    if len(values) < 2:
        raise ScenarioError(f"{path}: need at least 2 data rows, got {len(values)}")
    return header, np.array(values)


def csv_scenario(path: str | Path, waypoint_speed_mps: float = DEFAULT_WAYPOINT_SPEED_MPS
                 ) -> Scenario:
    """A :class:`Scenario` from a CSV trajectory (see the module docstring)."""
    path = Path(path)
    if not (math.isfinite(waypoint_speed_mps) and waypoint_speed_mps > 0.0):
        raise ScenarioError(f"waypoint speed must be > 0 m/s, got {waypoint_speed_mps!r}")
    header, data = _read_csv(path)
    if header == ["t", "x", "y"]:
        t, x, y = data[:, 0], data[:, 1], data[:, 2]
        if t[0] < 0.0:
            raise ScenarioError(f"{path}: times must start at t >= 0 s, got {t[0]}")
        bad = np.nonzero(np.diff(t) <= 0.0)[0]
        if bad.size:
            raise ScenarioError(f"{path}: times must be strictly increasing "
                                 f"(data row {bad[0] + 2}: {t[bad[0] + 1]} after {t[bad[0]]})")
    else:
        x, y = data[:, 0], data[:, 1]
        chord = np.hypot(np.diff(x), np.diff(y))
        bad = np.nonzero(chord <= 1e-9)[0]
        if bad.size:
            raise ScenarioError(f"{path}: waypoints {bad[0] + 1} and {bad[0] + 2} coincide")
        t = np.concatenate(([0.0], np.cumsum(chord))) / waypoint_speed_mps
    reference = SplineReference(NaturalCubicSpline(t, x), NaturalCubicSpline(t, y))
    start = reference(float(t[0]) + 1e-9)
    moving = math.hypot(start.vx_mps, start.vy_mps) > 0
    heading = math.atan2(start.vy_mps, start.vx_mps) if moving else 0.0
    return Scenario(name=path.stem, duration_s=float(t[-1]),
                    initial_state=(float(x[0]), float(y[0]), heading, 0.0, 0.0, 0.0),
                    reference=reference)


SCENARIOS: dict[str, Scenario] = {
    "round": Scenario("round", 50.0, PAPER_INITIAL_STATE, round_reference),
    "sudden": Scenario("sudden", 100.0, PAPER_INITIAL_STATE, sudden_reference),
    "sudden-smooth": Scenario("sudden-smooth", 100.0, PAPER_INITIAL_STATE, sudden_smooth_reference),
    "round-smooth": Scenario("round-smooth", 50.0, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
                             SmoothRoundReference(ROUND_RADIUS_M, ROUND_PERIOD_S, 2.0, 3.0)),
    "round-r60": Scenario("round-r60", 100.0, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
                          SmoothRoundReference(60.0, ROUND_PERIOD_S, 5.0, 5.0)),
    "lane-change": Scenario("lane-change", LANE_CHANGE.change_start_s
                            + LANE_CHANGE.change_time_s + 10.0,
                            (0.0, 0.0, 0.0, 0.0, 0.0, 0.0), LANE_CHANGE),
}


def scenario_choices(csv: bool = True) -> str:
    """The built-in scenarios (and FILE.csv) as ``--scenario`` help lists them:
    from :data:`SCENARIOS`, so a new scenario shows in every subcommand."""
    return " | ".join([*SCENARIOS, *(["FILE.csv"] if csv else [])])


def get_scenario(name_or_csv_path: str | Path,
                 waypoint_speed_mps: float = DEFAULT_WAYPOINT_SPEED_MPS) -> Scenario:
    """A name of :data:`SCENARIOS` or a path to a CSV trajectory."""
    key = str(name_or_csv_path)
    if key in SCENARIOS:
        return SCENARIOS[key]
    if key.lower().endswith(".csv") or Path(key).is_file():
        return csv_scenario(key, waypoint_speed_mps)
    raise ScenarioError(f"unknown scenario {key!r}: use one of {', '.join(SCENARIOS)} "
                         "or the path of a CSV file")
