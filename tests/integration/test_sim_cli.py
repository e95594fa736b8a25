"""``hil sim`` end to end (offline, no bus): files written, table printed,
bad input rejected with a clear message and exit code 2."""
from __future__ import annotations

import json

import numpy as np
import pytest

from controller_app.law import CONTROLLER_NAMES
from hil.cli import main
from hil.simulation.metrics import METRIC_KEYS


def test_single_controller_writes_metrics_timeseries_and_plots(tmp_path, capsys):
    out = tmp_path / "rdc"
    assert main(["sim", "--scenario", "round", "--controller", "rdc", "--out", str(out),
                 "--duration", "8"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(METRIC_KEYS) <= set(metrics)
    assert metrics["tst_t"] == metrics["tst_delta"] == 800  # RDC: every sample of 8 s
    assert metrics["run"]["scenario"] == "round" and metrics["run"]["controller"] == "rdc"
    series = np.load(out / "timeseries.npz")
    assert series["t_s"].shape == (800,) and "traction_n" in series and "x_d_m" in series
    for png in ("trajectory.png", "errors.png", "inputs.png", "inter_event.png"):
        assert (out / png).stat().st_size > 10_000
    printed = capsys.readouterr().out
    assert "Table 3" in printed and "MTE-Le" in printed and "3.265" in printed


def test_all_controllers_combined_metrics(tmp_path, capsys):
    out = tmp_path / "all"
    assert main(["sim", "--scenario", "sudden", "--controller", "all", "--out", str(out),
                 "--duration", "6", "--no-plots", "--timeseries", "csv"]) == 0
    combined = json.loads((out / "metrics.json").read_text())
    assert set(combined) == set(CONTROLLER_NAMES)  # "all" is every law
    for name, metrics in combined.items():
        assert set(METRIC_KEYS) <= set(metrics)
        stored = json.loads((out / name / "metrics.json").read_text())
        assert stored["mte_le_m"] == metrics["mte_le_m"]
        header = (out / name / "timeseries.csv").read_text().splitlines()[0]
        assert header.startswith("t_s,x_m,y_m")
    assert "Table 4" in capsys.readouterr().out


def test_csv_scenario_and_quantise(tmp_path):
    csv_path = tmp_path / "s_curve.csv"
    csv_path.write_text("x,y\n0,0\n10,2\n20,-2\n30,0\n")
    out = tmp_path / "csv"
    assert main(["sim", "--scenario", str(csv_path), "--controller", "rdc", "--out", str(out),
                 "--quantise", "--no-plots"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["run"]["scenario"] == "s_curve" and metrics["run"]["quantise"] is True
    assert np.isfinite(metrics["mte_le_m"])


@pytest.mark.parametrize("argv,message", [
    (["--scenario", "nowhere.csv"], "cannot read"),
    (["--scenario", "spiral"], "unknown scenario"),
    (["--param", "no_such_gain=1"], "unknown parameter"),
    (["--param", "k_r"], "NAME=VALUE"),
    (["--model-param", "steer_term_sign=0.3"], "steer_term_sign"),
    (["--model-param", "wheels=3"], "wheels"),
    (["--plant-dt", "0.003"], "whole number"),
])
def test_bad_input_is_a_clear_error(tmp_path, capsys, argv, message):
    try:
        code = main(["sim", "--controller", "rdc", "--out", str(tmp_path / "x"), "--duration",
                     "1", "--no-plots", *argv])
    except SystemExit as exc:  # refused while parsing (type= of the option)
        code = exc.code
    assert code == 2
    assert message in capsys.readouterr().err


def test_bad_csv_content(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x,y\n0,0,0\n1,nan,1\n")
    with pytest.raises(SystemExit) as refused:  # refused while parsing (type= of --scenario)
        main(["sim", "--scenario", str(bad), "--controller", "rdc", "--out", str(tmp_path / "o")])
    assert refused.value.code == 2
    assert "NaN" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.parametrize("scenario,samples", [("round", 5000), ("sudden", 10000)])
def test_full_paper_scenarios_run_for_every_controller(tmp_path, capsys, scenario, samples):
    """The whole 50 s / 100 s runs of every law end without divergence and
    with finite indices (their values are compared with the paper in
    docs/controller.md, not asserted here) — but Stanley on ``sudden``: the car
    baseline has no adaptation, and on the paper's plant (model (5), whose tyre
    floor turns the car 4x what its steering asks below 5 m/s) it loses the path,
    which the run says (exit status 1, docs/vehicle.md)."""
    out = tmp_path / scenario
    lost = {"stanley"} if scenario == "sudden" else set()
    assert main(["sim", "--scenario", scenario, "--controller", "all", "--out", str(out),
                 "--no-plots"]) == (1 if lost else 0)
    combined = json.loads((out / "metrics.json").read_text())
    for name, metrics in combined.items():
        assert (metrics["diverged_at_s"] is not None) == (name in lost), name
        assert all(np.isfinite(metrics[k]) for k in METRIC_KEYS), name
        assert 0 < metrics["tst_t"] <= samples and 0 < metrics["tst_delta"] <= samples
    assert combined["rdc"]["tst_t"] == combined["rdc"]["tst_delta"] == samples
