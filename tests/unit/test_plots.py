"""Figures: every PNG is written; NN panels only when the internals exist."""
from __future__ import annotations

import math

import numpy as np
import pytest
from sim_fakes import ProportionalLaw

from controller_app.law.reference import get_scenario
from controller_app.law.types import ControlOutput
from hil.simulation.plots import plot_all, true_lumped_functions
from hil.simulation.simulator import simulate
from plant_emulator.model import VehicleParams, lumped_dynamics


class NNLikeLaw(ProportionalLaw):
    """The proportional law plus the internals an NN controller exposes."""

    def step(self, t_s, m, ref):
        out = super().step(t_s, m, ref)
        internals = dict(out.internals, alpha_u_mps=out.internals["omega_u"] / 1000.0,
                         alpha_r_radps=0.1 * out.internals["heading_error_rad"],
                         nn_approx_fu=0.1 * math.sin(t_s), nn_approx_fr=-0.2,
                         nn_weight_norm_u=1.0 + 0.01 * t_s, nn_weight_norm_r=2.0)
        return ControlOutput(out.traction_n, out.steering_rad, out.traction_sent,
                             out.steering_sent, internals)


def test_plot_all_writes_every_figure(tmp_path):
    a = simulate(NNLikeLaw(50.0, 0.01), get_scenario("round"), duration_s=8.0,
                 controller_name="et-acc")
    b = simulate(ProportionalLaw(), get_scenario("round"), duration_s=8.0, controller_name="rdc")
    written = plot_all([a, b], tmp_path)
    names = {p.name for p in written}
    assert names == {"trajectory.png", "errors.png", "inputs.png", "inter_event.png",
                     "nn_approximation.png", "weight_norms.png"}
    assert all(p.stat().st_size > 10_000 for p in written)


def test_no_nn_figures_without_nn_internals(tmp_path):
    res = simulate(ProportionalLaw(), get_scenario("sudden"), duration_s=3.0, controller_name="rdc")
    names = {p.name for p in plot_all([res], tmp_path)}
    assert "nn_approximation.png" not in names and "weight_norms.png" not in names


def test_true_lumped_functions_follow_the_papers_definitions():
    res = simulate(NNLikeLaw(), get_scenario("round"), duration_s=6.0)
    f_u, f_r = true_lumped_functions(res, VehicleParams())
    assert f_u.shape == f_r.shape == res.t_s.shape
    assert np.all(np.isfinite(f_u)) and np.all(np.isfinite(f_r))
    # f_r = μ_r − α̇_r + ψ_e: with α_r = 0.1 ψ_e, check one interior sample by hand
    k = 300
    _, mu_r = lumped_dynamics(res.state[k], res.traction_n[k], res.steering_rad[k], VehicleParams())
    alpha = res.internals["alpha_r_radps"]
    alpha_dot = (alpha[k + 1] - alpha[k - 1]) / (res.t_s[k + 1] - res.t_s[k - 1])
    assert f_r[k] == pytest.approx(mu_r - alpha_dot + res.heading_error_rad[k], rel=1e-9, abs=1e-12)

