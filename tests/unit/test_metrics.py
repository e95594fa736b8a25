"""The indices of (72) on hand-made arrays."""
from __future__ import annotations

import math

import numpy as np
import pytest

from hil.simulation.metrics import (
    METRIC_KEYS,
    compute_metrics,
    peak_to_peak_max,
    tracking_errors,
    wrap_angle,
)

T = np.arange(5000) * 0.01  # 50 s at 0.01 s


def metrics_of(le=None, psi=None, traction=None, steering=None, tsent=None, ssent=None, **kw):
    zeros = np.zeros_like(T)
    return compute_metrics(T, zeros if le is None else le, zeros if psi is None else psi,
                           zeros if traction is None else traction,
                           zeros if steering is None else steering,
                           np.zeros(T.shape, bool) if tsent is None else tsent,
                           np.zeros(T.shape, bool) if ssent is None else ssent, **kw)


def test_keys_and_ct():
    m = metrics_of(ct_s=1.5)
    assert set(METRIC_KEYS) <= set(m)
    assert m["ct_s"] == 1.5
    assert metrics_of()["ct_s"] is None


def test_means_from_5_s_ignore_the_start():
    le = np.where(T < 5.0, 1000.0, 2.0)  # a huge start-up transient is bypassed
    traction = np.where(T < 5.0, -1e5, -800.0)  # |T|
    m = metrics_of(le=le, traction=traction)
    assert m["mte_le_m"] == pytest.approx(2.0)
    assert m["mci_t_n"] == pytest.approx(800.0)


def test_ramp_by_hand():
    # L_e = t: left rectangles over t_k = 5.00 .. 49.99, each 0.01 s, divided by 45 s
    m = metrics_of(le=T.copy(), steering=-0.1 * np.ones_like(T))
    assert m["mte_le_m"] == pytest.approx((5.0 + 49.99) / 2.0, rel=1e-12)
    assert m["mci_delta_rad"] == pytest.approx(0.1)


def test_heading_error_is_wrapped_and_absolute():
    psi = np.where(T < 25.0, 2 * math.pi + 0.1, -0.3)
    m = metrics_of(psi=psi)
    assert m["mte_psi_rad"] == pytest.approx((20.0 * 0.1 + 25.0 * 0.3) / 45.0, rel=1e-9)


def test_transmission_counts_cover_the_whole_run():
    tsent = np.zeros(T.shape, bool)
    tsent[[0, 3, 400, 4999]] = True  # two before 5 s: still counted
    ssent = np.ones(T.shape, bool)
    m = metrics_of(tsent=tsent, ssent=ssent)
    assert (m["tst_t"], m["tst_delta"]) == (4, 5000)


def test_other_start():
    m = metrics_of(le=T.copy(), start_s=0.0)
    assert m["mte_le_m"] == pytest.approx(49.99 / 2.0, rel=1e-12)


@pytest.mark.parametrize("bad", ["length", "nan", "late_start", "order", "short"])
def test_bad_input_is_a_clear_error(bad):
    le = np.zeros_like(T)
    t = T
    start = 5.0
    if bad == "length":
        le = le[:-1]
    elif bad == "nan":
        le[10] = np.nan
    elif bad == "late_start":
        start = 60.0
    elif bad == "order":
        t = T[::-1].copy()
    elif bad == "short":
        t, le = T[:1], le[:1]
    n = t.size
    with pytest.raises(ValueError):
        compute_metrics(t, le, np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n, bool),
                        np.zeros(n, bool), start_s=start)


def test_tracking_errors_by_hand():
    le, psi_e = tracking_errors(np.array([0.0, 0.0, 3.0]), np.array([0.0, 0.0, 4.0]),
                                np.array([math.pi / 4, math.pi / 4, 2 * math.pi]),
                                np.array([1.0, 0.0, 0.0]), np.array([1.0, 5.0, 0.0]))
    assert le == pytest.approx([math.sqrt(2), 5.0, 5.0])
    # x_e = 0, y_e > 0: ψ_d = π/2 (atan2, not the π of (6) as printed)
    assert psi_e == pytest.approx([0.0, math.pi / 4 - math.pi / 2,
                                   wrap_angle(2 * math.pi - math.atan2(-4.0, -3.0))])
    assert np.all(np.abs(psi_e) <= math.pi)


# ------------------------------------------------ smoothness of the applied δ
def test_chatter_is_the_largest_1_s_peak_to_peak_from_20_s():
    steering = np.zeros_like(T)
    steering[T < 19.995] = 1.0  # before 20 s: not counted (held until t = 20.00 s)
    steering[2500] = 0.1  # t = 25.00 s
    steering[2600] = -0.03  # t = 26.00 s: exactly 1 s later, not in the same window
    m = metrics_of(steering=steering)
    assert m["delta_chatter_rad"] == 0.1  # [25.00, 26.00) holds 0.1 and 0.0


def test_chatter_window_holds_the_samples_up_to_1_s_later():
    steering = np.zeros_like(T)
    steering[2500] = 0.1  # t = 25.00 s
    steering[2599] = -0.03  # t = 25.99 s: inside [25.00, 26.00)
    assert metrics_of(steering=steering)["delta_chatter_rad"] == pytest.approx(0.13, abs=1e-15)
    steering = np.zeros_like(T)
    steering[-1] = 0.25  # the last sample alone at the end of the run still counts
    assert metrics_of(steering=steering)["delta_chatter_rad"] == 0.25
    assert metrics_of()["delta_chatter_rad"] == 0.0


def test_chatter_windows_go_by_time_when_samples_are_missing():
    """A HIL run that lost samples: the window is 1 s of time, not 100 rows."""
    keep = np.ones(T.shape, bool)
    keep[2550:2590] = False  # 0.4 s lost
    t = T[keep]
    steering = np.zeros_like(t)
    steering[np.searchsorted(t, 25.0)] = 0.1
    steering[np.searchsorted(t, 25.99)] = -0.03
    steering[np.searchsorted(t, 26.3)] = -0.5  # 1.3 s after 25.0, 0.31 s after 25.99
    zeros = np.zeros_like(t)
    m = compute_metrics(t, zeros, zeros, zeros, steering, zeros.astype(bool), zeros.astype(bool))
    assert m["delta_chatter_rad"] == pytest.approx(0.5, abs=1e-15)  # [25.99, 26.99): −0.03 .. −0.5


def test_max_step_counts_the_steps_applied_from_10_s():
    steering = np.zeros_like(T)
    steering[999:] = 0.5  # step at t = 9.99 s: before 10 s, not counted
    steering[1000:] = 0.52  # step applied at t = 10.00 s: counted
    steering[3000:] = 0.51
    m = metrics_of(steering=steering)
    assert m["delta_max_step_rad"] == pytest.approx(0.02, abs=1e-15)
    assert metrics_of()["delta_max_step_rad"] == 0.0


def test_smoothness_indices_are_none_when_the_run_is_too_short():
    t = T[T < 15.0]
    zeros = np.zeros_like(t)
    steering = np.where(t >= 12.0, -0.2, 0.0)
    m = compute_metrics(t, zeros, zeros, zeros, steering, zeros.astype(bool), zeros.astype(bool))
    assert m["delta_chatter_rad"] is None
    assert m["delta_max_step_rad"] == 0.2
    t = T[T < 9.0]
    zeros = np.zeros_like(t)
    m = compute_metrics(t, zeros, zeros, zeros, zeros, zeros.astype(bool), zeros.astype(bool))
    assert m["delta_chatter_rad"] is None and m["delta_max_step_rad"] is None


def test_peak_to_peak_matches_a_brute_force_count():
    """The sparse-table range reduction against the definition, on random data with gaps."""
    rng = np.random.default_rng(12)
    for _ in range(50):
        n = int(rng.integers(2, 300))
        t = np.cumsum(rng.choice([0.01, 0.02, 0.05], size=n))
        v = rng.normal(size=n)
        start, window = float(rng.uniform(0.0, t[-1])), float(rng.uniform(0.005, 1.5))
        half_dt = 0.5 * float(np.median(np.diff(t)))
        expected = max(
            float(np.ptp(v[(t >= t[i]) & (t < t[i] + window - half_dt) | (np.arange(n) == i)]))
            for i in range(n) if t[i] >= start)
        assert peak_to_peak_max(t, v, start, window) == expected
