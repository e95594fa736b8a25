"""A ``--car`` run folder says what the car did (issue 22, items 3-5):

* a run that loses the path says so: the paper's law on the Ford's 60 m
  circle leaves it; ``diverged_at_s`` is the verdict's (checked against an
  oracle written here from truth.csv), a WARNING says "diverged", exit status 1;
* the car segment is recorded and plotted: ``car_commands.csv`` holds, every
  10 ms, what the port sent (equal to the frames in car_bus.log, decoded by
  opendbc's CANParser), its clamps (summing to the car side's counters) and the
  link's held commands on the controller's time axis;
* the indices against a re-timed reference (one built here, as a law's
  governor would write it into the run folder);
* ``--compare-with LAW,LAW`` on the car: one page with the tracking indices,
  the verdict and the port's clamps of every run.

Embedded chain on virtual buses, simulated clock: exact where the numbers are
the same samples.
"""
from __future__ import annotations

import json
import logging
import math
import shutil

import can
import numpy as np
import pytest

pytest.importorskip("opendbc", reason="opendbc (the 'car' extra, Python >= 3.11, < 3.13) "
                    "is not installed")

from opendbc.can import CANParser

from hil.cli import main
from hil.common.recorder import run_time_s
from hil.common.runfolder import (
    CsvReferenceRecord,
    load_car_commands,
    load_samples,
    log_time_offset_of,
)
from hil.runner.finalize import finalize_run
from hil.simulation.metrics import (
    DIVERGENCE_BOUND_M,
    DIVERGENCE_FROM_S,
    DIVERGENCE_HOLD_S,
    retimed_indices,
    tracking_errors,
)
from hil.vehicle.cars import get_profile

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
REFERENCE = ("x_d_m", "y_d_m", "vx_d_mps", "vy_d_mps", "ax_d_mps2", "ay_d_mps2")


def first_lost_path(t: np.ndarray, le: np.ndarray) -> float | None:
    """The verdict's rule, written out sample by sample (the oracle): the first
    t ≥ 5 s with L_e > 10 m that stays so for 3 s (each sample holding to the next)."""
    k = 0
    while k < t.size:
        if t[k] >= DIVERGENCE_FROM_S and le[k] > DIVERGENCE_BOUND_M:
            j = k
            while j + 1 < t.size and le[j + 1] > DIVERGENCE_BOUND_M:
                j += 1
            end = t[j + 1] if j + 1 < t.size else t[j] + (t[j] - t[j - 1])
            if end - t[k] >= DIVERGENCE_HOLD_S - 1e-9:
                return float(t[k])
            k = j + 1
        else:
            k += 1
    return None


@pytest.fixture(scope="module")
def tesla(tmp_path_factory):
    """A 9 s Tesla round-smooth run of the paper's law, with the figures (the verdict
    needs 5 s + its 3 s hold)."""
    out = tmp_path_factory.mktemp("car") / "tesla"
    assert main(["run", "--car", "TESLA_MODEL_3", "--scenario", "round-smooth",
                 "--duration", "9", "--no-busload", "--out", str(out)]) == 0
    return out


def test_the_ford_leaving_its_circle_is_a_run_that_diverged(tmp_path, capsys, caplog):
    """README's Ford example: et-acc on round-r60 leaves the circle (L_e past 10 m at
    19.17 s with the car emulator of docs/vehicle.md "Low speed"; the cross-track past
    10 m at about 38 s). 45 s suffice."""
    out = tmp_path / "ford"
    with caplog.at_level(logging.WARNING):
        status = main(["run", "--car", "FORD_ESCAPE_MK4", "--scenario", "round-r60",
                       "--duration", "45", "--no-plots", "--no-busload", "--out", str(out)])
    assert status == 1  # the run did not do its job
    printed = capsys.readouterr().out
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING
                and "diverged" in r.getMessage()]
    assert len(warnings) == 1 and "lost the path" in warnings[0], warnings
    assert "DIVERGED" in printed
    metrics = json.loads((out / "metrics.json").read_text())
    samples, truth = load_samples(out), load_samples(out, "truth.csv")
    le = tracking_errors(truth["x_m"], truth["y_m"], truth["psi_rad"], samples["x_d_m"],
                         samples["y_d_m"])[0]
    expected = first_lost_path(samples["t_s"], le)
    assert expected is not None and metrics["diverged_at_s"] == expected
    verdict = metrics["divergence"]
    assert verdict["kind"] == "path" and verdict["reference"] == "scenario"
    assert (verdict["bound_m"], verdict["hold_s"]) == (DIVERGENCE_BOUND_M, DIVERGENCE_HOLD_S)
    assert verdict["max_distance_error_m"] == pytest.approx(
        float(np.max(le[samples["t_s"] >= 5.0])), rel=1e-9)
    assert metrics["fault"] is None  # nothing faulted: the car simply went elsewhere
    assert metrics["cross_track_max_m"] > DIVERGENCE_BOUND_M
    assert metrics["retimed_reference"] is None


def test_a_run_that_keeps_its_path_is_not_diverged(tesla):
    metrics = json.loads((tesla / "metrics.json").read_text())
    assert metrics["diverged_at_s"] is None and metrics["divergence"]["diverged_at_s"] is None
    assert metrics["divergence"]["max_distance_error_m"] < DIVERGENCE_BOUND_M
    for key in ("cross_track_mean_m", "cross_track_max_m", "along_track_mean_m",
                "along_track_bias_m", "heading_path_mean_rad"):
        assert math.isfinite(metrics[key]), key


def test_the_car_commands_are_what_the_port_sent_and_clamped(tesla):
    commands = load_car_commands(tesla)
    samples = load_samples(tesla)
    summary = json.loads((tesla / "car_summary.json").read_text())
    clamps = summary["car_side"]["clamps"]
    engaged = commands["engaged"] == 1
    # the clamps per cycle add up to the car side's counters, exactly
    assert int(commands["steering_clamped"].sum()) == clamps["steering_clamped"] > 0
    assert int(commands["accel_clamped"].sum()) == clamps["accel_clamped"] > 0
    assert int(np.count_nonzero(commands["steering_frame"][engaged])) == clamps["steering_frames"]
    assert int(np.count_nonzero(commands["accel_frame"][engaged])) == clamps["accel_frames"]
    assert not np.any(commands["steering_clamped"][~engaged])  # counted only while engaged
    # what the csv says the port sent is what car_bus.log carries (opendbc's own decoder)
    profile = get_profile("TESLA_MODEL_3")
    steer = profile.command("DAS_steeringControl").address
    accel = profile.command("DAS_control").address
    parser = CANParser(profile.dbc, [("DAS_steeringControl", 0), ("DAS_control", 0)], 0)
    row_of = {round(t, 9): i for i, t in enumerate(commands["now_s"])}
    checked = {"steer": 0, "accel": 0}
    offset = log_time_offset_of(tesla)  # the log carries epoch times (run.json)
    for msg in can.LogReader(str(tesla / "car_bus.log")):
        if msg.arbitration_id not in (steer, accel):
            continue
        t_s = run_time_s(msg.timestamp, offset)
        parser.update([(int(round(t_s * 1e9)), [(msg.arbitration_id, bytes(msg.data), 0)])])
        i = row_of[round(t_s, 9)]
        if msg.arbitration_id == steer:
            assert commands["steering_frame"][i] == 1
            # opendbc's DAS_steeringAngleRequest is right-positive; the project's left
            assert commands["steering_sent"][i] == \
                -parser.vl["DAS_steeringControl"]["DAS_steeringAngleRequest"]
            checked["steer"] += 1
        else:
            assert commands["accel_frame"][i] == 1
            assert commands["accel_sent_mps2"][i] == parser.vl["DAS_control"]["DAS_accelMin"]
            checked["accel"] += 1
    assert checked["steer"] == int(commands["steering_frame"].sum()) > 300
    assert checked["accel"] == int(commands["accel_frame"].sum()) > 150
    # on the controller's time axis: the gateway holds at t_k + 10 ms what the
    # controller sent at sample t_k
    k = np.round(commands["t_s"] / 0.01).astype(int)
    assert np.max(np.abs(commands["t_s"] - 0.01 * k)) < 1e-9
    live = engaged & (k >= 1) & (k <= samples["t_s"].size)
    assert np.count_nonzero(live) == samples["t_s"].size
    assert np.array_equal(commands["traction_held_n"][live], samples["traction_n"][k[live] - 1])
    assert np.array_equal(commands["steering_held_rad"][live],
                          samples["steering_rad"][k[live] - 1])
    # in the law's units: the port's own conversions
    port = summary["car_side"]["port_params"]
    assert np.array_equal(commands["traction_sent_n"],
                          commands["accel_sent_mps2"] * port["mass_kg"])
    assert np.allclose(commands["steering_sent_rad"],
                       np.radians(commands["steering_sent"] / port["steer_ratio"]),
                       rtol=1e-15, atol=0)


def test_every_car_run_folder_has_the_car_segment_figures(tesla):
    for name in ("car_path.png", "car_commands.png", "car_errors.png"):
        data = (tesla / name).read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 20_000, name


def _retimed_table(samples: dict[str, np.ndarray], scenario, factor: float,
                   shift_y_m: float = 0.0) -> dict[str, np.ndarray]:
    """The scenario's path at ``factor`` of its time (a governor that slowed the
    car), at the run's sample times, optionally shifted sideways."""
    t = samples["t_s"]
    rows = []
    for tk in t:
        r = scenario.reference(factor * tk)
        rows.append((r.x_m, r.y_m + shift_y_m, factor * r.vx_mps, factor * r.vy_mps,
                     factor ** 2 * r.ax_mps2, factor ** 2 * r.ay_mps2))
    rows = np.array(rows)
    return {"t_s": t, **{name: rows[:, i] for i, name in enumerate(
        ("x_m", "y_m", "vx_mps", "vy_mps", "ax_mps2", "ay_mps2"))}}


def test_the_indices_against_a_re_timed_reference_in_the_run_folder(tesla, tmp_path, caplog):
    from controller_app.law.reference import get_scenario

    run = tmp_path / "retimed"
    shutil.copytree(tesla, run)
    info = json.loads((run / "run.json").read_text())
    samples, truth = load_samples(run), load_samples(run, "truth.csv")
    scenario = get_scenario("round-smooth")
    table = _retimed_table(samples, scenario, 0.9)
    record = CsvReferenceRecord(run / "reference_retimed.csv")  # what a governor writes
    for k, tk in enumerate(table["t_s"]):
        record.write(tk, tuple(table[name][k] for name in (
            "x_m", "y_m", "vx_mps", "vy_mps", "ax_mps2", "ay_mps2")))
    record.close()
    metrics = finalize_run(run, info, plots=False)
    assert metrics["retimed_reference"] == "reference_retimed.csv"
    expected = retimed_indices(samples["t_s"], truth["x_m"], truth["y_m"], truth["psi_rad"],
                               table)
    assert {k: metrics[k] for k in expected} == expected  # the same samples, the same numbers
    # the scenario's indices are unchanged by it (those of the run without one)
    original = json.loads((tesla / "metrics.json").read_text())
    for key in ("mte_le_m", "cross_track_mean_m", "along_track_bias_m"):
        assert metrics[key] == original[key], key
    # a callable gives the same numbers (the table is its values at the sample times)
    def governor(t_s: float):
        r = scenario.reference(0.9 * t_s)
        return (r.x_m, r.y_m, 0.9 * r.vx_mps, 0.9 * r.vy_mps, 0.81 * r.ax_mps2,
                0.81 * r.ay_mps2)

    by_callable = finalize_run(run, info, plots=False, retimed=governor)
    assert by_callable["retimed_reference"] == "callable"
    assert {k: by_callable[k] for k in expected} == expected
    # the verdict follows the re-timed reference: one 50 m off is a lost path
    far = _retimed_table(samples, scenario, 0.9, shift_y_m=50.0)
    lost = finalize_run(run, info, plots=True, retimed=far)
    assert lost["divergence"]["reference"] == "retimed" and lost["diverged_at_s"] == 5.0
    assert (run / "car_errors.png").read_bytes().startswith(PNG_MAGIC)
    # a re-timed reference that does not read is said and left out
    (run / "reference_retimed.csv").write_text("t_s,x_m,y_m\n0.0,0.0,0.0\n0.0,1.0,1.0\n")
    with caplog.at_level(logging.ERROR):
        bad = finalize_run(run, info, plots=False)
    assert bad["retimed_reference"] is None and "mte_le_retimed_m" not in bad
    assert any("re-timed reference ignored" in r.getMessage() and "t must increase"
               in r.getMessage() for r in caplog.records)


def test_compare_with_two_laws_on_the_car_is_one_page(tmp_path, capsys):
    out = tmp_path / "cmp"
    status = main(["run", "--car", "TESLA_MODEL_3", "--scenario", "round-smooth",
                   "--duration", "6", "--compare-with", "et-acc-smooth,rdc", "--out", str(out)])
    assert status == 0
    doc = json.loads((out / "busload_compare.json").read_text())
    dirs = [out, out / "et-acc-smooth", out / "rdc"]
    assert [r["controller"] for r in doc["runs"]] == ["et-acc", "et-acc-smooth", "rdc"]
    assert doc["baseline"] == "rdc (periodic)"  # the periodic law is the savings' baseline
    text = (out / "busload_compare.md").read_text()
    assert "`hil run --car TESLA_MODEL_3 --scenario round-smooth --controller et-acc " \
           "--compare-with et-acc-smooth rdc" in text
    for run, run_dir in zip(doc["runs"], dirs):
        metrics = json.loads((run_dir / "metrics.json").read_text())
        assert run["car"] == "TESLA_MODEL_3"
        assert run["car_clamps"] == metrics["car_clamps"]
        for key in ("cross_track_mean_m", "cross_track_max_m", "along_track_mean_m",
                    "heading_path_mean_rad", "diverged_at_s", "delta_chatter_rad"):
            assert run["metrics"][key] == metrics[key], key
    clamps = [r["car_clamps"] for r in doc["runs"]]
    cells = " | ".join(f"{c['steering_clamped']:,} of {c['steering_frames']:,} "
                       f"({100.0 * c['steering_clamped'] / c['steering_frames']:.1f} %)"
                       for c in clamps)
    assert f"| car port: steering frames clamped | {cells} |" in text
    cross = " | ".join(f"{r['metrics']['cross_track_mean_m']:.4f}" for r in doc["runs"])
    assert f"| cross-track mean from 5 s [m] | {cross} |" in text
    assert "| diverged (lost the path) at [s] | no | no | no |" in text
    assert "![the runs' paths and path-frame errors side by side](compare_tracking.png)" in text
    assert (out / "compare_tracking.png").read_bytes().startswith(PNG_MAGIC)
    for run_dir in dirs:
        assert (run_dir / "car_commands.png").is_file()


def test_compare_with_takes_comma_and_space_separated_laws():
    from hil.cli.app import build_parser

    parser = build_parser(only="run")
    args = parser.parse_args(["run", "--compare-with", "et-acc-smooth,rdc", "et-dac"])
    assert args.compare_with == ["et-acc-smooth", "rdc", "et-dac"]
    args = parser.parse_args(["run", "--compare-with", "rdc", "--compare-with", "et-dac"])
    assert args.compare_with == ["rdc", "et-dac"]
    assert parser.parse_args(["run"]).compare_with == []
