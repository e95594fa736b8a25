"""The indices of (72) on hand-made arrays."""
from __future__ import annotations

import math

import numpy as np
import pytest

from simulation.metrics import METRIC_KEYS, compute_metrics, tracking_errors, wrap_angle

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
