"""ET-ACC-smooth stays bounded on plants the law was not tuned for: mass, yaw
inertia and cornering stiffnesses ±20 % (one at a time, and all four at
once), the law's parameters unchanged.

Bounded means: no divergence, and once the target is acquired (round from
20 s; sudden in [20, 50) s and from 70 s, i.e. 20 s after the 10 m jump) the
vehicle follows it: L_e ≤ 0.5 m, |ψ_e| ≤ 0.5 rad, |δ| ≤ 0.5 rad (model (5)
is a small-angle tyre model), and the command moves by at most the
variant's Δ per sample after 10 s. These are envelopes of "still tracking",
far outside the nominal figures (L_e ≈ 0.06 m); the indices of the perturbed
plants against the targets are a table in docs/controller.md
(``hil study smooth-targets robustness``)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from controller_app.law import make_controller, make_params
from controller_app.law.reference import get_scenario
from hil.simulation.simulator import simulate
from plant_emulator.model import VehicleParams

FIELDS = ("mass_kg", "yaw_inertia_kgm2", "cornering_front_npr", "cornering_rear_npr")
NOMINAL = VehicleParams()
GRID = [(f"{name}x{factor}", {name: getattr(NOMINAL, name) * factor})
        for name in FIELDS for factor in (0.8, 1.2)]
GRID += [(f"all x{factor}", {name: getattr(NOMINAL, name) * factor for name in FIELDS})
         for factor in (0.8, 1.2)]
STEP = make_params("et-acc-smooth").smooth.steer_step_max_rad
ROUNDING = 1e-15  # (held ± Δ) − held in floats: within a few ulp of |δ| ≤ 1 rad

@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["round", "sudden"])
@pytest.mark.parametrize("label, change", GRID, ids=[g[0] for g in GRID])
def test_bounded_under_perturbed_plant(scenario, label, change):
    plant = dataclasses.replace(NOMINAL, **change)
    res = simulate(make_controller("et-acc-smooth"), get_scenario(scenario), params=plant)
    t = res.t_s
    tracking = (t >= 20.0) if scenario == "round" else (((t >= 20.0) & (t < 50.0)) | (t >= 70.0))
    assert np.max(res.distance_error_m[tracking]) <= 0.5, label
    assert np.max(np.abs(res.heading_error_rad[tracking])) <= 0.5, label
    assert np.max(np.abs(res.steering_rad[tracking])) <= 0.5, label
    assert np.max(np.abs(np.diff(res.steering_rad))[t[1:] >= 10.0]) <= STEP + ROUNDING, label
