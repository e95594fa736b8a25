"""Issue 22's figures of a car run, from the emulated car's ground truth.

Pure numpy (no can, no clock). The paper's MTE-L_e (72) is the distance to
the scenario's reference *point* at each instant; a car that lags its
timing by a second on the right path scores badly there, so the path-frame
errors are computed as well, against the **path** itself (the scenario's
reference traced over the run and beyond, as a fine polyline):

* cross-track: signed distance of the car's CG from the path, left + ;
* along-track: arc length of the car's projection on the path minus the
  arc length of the reference point at that instant (car ahead +), against
  the scenario's timing and, where the run has one, against the re-timed
  reference (``reference_retimed.csv``'s ``s_m``);
* heading against the path's tangent at the projection.

Means are over t >= ``start_s`` (5 s, as (72)), sample-weighted like
``hil.simulation.metrics``. The road-wheel angle's peak-to-peak is taken over
every **steady** 1 s window: [t, t + 1 s) with t >= ``start_s`` where, over
[t − 1 s, t + 1 s), the (re-timed) reference's speed and curvature stay
within ``steady_band`` (1 %) of their values at t.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from controller_app.law.types import Reference

POLYLINE_STEP_S = 0.005  # the path polyline's time step [s]
STEADY_BAND = 0.01  # relative band of speed and curvature in a steady window [-]


def path_polyline(reference: Callable[[float], Reference], end_s: float,
                  step_s: float = POLYLINE_STEP_S) -> dict[str, np.ndarray]:
    """The reference traced at ``step_s`` up to ``end_s``: x, y, cumulative arc
    length s, and the time of each vertex (duplicate vertices dropped)."""
    t = np.arange(int(math.ceil(end_s / step_s)) + 1) * step_s
    pts = np.array([(r.x_m, r.y_m) for r in map(reference, t)])
    seg = np.hypot(*np.diff(pts, axis=0).T)
    s = np.concatenate(([0.0], np.cumsum(seg)))
    keep = np.concatenate(([True], seg > 1e-12))
    return {"t": t[keep], "x": pts[keep, 0], "y": pts[keep, 1], "s": s[keep]}


def project(path: dict[str, np.ndarray], x: np.ndarray, y: np.ndarray,
            search: int = 400, first_within_s: float = 5.0) -> dict[str, np.ndarray]:
    """Nearest point of the polyline for each (x, y), searched around the previous
    sample's segment (a car does not jump along its path; the first sample among
    the vertices of the path's first ``first_within_s``, so that a later lap
    passing the start is not taken): signed cross-track (left of the path's
    direction +), arc length and tangent heading there."""
    px, py, ps = path["x"], path["y"], path["s"]
    nseg = px.size - 1
    first_hi = int(min(max(int(np.searchsorted(path["t"], first_within_s)), 1), nseg))
    cross = np.empty(x.size)
    arc = np.empty(x.size)
    heading = np.empty(x.size)
    i0 = 0
    first = True
    for k in range(x.size):
        lo, hi = (0, first_hi) if first else (max(i0 - search, 0), min(i0 + search, nseg))
        ax, ay = px[lo:hi], py[lo:hi]
        bx, by = px[lo + 1:hi + 1], py[lo + 1:hi + 1]
        dx, dy = bx - ax, by - ay
        length_sq = dx * dx + dy * dy
        lam = np.clip(((x[k] - ax) * dx + (y[k] - ay) * dy) / length_sq, 0.0, 1.0)
        qx, qy = ax + lam * dx, ay + lam * dy
        dist_sq = (x[k] - qx) ** 2 + (y[k] - qy) ** 2
        j = int(np.argmin(dist_sq))
        i0 = lo + j
        first = False
        side = dx[j] * (y[k] - ay[j]) - dy[j] * (x[k] - ax[j])
        cross[k] = math.copysign(math.sqrt(dist_sq[j]), side)
        arc[k] = ps[i0] + lam[j] * math.sqrt(length_sq[j])
        heading[k] = math.atan2(dy[j], dx[j])
    return {"cross": cross, "arc": arc, "heading": heading}


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _weights(t: np.ndarray) -> np.ndarray:
    dt = np.diff(t)
    return np.append(dt, dt[-1])


def steady_windows(t: np.ndarray, speed: np.ndarray, curvature: np.ndarray, start_s: float,
                   band: float = STEADY_BAND, window_s: float = 1.0) -> list[tuple[int, int]]:
    """(first, end) sample indices of the steady windows (module docstring)."""
    out = []
    half_dt = 0.5 * float(np.median(np.diff(t)))
    for i in np.flatnonzero(t >= start_s):
        lo = np.searchsorted(t, t[i] - window_s - half_dt)
        end = np.searchsorted(t, t[i] + window_s - half_dt)
        if end >= t.size:
            break
        v0, k0 = speed[i], curvature[i]
        if v0 <= 0.0:
            continue
        if (np.all(np.abs(speed[lo:end] - v0) <= band * abs(v0))
                and np.all(np.abs(curvature[lo:end] - k0) <= band * max(abs(k0), 1e-3))):
            out.append((int(i), int(np.searchsorted(t, t[i] + window_s - half_dt))))
    return out


def car_run_indices(t_s: np.ndarray, truth: dict[str, np.ndarray], reference: Callable[[float],
                    Reference], ref_x: np.ndarray, ref_y: np.ndarray,
                    retimed: dict[str, np.ndarray] | None = None, start_s: float = 5.0
                    ) -> dict[str, Any]:
    """The figures of one run: ``truth`` has x_m, y_m, psi_rad, steering_applied_rad
    at the samples ``t_s``; ``ref_x``/``ref_y`` the scenario's reference point
    at them; ``retimed`` the run's re-timed reference table (t_s, s_m, speed_mps,
    curvature_per_m), if any."""
    t = np.asarray(t_s, dtype=float)
    end = float(t[-1]) + 20.0
    path = path_polyline(reference, end)
    proj = project(path, truth["x_m"], truth["y_m"])
    ref_arc = np.interp(t, path["t"], path["s"])  # the reference point is the path at t
    window = t >= start_s
    w = _weights(t)[window]
    span = float(np.sum(w))

    def mean(a: np.ndarray) -> float:
        return float(np.sum(a[window] * w) / span)

    le = np.hypot(truth["x_m"] - ref_x, truth["y_m"] - ref_y)
    cross = proj["cross"]
    along = proj["arc"] - ref_arc
    heading = _wrap(truth["psi_rad"] - proj["heading"])
    out: dict[str, Any] = {
        "mte_le_m": mean(le),
        "cross_track_mean_m": mean(np.abs(cross)),
        "cross_track_max_m": float(np.max(np.abs(cross[window]))),
        "along_track_mean_m": mean(np.abs(along)),
        "along_track_signed_mean_m": mean(along),
        "heading_tangent_mean_rad": mean(np.abs(heading)),
    }
    delta = np.asarray(truth["steering_applied_rad"], dtype=float)
    if retimed is not None:
        s_g = np.interp(t, retimed["t_s"], retimed["s_m"])
        # the re-timed reference's arc on the polyline: its s is the scenario's own
        # arc length (the trapezoid of its speed), the polyline's up to the chords
        along_g = proj["arc"] - np.interp(s_g, _governor_to_polyline(path, reference), path["s"])
        out["along_track_retimed_mean_m"] = mean(np.abs(along_g))
        speed = np.interp(t, retimed["t_s"], retimed["speed_mps"])
        curvature = np.interp(t, retimed["t_s"], retimed["curvature_per_m"])
    else:
        refs = [reference(float(tt)) for tt in t]
        speed = np.array([math.hypot(r.vx_mps, r.vy_mps) for r in refs])
        with np.errstate(divide="ignore", invalid="ignore"):
            curvature = np.array([(r.vx_mps * r.ay_mps2 - r.vy_mps * r.ax_mps2)
                                  / max(math.hypot(r.vx_mps, r.vy_mps), 1e-6) ** 3 for r in refs])
    windows = steady_windows(t, speed, curvature, start_s)
    out["steady_windows"] = len(windows)
    out["steer_p2p_steady_max_rad"] = (max(float(np.ptp(delta[a:b])) for a, b in windows)
                                      if windows else None)
    return out


def _governor_to_polyline(path: dict[str, np.ndarray], reference: Callable[[float], Reference]
                          ) -> np.ndarray:
    """The governor's arc length (trapezoid of the reference's speed) at the
    polyline's vertices, to map one onto the other."""
    t = path["t"]
    speed = np.array([math.hypot(r.vx_mps, r.vy_mps) for r in map(reference, t)])
    s = np.concatenate(([0.0], np.cumsum(0.5 * np.diff(t) * (speed[1:] + speed[:-1]))))
    return s


def link_and_clamps(samples: dict[str, np.ndarray], clamps: dict[str, Any]) -> dict[str, Any]:
    """Command frames of the law against the periodic link (two per sample), and
    the port's clamps as shares of its command frames."""
    n = int(samples["t_s"].size)
    frames = int(np.count_nonzero(samples["traction_sent"])
                 + np.count_nonzero(samples["steering_sent"]))
    out = {"command_frames": frames, "periodic_frames": 2 * n,
           "command_share": frames / (2 * n) if n else None}
    if clamps:
        out["steering_clamped_share"] = (clamps["steering_clamped"]
                                         / max(clamps["steering_frames"], 1))
        out["accel_clamped_share"] = clamps["accel_clamped"] / max(clamps["accel_frames"], 1)
    return out




def replay_law(samples: dict[str, np.ndarray], law: Any, reference: Callable[[float], Reference]
               ) -> dict[str, Any]:
    """The law of a run fed the states its controller decoded (``samples.csv``),
    sample by sample: what differs from the run's record ({} when the controller
    process ran exactly this law on exactly these inputs: outputs and trigger
    decisions are a pure function of them, whatever the timing of the run)."""
    from controller_app.law.types import Measurement

    names = ("x_m", "y_m", "psi_rad", "u_mps", "v_mps", "r_radps")
    for k in range(samples["t_s"].size):
        t = float(samples["t_s"][k])
        out = law.step(t, Measurement(*(float(samples[n][k]) for n in names)), reference(t))
        got = (out.traction_n, out.steering_rad, bool(out.traction_sent), bool(out.steering_sent))
        want = (float(samples["traction_law_n"][k]), float(samples["steering_law_rad"][k]),
                bool(samples["traction_sent"][k]), bool(samples["steering_sent"][k]))
        if got != want:
            return {"sample": k, "t_s": t, "replayed": got, "recorded": want}
    return {}


__all__ = ["car_run_indices", "link_and_clamps", "path_polyline", "project", "replay_law",
           "steady_windows"]
