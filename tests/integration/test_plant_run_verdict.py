"""A run that loses the path says so on the plant emulator too: a steering
actuator that turns at most 0.002 rad/s cannot put the wheels to the ~0.05 rad
the 60 m circle needs, and the vehicle leaves it. ``hil sim`` and ``hil run``
(embedded) mark ``diverged_at_s`` by the verdict's rule, log a WARNING with
"diverged" and exit 1; the same law with the actuator at its default keeps its
path and exits 0."""
from __future__ import annotations

import json
import logging

import numpy as np
import pytest

from hil.cli import main
from hil.common.runfolder import load_samples
from hil.simulation.metrics import divergence_verdict

SLOW_STEERING = ["--scenario", "round-r60", "--plant-param", "steering_rate_limit_radps=0.002",
                 "--duration", "12"]


def _diverged_warnings(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records
            if r.levelno == logging.WARNING and "diverged" in r.getMessage()]


def test_hil_sim_marks_the_lost_path(tmp_path, capsys, caplog):
    out = tmp_path / "sim"
    with caplog.at_level(logging.WARNING):
        status = main(["sim", *SLOW_STEERING, "--controller", "et-acc", "--out", str(out),
                       "--no-plots", "--timeseries", "npz"])
    assert status == 1
    assert len(_diverged_warnings(caplog)) == 1
    metrics = json.loads((out / "metrics.json").read_text())
    series = np.load(out / "timeseries.npz")
    verdict = divergence_verdict(series["t_s"], series["distance_error_m"])
    assert verdict["diverged_at_s"] is not None
    assert metrics["diverged_at_s"] == verdict["diverged_at_s"]
    assert metrics["divergence"]["kind"] == "path"
    assert "DIVERGED at t = " in capsys.readouterr().out
    # a numerical divergence is told apart (the plant left the numbers)
    assert main(["sim", "--scenario", "round", "--controller", "et-acc", "--duration", "2",
                 "--model-param", "tyre_speed_floor_mps=0", "--out", str(tmp_path / "nan"),
                 "--no-plots"]) == 1
    numerical = json.loads((tmp_path / "nan" / "metrics.json").read_text())
    assert numerical["divergence"]["kind"] == "numerical"
    assert numerical["diverged_at_s"] is not None


def test_hil_run_on_the_plant_emulator_marks_the_lost_path(tmp_path, caplog):
    out = tmp_path / "run"
    with caplog.at_level(logging.WARNING):
        status = main(["run", *SLOW_STEERING, "--out", str(out), "--no-plots", "--no-busload"])
    assert status == 1
    assert len(_diverged_warnings(caplog)) == 1
    metrics = json.loads((out / "metrics.json").read_text())
    samples = load_samples(out)
    verdict = divergence_verdict(samples["t_s"], np.hypot(samples["x_d_m"] - samples["x_m"],
                                                          samples["y_d_m"] - samples["y_m"]))
    assert verdict["diverged_at_s"] is not None
    assert metrics["diverged_at_s"] == verdict["diverged_at_s"]
    assert metrics["fault"] is None


@pytest.mark.parametrize("command", ["sim", "run"])
def test_the_same_run_with_its_steering_keeps_the_path(tmp_path, command):
    out = tmp_path / command
    argv = [command, "--scenario", "round-r60", "--duration", "12", "--out", str(out),
            "--no-plots"] + (["--no-busload"] if command == "run" else [])
    assert main(argv) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["diverged_at_s"] is None
    assert metrics["divergence"]["max_distance_error_m"] < 1.0
