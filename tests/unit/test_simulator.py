"""The offline closed loop with a tiny proportional law (tests/unit/sim_fakes.py)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from sim_fakes import ProportionalLaw

from controller_app.law.reference import get_scenario
from controller_app.law.types import ControlOutput, Measurement
from hil.simulation.simulator import Quantiser, SimulationDiverged, simulate

ROUND = get_scenario("round")


def test_arrays_hold_and_counts():
    res = simulate(ProportionalLaw(deadband_t_n=200.0, deadband_delta_rad=0.01), ROUND,
                   duration_s=12.0, controller_name="p")
    n = 1200
    assert res.t_s.shape == (n,) and res.state.shape == (n, 6) and res.reference.shape == (n, 6)
    assert res.t_s[1] - res.t_s[0] == pytest.approx(0.01)
    np.testing.assert_allclose(res.state[0], ROUND.initial_state)
    # zero-order hold: an applied command only changes at its channel's transmissions
    changed_t = np.flatnonzero(np.diff(res.traction_n) != 0.0) + 1
    assert set(changed_t) <= set(np.flatnonzero(res.traction_sent))
    changed_d = np.flatnonzero(np.diff(res.steering_rad) != 0.0) + 1
    assert set(changed_d) <= set(np.flatnonzero(res.steering_sent))
    m = res.metrics()
    assert m["tst_t"] == res.traction_trigger_s.size < n  # the deadband suppresses samples
    assert m["tst_delta"] == res.steering_trigger_s.size < n
    assert res.internals["omega_u"].shape == (n,)
    assert m["ct_s"] == res.ct_s > 0.0
    assert res.final_state.shape == (6,)


def test_errors_match_the_controllers_own():
    res = simulate(ProportionalLaw(), ROUND, duration_s=5.0)
    np.testing.assert_allclose(res.distance_error_m, res.internals["distance_error_m"], rtol=1e-12)
    np.testing.assert_allclose(res.heading_error_rad, res.internals["heading_error_rad"],
                               atol=1e-12)


def test_coarser_plant_step_is_accurate():
    """docs/model.md: a 5x coarser plant step (0.005 s) against the default 0.001 s
    under a smooth (proportional) law: the integration itself is accurate."""
    fine = simulate(ProportionalLaw(50.0, 0.01), ROUND, plant_dt_s=0.001)
    coarse = simulate(ProportionalLaw(50.0, 0.01), ROUND, plant_dt_s=0.005)
    mf, mc = fine.metrics(), coarse.metrics()
    for key in ("mte_le_m", "mte_psi_rad", "mci_t_n", "mci_delta_rad"):
        assert mc[key] == pytest.approx(mf[key], rel=1e-5), key
    assert (mc["tst_t"], mc["tst_delta"]) == (mf["tst_t"], mf["tst_delta"])
    assert np.max(np.abs(coarse.state[:, :2] - fine.state[:, :2])) < 1e-4  # m


def test_deterministic():
    a = simulate(ProportionalLaw(50.0, 0.01), ROUND, duration_s=8.0)
    b = simulate(ProportionalLaw(50.0, 0.01), ROUND, duration_s=8.0)
    np.testing.assert_array_equal(a.state, b.state)


def test_quantiser_hook_applies_to_measurement_and_commands():
    seen = []

    def q_meas(m: Measurement) -> Measurement:
        out = Measurement(*(round(v, 2) for v in m))
        seen.append(out)
        return out

    q = Quantiser(measurement=q_meas, commands=lambda T, d: (round(T / 100.0) * 100.0, round(d, 3)))
    res = simulate(ProportionalLaw(), ROUND, duration_s=3.0, quantise=q)
    assert len(seen) == 301  # one warm-up call before the clock starts, then every sample
    assert all(v == round(v, 2) for m in seen for v in m)
    np.testing.assert_allclose(res.traction_n % 100.0, 0.0, atol=1e-9)
    np.testing.assert_allclose(res.steering_rad, np.round(res.steering_rad, 3), atol=1e-12)


class NaNLaw:
    def step(self, t_s, m, ref):
        value = math.nan if t_s >= 1.0 else 100.0
        return ControlOutput(value, 0.0, True, True, {})


def test_divergence_stops_with_partial_result():
    with pytest.raises(SimulationDiverged, match="non-finite") as info:
        simulate(NaNLaw(), ROUND, duration_s=5.0)
    res = info.value.result
    assert res.diverged_at_s == pytest.approx(1.0)
    assert res.t_s.size == 101
    assert np.all(np.isfinite(res.state))


@pytest.mark.parametrize("kwargs", [{"plant_dt_s": 0.003}, {"plant_dt_s": 0.02},
                                    {"duration_s": 0.0}, {"duration_s": float("nan")},
                                    {"control_period_s": -0.01}])
def test_bad_timing_is_rejected(kwargs):
    with pytest.raises(ValueError):
        simulate(ProportionalLaw(), ROUND, **kwargs)


def test_progress_is_reported():
    calls = []
    simulate(ProportionalLaw(), ROUND, duration_s=2.0, progress=lambda t, d: calls.append((t, d)))
    assert calls[-1] == (2.0, 2.0) and len(calls) >= 10


class OverflowLaw:
    def step(self, t_s, m, ref):
        if t_s >= 0.5:
            raise OverflowError(34, "Numerical result out of range")
        return ControlOutput(100.0, 0.0, True, True, {})


def test_arithmetic_error_in_the_law_is_a_divergence():
    with pytest.raises(SimulationDiverged, match="controller step failed") as info:
        simulate(OverflowLaw(), ROUND, duration_s=5.0)
    assert info.value.result.t_s.size == 50
