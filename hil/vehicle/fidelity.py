"""Does the emulated car turn like the car? The yaw rate of a run's ground
truth against opendbc's ``VehicleModel`` (openpilot's bicycle model of the
car, built from its CarParams) for the road-wheel angle the car applied.

    ratio = r_truth / VehicleModel(CP).yaw_rate(δ_applied · steerRatio, u, roll=0)

on the **quasi-steady** samples: over the preceding ``settle_s`` the applied δ
moved by at most ``delta_band_rad``, the speed by at most ``speed_band`` of
itself, and the predicted yaw rate is at least ``min_yaw_rate_radps`` (so
that the ratio is not noise). ``issue 22``'s fidelity target is a median
within 0.95-1.05 for both cars, at low speed too (docs/vehicle.md, "Low
speed").
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class QuasiSteady:
    settle_s: float = 0.5  # the window before a sample that must be steady [s]
    delta_band_rad: float = 2e-3  # largest change of the applied δ in it [rad]
    speed_band: float = 0.02  # largest change of u in it, relative [-]
    min_yaw_rate_radps: float = 0.005  # smallest predicted |r| taken [rad/s]


def vehicle_model(platform: str) -> tuple[Any, Any]:
    """(opendbc ``VehicleModel``, CarParams) of ``platform``."""
    from opendbc.car.vehicle_model import VehicleModel

    from hil.vehicle.carport import open_car_params

    cp, _ = open_car_params(platform)
    return VehicleModel(cp), cp


def yaw_rate_ratio(platform: str, t_s: np.ndarray, u_mps: np.ndarray, r_radps: np.ndarray,
                   delta_applied_rad: np.ndarray, window: QuasiSteady = QuasiSteady()
                   ) -> dict[str, Any]:
    """Median and range of r / r_VehicleModel over the quasi-steady samples,
    with their count and speed range (module docstring)."""
    vm, cp = vehicle_model(platform)
    t = np.asarray(t_s, dtype=float)
    u = np.asarray(u_mps, dtype=float)
    r = np.asarray(r_radps, dtype=float)
    d = np.asarray(delta_applied_rad, dtype=float)
    predicted = np.array([vm.yaw_rate(float(di) * cp.steerRatio, float(ui), 0.0)
                          for di, ui in zip(d, u)])
    steady = np.zeros(t.size, dtype=bool)
    start = 0
    for k in range(t.size):
        while t[k] - t[start] > window.settle_s + 1e-9:
            start += 1
        if t[k] - t[0] < window.settle_s - 1e-9:
            continue
        seg_d, seg_u = d[start:k + 1], u[start:k + 1]
        steady[k] = (np.ptp(seg_d) <= window.delta_band_rad
                     and np.ptp(seg_u) <= window.speed_band * max(abs(u[k]), 1e-9)
                     and abs(predicted[k]) >= window.min_yaw_rate_radps)
    ratio = r[steady] / predicted[steady]
    if ratio.size == 0:
        return {"samples": 0, "median": None, "min": None, "max": None,
                "speed_min_mps": None, "speed_max_mps": None}
    return {"samples": int(ratio.size), "median": float(np.median(ratio)),
            "min": float(ratio.min()), "max": float(ratio.max()),
            "speed_min_mps": float(u[steady].min()), "speed_max_mps": float(u[steady].max())}


__all__ = ["QuasiSteady", "vehicle_model", "yaw_rate_ratio"]
