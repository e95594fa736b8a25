"""The helpers of hil/studies/smooth_targets.py: perturbed scenarios, the
median/range summary, the target judgement and the jump diagnostics."""
from __future__ import annotations

import math

import numpy as np
import pytest

from controller_app.law.reference import SCENARIOS
from hil.studies import smooth_targets as st


def test_runs_are_centred_on_the_unperturbed_one():
    assert st.run_ks(7) == [-3, -2, -1, 0, 1, 2, 3]
    assert st.run_ks(1) == [0]
    assert st.run_ks(4) == [-2, -1, 0, 1]


def test_perturbed_scenario_moves_only_psi0():
    base = SCENARIOS["round"]
    moved = st.perturbed("round", -2)
    assert moved.initial_state[2] == base.initial_state[2] - 2e-9
    assert moved.initial_state[:2] == base.initial_state[:2]
    assert moved.initial_state[3:] == base.initial_state[3:]
    assert moved.reference is base.reference and moved.name == "round-2e-9"
    assert st.perturbed("round", 0) == base


def test_summary_is_median_and_range():
    runs = [{"tst_delta": v, "mte_le_m": 0.1} for v in (300, 250, 400)]
    summary = st.summarize(runs)
    assert summary["tst_delta"] == (300.0, 250.0, 400.0)
    assert summary["mte_le_m"] == (0.1, 0.1, 0.1)
    assert summary["delta_chatter_rad"] is None  # missing in the runs


def test_targets_are_judged_on_the_median():
    summary = dict.fromkeys(st.INDEX_KEYS + st.EXTRA_KEYS)
    summary.update(mte_le_m=(0.103, 0.05, 0.2), tst_delta=(358.0, 300.0, 360.0),
                   mci_t_n=(859.486 * 1.15, 0.0, 1e9), mci_delta_rad=(0.067 * 0.84, 0.0, 1.0))
    verdict = {label: met for label, _, met in st.judge("round", summary)}
    assert verdict["MTE-L_e ≤ 0.103 m"] is True  # at the bound: met
    assert verdict["TST-δ ≤ 357"] is False
    assert verdict["MCI-T within 15 % of 859.5 N"] is True
    assert verdict["MCI-δ within 15 % of 0.067 rad"] is False
    assert verdict["MTE-ψ_e ≤ 0.042 rad"] is None  # not measured


def test_jump_diagnostics_by_hand():
    t = np.arange(10000) * 0.01
    psi = np.zeros_like(t)
    psi[(t >= 50.0) & (t < 51.0)] = 0.95  # 1 s at 0.95 rad right after the jump
    steering = np.zeros_like(t)
    steering[(t >= 50.0) & (t < 55.0)] = 0.5  # the lane change: left out
    steering[3000] = 0.004  # t = 30 s: counted
    extra = st.extra_indices(t, psi, steering, "sudden")
    assert extra["chatter_no_jump"] == 0.004
    assert extra["mte_psi_jump"] == pytest.approx(0.95 * 1.0 / 95.0, rel=1e-12)
    assert st.extra_indices(t, psi, steering, "round") == {"chatter_no_jump": None,
                                                           "mte_psi_jump": None}


def test_format():
    assert st.fmt((251.0, 243.0, 254.0)) == "251 [243, 254]"
    assert st.fmt((0.0123456, 0.01, 0.02)) == "0.01235 [0.01, 0.02]"
    assert st.fmt(None) == "—"


@pytest.mark.parametrize("argv, complaint", [
    (["targets", "--runs", "0"], "argument --runs"),
    (["rate-limit", "--rate", "-1"], "argument --rate"),
    (["nonsense"], "invalid choice: 'nonsense'")])
def test_bad_arguments_are_one_line_errors(argv, complaint, capsys):
    from hil.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["study", "smooth-targets", *argv])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and complaint in err[0], err


@pytest.mark.parametrize("kwargs", [{"runs": 0}, {"rate_radps": -1.0}, {"which": "nonsense"}])
def test_the_library_refuses_bad_values(kwargs):
    with pytest.raises(ValueError):
        st.tables(**{"which": "targets", **kwargs})


def test_one_offline_run_has_the_indices_and_the_extras():
    metrics = st.offline_run("et-acc-smooth", "round", 0)
    for key in st.INDEX_KEYS:
        assert math.isfinite(metrics[key]), key
    assert metrics["chatter_no_jump"] is None
