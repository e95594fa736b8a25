"""The performance indices of (72), as a pure function of sampled arrays.

(72), with the paper's lower limit of 5 s ("to bypass the overshoot at the
initial stage") and the end of the run T_end (50 s for the round trajectory,
100 s for (73)):

    MTE-L_e = ∫ L_e dt / (T_end − 5)      MTE-ψ_e = ∫ |ψ_e| dt / (T_end − 5)
    MCI-T   = ∫ |T| dt / (T_end − 5)      MCI-δ   = ∫ |δ| dt / (T_end − 5)

The integrals are taken over the samples with t >= start_s, each sample
weighted by its interval to the next sample (left rectangles: exact for the
zero-order-held commands). TST-T and TST-δ count the transmissions of each
channel over the whole run (Table 3's RDC counts 5000 = every 0.01 s sample
of 50 s). ``ct_s`` is the closed loop's wall-clock time, measured by the
caller. Used by ``hil sim`` and by the HIL run on data decoded from the bus.

Two smoothness indices of the applied steering (ours, issue 12; not in the paper):

    delta_chatter_rad  = max over windows [t_i, t_i + 1 s), t_i ≥ 20 s, of
                         max δ − min δ of the samples in the window
    delta_max_step_rad = max |δ_k − δ_(k−1)| over the samples with t_k ≥ 10 s

The window holds the samples t_i ≤ t_j < t_i + 1 s − dt/2 (dt: the median
sample interval, so float rounding of t cannot add a sample): with the
commands zero-order held that is the applied δ over [t_i, t_i + 1 s). Windows
start at every sample from 20 s on; those that reach past the end hold fewer
samples. ``None`` when the run has no sample at or after 20 s (10 s).

Path-frame errors (ours, issue 22; docs/simulation.md "Path frame"): at each
sample, against the reference's path around the reference point p_d = (x_d,
y_d): its tangent θ_d = atan2(ẏ_d, ẋ_d) (the direction of ẍ_d, ÿ_d where the
target is at rest, else the last defined tangent) and its curvature κ, so
that the cross-track error e_n is the distance to the path, the along-track
error e_s the arc length from p_d to the vehicle's projection on it (+ ahead)
and e_ψ the heading against the path's tangent there (:func:`path_frame_errors`).
Unlike ψ_e of (6), e_ψ does not flip when the vehicle reaches or passes p_d.
Indices from 5 s as (72): ``cross_track_mean_m`` = ∫ |e_n| dt / (T_end − 5),
``cross_track_max_m`` = max |e_n|, ``along_track_mean_m`` = ∫ |e_s| dt / (…),
``along_track_bias_m`` = ∫ e_s dt / (…) (negative: behind),
``heading_path_mean_rad`` = ∫ |e_ψ| dt / (…).

The divergence verdict (:func:`divergence_verdict`): a run has lost the path at
the first instant t ≥ 5 s at which the distance error L_e passes
:data:`DIVERGENCE_BOUND_M` and stays above it for :data:`DIVERGENCE_HOLD_S`.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from hil.common.transmissions import CommandTransmissions

METRIC_KEYS = ("mte_le_m", "mte_psi_rad", "mci_t_n", "mci_delta_rad", "tst_t", "tst_delta", "ct_s",
               "delta_chatter_rad", "delta_max_step_rad")
CHATTER_FROM_S = 20.0  # first window start of delta_chatter_rad [s]
CHATTER_WINDOW_S = 1.0  # window length of delta_chatter_rad [s]
MAX_STEP_FROM_S = 10.0  # delta_max_step_rad counts the steps applied from here on [s]
#: the path-frame indices (ours, issue 22), in every metrics dict beside METRIC_KEYS
PATH_METRIC_KEYS = ("cross_track_mean_m", "cross_track_max_m", "along_track_mean_m",
                    "along_track_bias_m", "heading_path_mean_rad")
#: the indices computed again against a re-timed reference, and their names there
RETIMED_KEYS = {"mte_le_m": "mte_le_retimed_m", "mte_psi_rad": "mte_psi_retimed_rad",
                "cross_track_mean_m": "cross_track_mean_retimed_m",
                "cross_track_max_m": "cross_track_max_retimed_m",
                "along_track_mean_m": "along_track_mean_retimed_m",
                "along_track_bias_m": "along_track_bias_retimed_m",
                "heading_path_mean_rad": "heading_path_mean_retimed_rad"}
# The car has lost the path when L_e stays above 10 m for 3 s (docs/simulation.md
# "Divergence"): 10 m is about three lanes of 3.5 m, far past any lane change,
# and the paper's own step (73) of 10 m is bounded by it; 3 s is longer than
# any transient above 10 m of the paper's laws on its scenarios (RDC: 0.6 s
# after the step of (73)) or of et-acc on the car chain (1.2 s).
DIVERGENCE_BOUND_M = 10.0  # [m]
DIVERGENCE_HOLD_S = 3.0  # [s]
DIVERGENCE_FROM_S = 5.0  # the verdict ignores the start-up, as (72) does [s]
# below this the target is at rest and its velocity has no direction [m/s], [m/s²]
_AT_REST_MPS = 1e-9
_NO_ACCEL_MPS2 = 1e-9
# below this target speed its path's curvature is taken as 0 (the cross product of
# velocity and acceleration over |v|³ loses its digits towards rest) [m/s]
CURVATURE_MIN_SPEED_MPS = 1e-3


def wrap_angle(angle_rad: np.ndarray) -> np.ndarray:
    """Wrap to [−π, π)."""
    return (np.asarray(angle_rad, dtype=float) + math.pi) % (2.0 * math.pi) - math.pi


def tracking_errors(x_m: np.ndarray, y_m: np.ndarray, psi_rad: np.ndarray,
                    x_d_m: np.ndarray, y_d_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Geometric errors of Section 4: L_e = sqrt(x_e² + y_e²) and
    ψ_e = ψ − ψ_d with ψ_d = atan2(y_e, x_e) ((6) read as atan2), wrapped."""
    x_e = np.asarray(x_d_m, dtype=float) - np.asarray(x_m, dtype=float)
    y_e = np.asarray(y_d_m, dtype=float) - np.asarray(y_m, dtype=float)
    distance_error_m = np.hypot(x_e, y_e)
    heading_error_rad = wrap_angle(np.asarray(psi_rad, dtype=float) - np.arctan2(y_e, x_e))
    return distance_error_m, heading_error_rad


def peak_to_peak_max(t_s: np.ndarray, values: np.ndarray, from_s: float = CHATTER_FROM_S,
                     window_s: float = CHATTER_WINDOW_S) -> float | None:
    """Largest max − min of ``values`` over the windows [t_i, t_i + window_s),
    t_i ≥ from_s (module docstring); ``t_s`` strictly increasing, at least 2
    samples. None if no sample is at or after ``from_s``."""
    starts = np.flatnonzero(t_s >= from_s)
    if starts.size == 0:
        return None
    half_dt = 0.5 * float(np.median(np.diff(t_s)))
    ends = np.searchsorted(t_s, t_s[starts] + (window_s - half_dt), side="left")
    ends = np.maximum(ends, starts + 1)  # a window holds at least its first sample
    high = _range_reduce(values, starts, ends, np.maximum)
    low = _range_reduce(values, starts, ends, np.minimum)
    return float(np.max(high - low))


def _range_reduce(values: np.ndarray, starts: np.ndarray, ends: np.ndarray, op) -> np.ndarray:
    """op-reduction (np.maximum / np.minimum) of values[starts[q]:ends[q]] for
    every q (non-empty ranges), by a sparse table: level k holds the
    reduction over 2**k consecutive samples; a range of length n is covered by
    the two (overlapping) blocks of the largest 2**k ≤ n at its two ends."""
    lengths = ends - starts
    levels = [np.asarray(values, dtype=float)]
    while 2 ** len(levels) <= int(lengths.max()):
        half = 2 ** (len(levels) - 1)
        prev = levels[-1]
        levels.append(op(prev[:-half], prev[half:]))
    k = np.floor(np.log2(lengths)).astype(int)
    out = np.empty(starts.size)
    for level in np.unique(k):
        sel = k == level
        table = levels[level]
        out[sel] = op(table[starts[sel]], table[ends[sel] - 2 ** level])
    return out


def max_step(t_s: np.ndarray, values: np.ndarray, from_s: float = MAX_STEP_FROM_S) -> float | None:
    """Largest |values_k − values_(k−1)| over the samples k ≥ 1 with t_k ≥ from_s;
    None if there is none."""
    later = np.flatnonzero(t_s[1:] >= from_s) + 1
    if later.size == 0:
        return None
    return float(np.max(np.abs(values[later] - values[later - 1])))


def compute_metrics(t_s, distance_error_m, heading_error_rad, traction_n, steering_rad,
                    traction_sent, steering_sent, start_s: float = 5.0,
                    ct_s: float | None = None) -> dict[str, float | int | None]:
    """Indices of (72) from sampled arrays (all of the same length, t strictly
    increasing). Raises ValueError on mismatched lengths, non-finite values,
    or no sample at or after ``start_s``."""
    t = np.asarray(t_s, dtype=float)
    columns = {
        "distance_error_m": np.asarray(distance_error_m, dtype=float),
        "heading_error_rad": np.asarray(heading_error_rad, dtype=float),
        "traction_n": np.asarray(traction_n, dtype=float),
        "steering_rad": np.asarray(steering_rad, dtype=float),
    }
    flags = {"traction_sent": np.asarray(traction_sent), "steering_sent": np.asarray(steering_sent)}
    if t.ndim != 1 or t.size < 2:
        raise ValueError("compute_metrics needs at least 2 samples in a 1-D t_s")
    for name, arr in {**columns, **flags}.items():
        if arr.shape != t.shape:
            raise ValueError(f"compute_metrics: {name} has shape {arr.shape}, t_s has {t.shape}")
    for name, arr in {"t_s": t, **columns}.items():
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"compute_metrics: {name} contains NaN or infinite values")
    dt = np.diff(t)
    if np.any(dt <= 0.0):
        raise ValueError("compute_metrics: t_s must be strictly increasing")
    weights = np.append(dt, dt[-1])  # left rectangles; the last sample holds one interval
    window = t >= start_s
    if not np.any(window):
        raise ValueError(f"compute_metrics: no sample at or after start_s={start_s} s "
                         f"(run ends at {t[-1]} s)")
    w = weights[window]
    span = float(np.sum(w))
    sent = CommandTransmissions.from_samples(t, flags["traction_sent"], flags["steering_sent"])

    def mean_abs(arr: np.ndarray) -> float:
        return float(np.sum(np.abs(arr[window]) * w) / span)

    return {
        "mte_le_m": mean_abs(columns["distance_error_m"]),  # MTE-L_e (72) [m]
        "mte_psi_rad": mean_abs(wrap_angle(columns["heading_error_rad"])),  # MTE-ψ_e (72) [rad]
        "mci_t_n": mean_abs(columns["traction_n"]),  # MCI-T (72) [N]
        "mci_delta_rad": mean_abs(columns["steering_rad"]),  # MCI-δ (72) [rad]
        # TST-T, TST-δ over the whole run: the law's transmissions (hil.common.transmissions)
        "tst_t": sent.tst("traction"),
        "tst_delta": sent.tst("steering"),
        "ct_s": None if ct_s is None else float(ct_s),  # wall-clock [s] (None: not measured)
        # smoothness of the applied δ (ours): 1 s peak-to-peak from 20 s, largest step
        # from 10 s [rad]
        "delta_chatter_rad": peak_to_peak_max(t, columns["steering_rad"]),
        "delta_max_step_rad": max_step(t, columns["steering_rad"]),
    }


def path_tangent(vx_d_mps, vy_d_mps, ax_d_mps2=None, ay_d_mps2=None) -> np.ndarray:
    """θ_d of every sample: the direction of (ẋ_d, ẏ_d); where the target is at
    rest, the direction of (ẍ_d, ÿ_d) (where a target starts from rest, the
    limit of the velocity's direction); where neither is defined, the last
    tangent before (the first one after, at the start; 0 if there is none)."""
    vx = np.asarray(vx_d_mps, dtype=float)
    vy = np.asarray(vy_d_mps, dtype=float)
    theta = np.arctan2(vy, vx)
    defined = np.hypot(vx, vy) > _AT_REST_MPS
    if ax_d_mps2 is not None and ay_d_mps2 is not None:
        ax = np.asarray(ax_d_mps2, dtype=float)
        ay = np.asarray(ay_d_mps2, dtype=float)
        by_accel = ~defined & (np.hypot(ax, ay) > _NO_ACCEL_MPS2)
        theta = np.where(by_accel, np.arctan2(ay, ax), theta)
        defined = defined | by_accel
    if defined.all():
        return theta
    if not defined.any():
        return np.zeros_like(theta)
    index = np.where(defined, np.arange(theta.size), 0)
    np.maximum.accumulate(index, out=index)  # the last defined sample at or before
    index[:np.argmax(defined)] = np.argmax(defined)  # before the first: the first
    return theta[index]


def path_curvature(vx_d_mps, vy_d_mps, ax_d_mps2, ay_d_mps2) -> np.ndarray:
    """κ = (ẋ_d ÿ_d − ẏ_d ẍ_d) / |v_d|³ of the reference's path [1/m], + turning
    left; 0 where the target moves slower than :data:`CURVATURE_MIN_SPEED_MPS`
    (its path has no usable curvature there)."""
    vx = np.asarray(vx_d_mps, dtype=float)
    vy = np.asarray(vy_d_mps, dtype=float)
    speed = np.hypot(vx, vy)
    moving = speed >= CURVATURE_MIN_SPEED_MPS
    cross = vx * np.asarray(ay_d_mps2, dtype=float) - vy * np.asarray(ax_d_mps2, dtype=float)
    return np.where(moving, cross / np.where(moving, speed, 1.0) ** 3, 0.0)


def path_frame_errors(x_m, y_m, psi_rad, x_d_m, y_d_m, vx_d_mps, vy_d_mps,
                      ax_d_mps2=None, ay_d_mps2=None, theta_rad=None
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(e_s, e_n, e_ψ): along-track (+ ahead), cross-track (+ left) and heading
    errors of the vehicle against the reference's path around the reference
    point: its tangent θ_d and curvature κ (the osculating circle; a straight
    line where κ = 0), so that e_n is the signed distance to the path and e_s
    the arc length from the reference point to the vehicle's projection on it,
    exact on arcs and straights (docs/simulation.md "Path frame")::

        ξ = t̂·(p − p_d), η = n̂·(p − p_d)             (t̂ = (cos θ_d, sin θ_d), n̂ ⟂ left)
        φ = atan2(κ ξ, 1 − κ η)                       (the arc's angle to the projection)
        e_s = φ / κ   (ξ where κ = 0)
        e_n = (2 η − κ (ξ² + η²)) / (1 + √((κ ξ)² + (1 − κ η)²))
        e_ψ = wrap(ψ − θ_d − φ)                       (the tangent at the projection)

    Without accelerations, κ = 0: the tangent line at the reference point.
    ``theta_rad``: θ_d already known (:func:`path_tangent` of a longer series
    that these samples are part of: its fill of undefined tangents)."""
    theta = path_tangent(vx_d_mps, vy_d_mps, ax_d_mps2, ay_d_mps2) if theta_rad is None \
        else np.asarray(theta_rad, dtype=float)
    dx = np.asarray(x_m, dtype=float) - np.asarray(x_d_m, dtype=float)
    dy = np.asarray(y_m, dtype=float) - np.asarray(y_d_m, dtype=float)
    c, s = np.cos(theta), np.sin(theta)
    xi = c * dx + s * dy
    eta = -s * dx + c * dy
    if ax_d_mps2 is None or ay_d_mps2 is None:
        kappa = np.zeros_like(xi)
    else:
        kappa = path_curvature(vx_d_mps, vy_d_mps, ax_d_mps2, ay_d_mps2)
    phi = np.arctan2(kappa * xi, 1.0 - kappa * eta)
    curved = kappa != 0.0
    along = np.where(curved, phi / np.where(curved, kappa, 1.0), xi)
    # 1/κ − sign(κ)·ρ written without the cancellation of two radii
    cross = (2.0 * eta - kappa * (xi * xi + eta * eta)) / (
        1.0 + np.hypot(kappa * xi, 1.0 - kappa * eta))
    heading = wrap_angle(np.asarray(psi_rad, dtype=float) - theta - phi)
    return along, cross, heading


def _window(t_s: np.ndarray, start_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The samples at or after ``start_s`` and their left-rectangle weights."""
    t = np.asarray(t_s, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise ValueError("path indices need at least 2 samples in a 1-D t_s")
    dt = np.diff(t)
    if np.any(dt <= 0.0) or not np.all(np.isfinite(t)):
        raise ValueError("path indices: t_s must be finite and strictly increasing")
    window = t >= start_s
    if not np.any(window):
        raise ValueError(f"path indices: no sample at or after start_s={start_s} s "
                         f"(run ends at {t[-1]} s)")
    return window, np.append(dt, dt[-1])[window]


def path_metrics(t_s, along_m, cross_m, heading_rad, start_s: float = 5.0
                 ) -> dict[str, float]:
    """The path-frame indices (:data:`PATH_METRIC_KEYS`) from 5 s, as (72)
    integrates: left rectangles over the samples with t ≥ start_s."""
    window, w = _window(t_s, start_s)
    arrays = {"along": np.asarray(along_m, dtype=float),
              "cross": np.asarray(cross_m, dtype=float),
              "heading": wrap_angle(heading_rad)}
    for name, arr in arrays.items():
        if arr.shape != np.shape(t_s):
            raise ValueError(f"path indices: {name} has shape {arr.shape}, t_s has "
                             f"{np.shape(t_s)}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"path indices: {name} contains NaN or infinite values")
    span = float(np.sum(w))

    def mean(arr: np.ndarray) -> float:
        return float(np.sum(arr[window] * w) / span)

    return {
        "cross_track_mean_m": mean(np.abs(arrays["cross"])),  # ∫|e_n| / (T_end − 5) [m]
        "cross_track_max_m": float(np.max(np.abs(arrays["cross"][window]))),  # [m]
        "along_track_mean_m": mean(np.abs(arrays["along"])),  # ∫|e_s| / (…) [m]
        "along_track_bias_m": mean(arrays["along"]),  # ∫e_s / (…), negative: behind [m]
        "heading_path_mean_rad": mean(np.abs(arrays["heading"])),  # ∫|e_ψ| / (…) [rad]
    }


def reference_table_columns(reference: Any) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
    """A reference table's times and its x, y, ẋ, ẏ, ẍ, ÿ columns (the
    missing derivatives as central differences, :func:`reference_samples`)."""
    table_t = np.asarray(reference["t_s"], dtype=float)
    if table_t.ndim != 1 or table_t.size < 2 or np.any(np.diff(table_t) <= 0.0):
        raise ValueError("a reference table needs at least 2 rows with strictly increasing t_s")
    x = np.asarray(reference["x_m"], dtype=float)
    y = np.asarray(reference["y_m"], dtype=float)
    vx = np.asarray(reference["vx_mps"], dtype=float) if "vx_mps" in reference \
        else np.gradient(x, table_t)
    vy = np.asarray(reference["vy_mps"], dtype=float) if "vy_mps" in reference \
        else np.gradient(y, table_t)
    ax = np.asarray(reference["ax_mps2"], dtype=float) if "ax_mps2" in reference \
        else np.gradient(vx, table_t)
    ay = np.asarray(reference["ay_mps2"], dtype=float) if "ay_mps2" in reference \
        else np.gradient(vy, table_t)
    return table_t, (x, y, vx, vy, ax, ay)


def reference_samples(t_s, reference) -> np.ndarray:
    """(n, 6) x_d, y_d, ẋ_d, ẏ_d, ẍ_d, ÿ_d at ``t_s`` from ``reference``: a
    callable t -> Reference (any 6-sequence), or a table (mapping of arrays)
    with ``t_s``, ``x_m``, ``y_m`` and optionally ``vx_mps``, ``vy_mps``,
    ``ax_mps2``, ``ay_mps2`` (a re-timed reference as a run folder keeps it):
    linear interpolation at ``t_s``, the end values held outside the table's
    times; velocities missing from the table are the central differences of
    x, y (np.gradient), accelerations those of the velocities."""
    t = np.asarray(t_s, dtype=float)
    if callable(reference):
        out = np.array([tuple(reference(float(tk)))[:6] for tk in t], dtype=float)
        return out.reshape(t.size, 6)
    table_t, table_columns = reference_table_columns(reference)
    columns = [np.interp(t, table_t, c) for c in table_columns]
    out = np.column_stack(columns)
    if not np.all(np.isfinite(out)):
        raise ValueError("a reference table contains NaN or infinite values")
    return out


def tracking_indices(t_s, x_m, y_m, psi_rad, reference_6: np.ndarray,
                     start_s: float = 5.0) -> dict[str, float]:
    """MTE-L_e and MTE-ψ_e of (72) and the path-frame indices of the vehicle
    (x, y, ψ at ``t_s``) against ``reference_6`` ((n, 6) as
    :func:`reference_samples` returns)."""
    ref = np.asarray(reference_6, dtype=float)
    window, w = _window(t_s, start_s)
    le, pe = tracking_errors(x_m, y_m, psi_rad, ref[:, 0], ref[:, 1])
    span = float(np.sum(w))
    out = {"mte_le_m": float(np.sum(le[window] * w) / span),
           "mte_psi_rad": float(np.sum(np.abs(pe[window]) * w) / span)}
    along, cross, heading = path_frame_errors(x_m, y_m, psi_rad, *ref.T)
    out.update(path_metrics(t_s, along, cross, heading, start_s))
    return out


def retimed_indices(t_s, x_m, y_m, psi_rad, reference, start_s: float = 5.0
                    ) -> dict[str, float]:
    """:func:`tracking_indices` against a re-timed reference (callable or table,
    :func:`reference_samples`), under the names of :data:`RETIMED_KEYS`."""
    indices = tracking_indices(t_s, x_m, y_m, psi_rad, reference_samples(t_s, reference),
                               start_s)
    return {RETIMED_KEYS[key]: value for key, value in indices.items()}


def divergence_verdict(t_s, distance_error_m, bound_m: float = DIVERGENCE_BOUND_M,
                       hold_s: float = DIVERGENCE_HOLD_S,
                       from_s: float = DIVERGENCE_FROM_S) -> dict[str, float | None]:
    """Whether the run lost the path: ``diverged_at_s`` is the first sample
    t ≥ ``from_s`` at which L_e > ``bound_m`` and from which it stays above it
    for at least ``hold_s`` (the samples t .. t + hold_s all above, by time;
    a stretch the end of the run cuts shorter does not count); None if there is
    none. Also the bound, the hold, the largest L_e from ``from_s`` and the
    time above the bound from ``from_s``. NaN or infinite L_e counts as above
    the bound (a state that left the numbers has left the path)."""
    t = np.asarray(t_s, dtype=float)
    le = np.asarray(distance_error_m, dtype=float)
    if t.shape != le.shape or t.ndim != 1:
        raise ValueError(f"divergence_verdict: t_s {t.shape} and L_e {le.shape} differ")
    verdict: dict[str, float | None] = {
        "diverged_at_s": None, "bound_m": float(bound_m), "hold_s": float(hold_s),
        "from_s": float(from_s), "max_distance_error_m": None, "above_bound_s": 0.0}
    window = t >= from_s
    if t.size < 2 or not np.any(window):
        return verdict
    above = ~(le <= bound_m)  # NaN is above
    finite = le[window][np.isfinite(le[window])]
    verdict["max_distance_error_m"] = float(np.max(finite)) if finite.size else None
    weights = np.append(np.diff(t), np.diff(t)[-1])
    verdict["above_bound_s"] = float(np.sum(weights[window & above]))
    # stretches of consecutive samples above the bound, from from_s on
    flags = (window & above).astype(np.int8)
    edges = np.diff(np.concatenate(([0], flags, [0])))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1)  # one past the last sample of the stretch
    for first, stop in zip(starts, ends):
        # the stretch covers [t_first, t_stop): each sample holds to the next one,
        # the last sample of the run one interval (as the indices weigh it)
        covered_until = t[stop] if stop < t.size else t[-1] + weights[-1]
        if covered_until - t[first] >= hold_s - 1e-9:
            verdict["diverged_at_s"] = float(t[first])
            break
    return verdict


def divergence_message(verdict: dict) -> str:
    """One line for a run that lost the path (``diverged_at_s`` set): the
    WARNING ``hil run`` and ``hil sim`` print."""
    largest = verdict.get("max_distance_error_m")
    return (f"diverged: the distance error L_e against the {verdict.get('reference', 'scenario')}"
            f" reference passed {verdict['bound_m']:g} m at t = {verdict['diverged_at_s']:.2f} s "
            f"and stayed above it for {verdict['hold_s']:g} s or more"
            + (f" (largest {largest:.3g} m" if largest is not None else " (")
            + f", {verdict['above_bound_s']:.1f} s above the bound from "
              f"{verdict['from_s']:g} s); the car lost the path")
