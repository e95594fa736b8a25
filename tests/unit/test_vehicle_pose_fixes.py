"""hil.vehicle.estimator: pose fixes (GNSS/INS) fused with dead reckoning by
the Kalman filter over (X, Y, ψ, b) of the module docstring: the update
against the filter's own equations, the drift a yaw-rate bias leaves within
the filter's 3σ, the χ² gate, refused values, and the slew bound of the
reported pose (what keeps consecutive states plausible for the controller)."""
from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("opendbc", reason="opendbc (the 'car' extra, Python >= 3.11, < 3.13) "
                    "is not installed")

from hil.vehicle.carport import open_car_params
from hil.vehicle.estimator import EstimatorParams, PoseEstimator

DT = 0.01


def _estimator(**overrides) -> PoseEstimator:
    _, port = open_car_params("TESLA_MODEL_3")
    return PoseEstimator(EstimatorParams.from_port(port, **overrides))


def _reference_covariance(params: EstimatorParams, steps: list[tuple[float, float, float]]
                          ) -> np.ndarray:
    """P after ``steps`` (dx, dy, ψ_mid) of DT from P0 = diag(0, 0, 0, σ_b0²): the
    docstring's F and Q written out again."""
    p = np.diag([0.0, 0.0, 0.0, params.pose_bias_initial_radps ** 2])
    for dx, dy, psi in steps:
        f = np.array([[1, 0, -dy, 0], [0, 1, dx, 0], [0, 0, 1, -DT], [0, 0, 0, 1.0]])
        c, s = math.cos(psi), math.sin(psi)
        along, cross = params.pose_along_noise ** 2, params.pose_cross_noise ** 2
        q = np.zeros((4, 4))
        q[0, 0] = c * c * along + s * s * cross
        q[1, 1] = s * s * along + c * c * cross
        q[0, 1] = q[1, 0] = c * s * (along - cross)
        q[2, 2], q[3, 3] = params.pose_heading_noise ** 2, params.pose_bias_walk ** 2
        p = f @ p @ f.T + q * DT
    return p


def test_a_fix_is_the_kalman_update_of_the_filters_model():
    est = _estimator()
    poses, steps = [], []
    for k in range(200):  # a left turn at 4 m/s
        e = est.step(k * DT, 4.0, 0.2, None, 0.05)
        if poses:
            steps.append((e.x_m - poses[-1][0], e.y_m - poses[-1][1],
                          0.5 * (e.psi_rad + poses[-1][2])))
        poses.append((e.x_m, e.y_m, e.psi_rad))
    p = _reference_covariance(est.params, steps)
    assert est.pose_cov == pytest.approx(p, rel=1e-9, abs=1e-15)
    fix = (poses[-1][0] + 0.03, poses[-1][1] - 0.02, poses[-1][2] + 0.004)
    sigma_p, sigma_h = 0.02, 0.005
    h = np.hstack([np.eye(3), np.zeros((3, 1))])
    r = np.diag([sigma_p ** 2, sigma_p ** 2, sigma_h ** 2])
    gain = p @ h.T @ np.linalg.inv(h @ p @ h.T + r)
    correction = gain @ (np.array(fix) - np.array(poses[-1]))
    assert est.fuse_pose_fix(1.99, *fix, sigma_p, sigma_h)
    assert (est.x, est.y, est.psi, est.bias) == pytest.approx(
        (poses[-1][0] + correction[0], poses[-1][1] + correction[1],
         poses[-1][2] + correction[2], correction[3]), rel=1e-12, abs=1e-15)
    i_kh = np.eye(4) - gain @ h
    assert est.pose_cov == pytest.approx(i_kh @ p @ i_kh.T + gain @ r @ gain.T,
                                         rel=1e-9, abs=1e-15)
    assert est.fixes == {"fused": 1, "gated": 0, "bad_value": 0}
    # the reported pose has not moved yet: the correction is released over the samples
    e = est.estimate()
    assert (e.x_m, e.y_m, e.psi_rad, e.source) == (*poses[-1], "fused")


def test_fixes_take_out_the_drift_of_a_yaw_rate_bias():
    """The documented drift case (0.1°/s bias, 60 s straight at 10 m/s: 31.4 m
    without fixes) with a fix of the true pose every sample: the error stays
    within the filter's own 3σ, and b converges to the bias."""
    est = _estimator()
    bias = math.radians(0.1)
    for k in range(6001):
        t = k * DT
        e = est.step(t, 10.0, bias, None, 0.0)
        if k:
            assert est.fuse_pose_fix(t, 10.0 * t, 0.0, 0.0, 0.01, 0.003)
    sigma = np.sqrt(np.diag(est.pose_cov))
    e = est.estimate()
    assert abs(e.y_m) <= 3.0 * sigma[1] and abs(e.psi_rad) <= 3.0 * sigma[2]
    assert abs(est.bias - bias) <= 3.0 * sigma[3]
    assert abs(e.r_radps) <= 3.0 * sigma[3]  # the reported yaw rate is the bias-free one
    assert est.fixes["fused"] == 6000


def test_the_gate_and_bad_values_refuse_a_fix_and_change_nothing():
    est = _estimator()
    for k in range(300):
        est.step(k * DT, 5.0, 0.0, None, 0.0)
        if k:
            est.fuse_pose_fix(k * DT, 5.0 * k * DT, 0.0, 0.0, 0.01, 0.003)
    before = (est.estimate(), est.pose_cov.copy(), est.bias)
    assert not est.fuse_pose_fix(2.99, 5.0 * 2.99 + 1.0, 0.0, 0.0, 0.01, 0.003)  # 1 m off
    for bad in ((float("nan"), 0.0, 0.0, 0.01, 0.003), (0.0, 0.0, float("inf"), 0.01, 0.003),
                (0.0, 0.0, 0.0, 0.0, 0.003), (0.0, 0.0, 0.0, 0.01, -1.0)):
        assert not est.fuse_pose_fix(2.99, *bad)
    after = (est.estimate(), est.pose_cov, est.bias)
    assert after[0] == before[0] and np.array_equal(after[1], before[1]) \
        and after[2] == before[2]
    assert est.fixes["gated"] == 1 and est.fixes["bad_value"] == 4


def test_the_reported_pose_follows_a_large_correction_within_the_slew_bound():
    """30 s of dead reckoning with a yaw-rate bias (0.79 m of cross-track at
    2 m/s), then a fix: the filter corrects at once, the reported pose at most
    fix_slew_m / fix_slew_rad per sample beyond dead reckoning's own step,
    until it is the filter's (0.79 m at 2 mm a sample: 393 samples)."""
    est = _estimator()
    bias = math.radians(0.05)
    for k in range(3001):
        est.step(k * DT, 2.0, bias, None, 0.0)
    t0 = 3000 * DT
    assert est.fuse_pose_fix(t0, 2.0 * t0, 0.0, 0.0, 0.01, 0.003)
    lag = est._lag.copy()
    assert abs(lag[1]) > 100 * est.params.fix_slew_m  # a correction of metres
    slew = np.array([est.params.fix_slew_m, est.params.fix_slew_m, est.params.fix_slew_rad])
    reported = np.array(est.estimate()[1:4])
    filtered = np.array((est.x, est.y, est.psi))
    for k in range(1, 1001):
        e = est.step(t0 + k * DT, 2.0, bias, None, 0.0)
        now, now_filtered = np.array(e[1:4]), np.array((est.x, est.y, est.psi))
        assert np.all(np.abs((now - reported) - (now_filtered - filtered)) <= slew + 1e-12)
        reported, filtered = now, now_filtered
    assert np.array_equal(est._lag, np.zeros(3))
    assert tuple(est.estimate()[1:4]) == (est.x, est.y, est.psi)


def test_an_exact_external_pose_is_reported_at_once_and_taken_as_certain():
    """set_external_pose (a pose known exactly) in the middle of a slewed
    correction: the reported pose is the given one, its variances 0."""
    est = _estimator()
    bias = math.radians(0.05)
    for k in range(3001):
        est.step(k * DT, 2.0, bias, None, 0.0)
    assert est.fuse_pose_fix(30.0, 60.0, 0.0, 0.0, 0.01, 0.003)
    assert np.any(est._lag != 0.0)
    est.set_external_pose(30.0, 60.5, 0.25, 0.01)
    e = est.estimate()
    assert (e.x_m, e.y_m, e.psi_rad, e.source) == (60.5, 0.25, 0.01, "external")
    assert np.all(est.pose_cov[:3, :] == 0.0) and np.all(est.pose_cov[:, :3] == 0.0)
    assert est.pose_cov[3, 3] > 0.0  # the bias stays uncertain
