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
"""
from __future__ import annotations

import math

import numpy as np

METRIC_KEYS = ("mte_le_m", "mte_psi_rad", "mci_t_n", "mci_delta_rad", "tst_t", "tst_delta", "ct_s",
               "delta_chatter_rad", "delta_max_step_rad")
CHATTER_FROM_S = 20.0  # first window start of delta_chatter_rad [s]
CHATTER_WINDOW_S = 1.0  # window length of delta_chatter_rad [s]
MAX_STEP_FROM_S = 10.0  # delta_max_step_rad counts the steps applied from here on [s]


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

    def mean_abs(arr: np.ndarray) -> float:
        return float(np.sum(np.abs(arr[window]) * w) / span)

    return {
        "mte_le_m": mean_abs(columns["distance_error_m"]),  # MTE-L_e (72) [m]
        "mte_psi_rad": mean_abs(wrap_angle(columns["heading_error_rad"])),  # MTE-ψ_e (72) [rad]
        "mci_t_n": mean_abs(columns["traction_n"]),  # MCI-T (72) [N]
        "mci_delta_rad": mean_abs(columns["steering_rad"]),  # MCI-δ (72) [rad]
        "tst_t": int(np.count_nonzero(flags["traction_sent"])),  # TST-T, whole run
        "tst_delta": int(np.count_nonzero(flags["steering_sent"])),  # TST-δ, whole run
        "ct_s": None if ct_s is None else float(ct_s),  # wall-clock [s] (None: not measured)
        # smoothness of the applied δ (ours): 1 s peak-to-peak from 20 s, largest step from 10 s [rad]
        "delta_chatter_rad": peak_to_peak_max(t, columns["steering_rad"]),
        "delta_max_step_rad": max_step(t, columns["steering_rad"]),
    }
