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
"""
from __future__ import annotations

import math

import numpy as np

METRIC_KEYS = ("mte_le_m", "mte_psi_rad", "mci_t_n", "mci_delta_rad", "tst_t", "tst_delta", "ct_s")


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
    }
