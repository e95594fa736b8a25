"""``hil sim`` with ET-ACC-smooth: a user CSV trajectory, the plant options
(--plant-param: model (5) fields and the steering actuator), bad values."""
from __future__ import annotations

import json

import numpy as np
import pytest

from hil.cli import main


def test_user_csv_trajectory_runs_with_the_variant(tmp_path, capsys):
    """A waypoint CSV the user brings (an S-bend), like any scenario."""
    csv_path = tmp_path / "s_bend.csv"
    csv_path.write_text("# an S-bend, metres\nx,y\n0,0\n10,2\n20,-2\n30,0\n40,0\n")
    out = tmp_path / "csv"
    assert main(["sim", "--scenario", str(csv_path), "--controller", "et-acc-smooth",
                 "--out", str(out), "--no-plots", "--timeseries", "csv"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["run"]["scenario"] == "s_bend" and metrics["diverged_at_s"] is None
    assert metrics["run"]["controller"] == "et-acc-smooth"
    for key in ("mte_le_m", "mte_psi_rad", "mci_delta_rad", "delta_chatter_rad",
                "delta_max_step_rad"):
        assert np.isfinite(metrics[key]), key
    assert 0 < metrics["tst_delta"] < metrics["run"]["duration_s"] * 100
    # the step limit of the variant holds on the user's path too
    assert metrics["delta_max_step_rad"] <= 0.008 + 1e-15  # Δ, within rounding of held ± Δ
    header = (out / "timeseries.csv").read_text().splitlines()[0].split(",")
    assert "internal.steer_trim_rad" in header and "internal.yaw_demand_hat" in header
    assert "ET-ACC-SMOOTH" in capsys.readouterr().out


def test_plant_param_sets_the_vehicle_and_the_actuator(tmp_path, capsys):
    out = tmp_path / "limited"
    assert main(["sim", "--scenario", "round", "--controller", "et-acc-smooth", "--out", str(out),
                 "--duration", "4", "--no-plots", "--plant-param", "steering_rate_limit_radps=0.35",
                 "--plant-param", "mass_kg=1776", "--model-param", "yaw_inertia_kgm2=2820"]) == 0
    run = json.loads((out / "metrics.json").read_text())["run"]
    assert run["actuator_params"] == {"steering_rate_limit_radps": 0.35}
    assert run["vehicle_params"]["mass_kg"] == 1776.0
    assert run["vehicle_params"]["yaw_inertia_kgm2"] == 2820.0
    series = np.load(out / "timeseries.npz")
    applied, command = series["steering_rad"], series["steering_command_rad"]
    assert np.max(np.abs(np.diff(applied))) <= 0.35 * 0.01 * (1 + 1e-12)
    assert not np.array_equal(applied, command)  # the start asks faster than 0.35 rad/s
    assert "rate limit 0.35 rad/s" in capsys.readouterr().out


@pytest.mark.parametrize("argv,message", [
    (["--plant-param", "wheels=4"], "unknown plant parameter 'wheels'"),
    (["--plant-param", "steering_rate_limit_radps=0"], "steering_rate_limit_radps"),
    (["--plant-param", "steering_rate_limit_radps=fast"], "must be a number"),
    (["--plant-param", "mass_kg=-3"], "mass_kg"),
    (["--plant-param", "mass_kg"], "NAME=VALUE"),
    (["--plant-param", "mass_kg=1500", "--model-param", "mass_kg=1400"], "both"),
    (["--controller", "et-acc-smooth", "--param", "steer_step_max_rad=0"], "steer_step_max_rad"),
])
def test_bad_plant_or_variant_values_are_a_clear_error(tmp_path, capsys, argv, message):
    base = ["sim", "--out", str(tmp_path / "x"), "--duration", "1", "--no-plots"]
    if "--controller" not in argv:
        base += ["--controller", "rdc"]
    try:
        status = main([*base, *argv])
    except SystemExit as exc:  # refused while parsing (the option's type)
        status = exc.code
    assert status == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
