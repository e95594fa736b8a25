"""The post-run stage read in chunks (issue 20 item 4) gives the numbers the
whole arrays give, exactly: metrics.json of :func:`hil.runner.finalize.finalize_run`
(streamed, :mod:`hil.runner.runscan`) against the indices computed on the
whole arrays as finalize computed them before (``whole_array_metrics`` below).
The chunks are made small (a few dozen rows) so that a short run crosses
hundreds of chunk boundaries. The bus-load report's streamed analysis:
``test_busload_streamed.py``."""
from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import hil.runner.runscan as runscan
import hil.simulation.streamed as streamed
from hil.cli import main
from hil.common.runfolder import (
    CAR_SUMMARY,
    CONTROLLER_SUMMARY,
    METRICS,
    RUN_INFO,
    TRUTH,
    load_reference_table,
    load_samples,
    write_json,
)
from hil.runner.finalize import (
    STATE_NAMES,
    estimator_errors,
    finalize_run,
    result_from_samples,
    retimed_reference_of,
    time_run,
)


@pytest.fixture(scope="module")
def plant_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("streamed") / "plant"
    assert main(["run", "--scenario", "round", "--controller", "et-acc", "--duration", "12",
                 "--out", str(out), "--no-plots", "--no-busload"]) == 0
    return out


@pytest.fixture(scope="module")
def chain_run(tmp_path_factory) -> Path:
    """A chain run (truth.csv, car_commands.csv) of a law that re-times its
    scenario (reference_retimed.csv)."""
    out = tmp_path_factory.mktemp("streamed") / "chain"
    assert main(["run", "--car", "TESLA_MODEL_3", "--scenario", "round-smooth", "--controller",
                 "et-acc-car", "--duration", "9", "--out", str(out), "--no-plots",
                 "--no-busload"]) == 0
    assert (out / TRUTH).is_file() and (out / "reference_retimed.csv").is_file()
    return out


def whole_array_metrics(run_dir: Path, run_info: dict[str, Any]) -> dict[str, Any]:
    """metrics.json's indices as finalize computed them on the whole arrays."""
    samples = load_samples(run_dir)
    summary = json.loads((run_dir / CONTROLLER_SUMMARY).read_text())
    truth = load_samples(run_dir, TRUTH) if (run_dir / TRUTH).exists() else None
    try:
        retimed, retimed_name = retimed_reference_of(run_dir)
        if isinstance(retimed, Path):
            retimed = load_reference_table(retimed)
    except (OSError, ValueError):
        retimed, retimed_name = None, None
    verdict = None
    if samples["t_s"].size >= 2:
        seen = {name: samples[name] for name in STATE_NAMES}
        if truth is not None:
            samples = {**samples, **{name: truth[name] for name in STATE_NAMES}}
        result = result_from_samples(samples, run_info.get("scenario", ""),
                                     run_info.get("controller", ""), summary.get("law_compute_s"))
        try:
            metrics = result.metrics(retimed=retimed)
        except ValueError as exc:
            metrics = {"error": str(exc)}
        verdict = {**result.divergence(retimed), "kind": "path"}
        if truth is not None and "error" not in metrics:
            metrics.update(estimator_errors(seen, truth))
            metrics["car_engaged_fraction"] = float(np.mean(truth["car_engaged"]))
            applied = result_from_samples(
                {**samples, "traction_n": truth["traction_applied_n"],
                 "steering_rad": truth["steering_applied_rad"]}, "", "", None).metrics()
            metrics["mci_t_applied_n"] = applied["mci_t_n"]
            metrics["mci_delta_applied_rad"] = applied["mci_delta_rad"]
            if (run_dir / CAR_SUMMARY).exists():
                metrics["car_clamps"] = json.loads(
                    (run_dir / CAR_SUMMARY).read_text())["car_side"].get("clamps")
    else:
        metrics = {"error": "fewer than 2 controller samples"}
    metrics["retimed_reference"] = retimed_name
    metrics["diverged_at_s"] = None if verdict is None else verdict["diverged_at_s"]
    metrics["divergence"] = verdict
    metrics["fault"] = summary.get("fault")
    metrics["interrupted"] = bool(run_info.get("interrupted", False))
    metrics["run"] = {**run_info, **time_run(samples["t_s"], run_info.get("duration_s"))}
    return metrics


def _both(run_dir: Path, tmp_path: Path) -> tuple[str, str]:
    """(metrics.json streamed, the whole arrays' metrics written the same way)."""
    info = json.loads((run_dir / RUN_INFO).read_text())
    finalize_run(run_dir, info, plots=False)
    write_json(tmp_path / "whole.json", whole_array_metrics(run_dir, info))
    return (run_dir / METRICS).read_text(), (tmp_path / "whole.json").read_text()


def _copy(run: Path, tmp_path: Path) -> Path:
    folder = tmp_path / "run"
    shutil.copytree(run, folder)
    return folder


def _rewrite(folder: Path, change, name: str = "samples.csv") -> None:
    """Rewrite a CSV of the folder: ``change(columns)`` edits the float columns."""
    path = folder / name
    with open(path, newline="") as handle:
        rows = list(csv.reader(handle))
    header = rows[0]
    data = np.array(rows[1:], dtype=float)
    columns = {h: data[:, i] for i, h in enumerate(header)}
    change(columns)
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        for row in np.column_stack([columns[h] for h in header]).tolist():
            writer.writerow([repr(v) for v in row])


@pytest.mark.parametrize("chunk", [37, 4096])
def test_plant_run_metrics_streamed_equal_the_whole_arrays(plant_run: Path, tmp_path: Path,
                                                           monkeypatch, chunk: int) -> None:
    monkeypatch.setattr(runscan, "BASE_CHUNK_ROWS", chunk)
    streamed_json, whole_json = _both(_copy(plant_run, tmp_path), tmp_path)
    assert "mte_le_m" in json.loads(streamed_json)
    assert streamed_json == whole_json


@pytest.mark.parametrize("chunk", [29, 4096])
def test_chain_run_metrics_streamed_equal_the_whole_arrays(chain_run: Path, tmp_path: Path,
                                                           monkeypatch, chunk: int) -> None:
    """Truth, applied commands, the estimator's errors and the re-timed
    reference (read alongside the samples in blocks of its own)."""
    monkeypatch.setattr(runscan, "BASE_CHUNK_ROWS", chunk)
    monkeypatch.setattr("hil.common.runfolder.CHUNK_ROWS", 17)
    streamed_json, whole_json = _both(_copy(chain_run, tmp_path), tmp_path)
    doc = json.loads(streamed_json)
    assert doc["retimed_reference"] == "reference_retimed.csv"
    assert {"mte_le_retimed_m", "estimator_position_rms_m", "mci_t_applied_n"} <= set(doc)
    assert streamed_json == whole_json


def _jitter(columns: dict) -> None:
    """Sample times of many distinct intervals (the median by radix selection)."""
    rng = np.random.default_rng(11)
    columns["t_s"] = columns["t_s"] + rng.uniform(0, 0.004, columns["t_s"].size)


def _diverge(columns: dict) -> None:
    """The vehicle 15 m off the path from t = 6 s: the verdict diverged."""
    columns["x_m"] = np.where(columns["t_s"] >= 6.0, columns["x_m"] + 15.0, columns["x_m"])


def _diverge_then_return(columns: dict) -> None:
    """Off the path for 1.5 s (below the hold), then again from 8.2 s to the
    end (3.8 s: diverged at 8.2 s)."""
    t = columns["t_s"]
    away = ((t >= 6.0) & (t < 7.5)) | (t >= 8.2)
    columns["y_m"] = np.where(away, columns["y_m"] - 12.0, columns["y_m"])


def _nan(columns: dict) -> None:
    columns["traction_n"][700] = np.nan


def _back_in_time(columns: dict) -> None:
    columns["t_s"][500] = columns["t_s"][498]


def _short(columns: dict) -> None:
    early = columns["t_s"] < 4.0
    for name in columns:
        columns[name] = columns[name][early]


@pytest.mark.parametrize("change", [_jitter, _diverge, _diverge_then_return, _nan,
                                    _back_in_time, _short])
def test_edge_cases_streamed_equal_the_whole_arrays(plant_run: Path, tmp_path: Path,
                                                    monkeypatch, change) -> None:
    """The error messages and the verdict too; the median interval of many
    distinct values taken by the radix selection (MEDIAN_VALUES made small)."""
    monkeypatch.setattr(runscan, "BASE_CHUNK_ROWS", 53)
    monkeypatch.setattr(streamed, "MEDIAN_VALUES", 8)
    folder = _copy(plant_run, tmp_path)
    _rewrite(folder, change)
    streamed_json, whole_json = _both(folder, tmp_path)
    doc = json.loads(streamed_json)
    if change in (_nan, _back_in_time, _short):
        assert "error" in doc
    if change in (_diverge, _diverge_then_return):
        assert doc["diverged_at_s"] is not None
    assert streamed_json == whole_json


def test_a_chain_run_with_a_retimed_reference_given_as_a_table(chain_run: Path,
                                                              tmp_path: Path,
                                                              monkeypatch) -> None:
    """A reference without its derivatives (central differences), given as a
    table in memory: the same indices as the whole arrays."""
    monkeypatch.setattr(runscan, "BASE_CHUNK_ROWS", 31)
    folder = _copy(chain_run, tmp_path)
    table = load_reference_table(folder / "reference_retimed.csv")
    short = {name: table[name] for name in ("t_s", "x_m", "y_m")}
    info = json.loads((folder / RUN_INFO).read_text())
    (folder / "reference_retimed.csv").unlink()
    finalize_run(folder, info, plots=False, retimed=short)
    got = json.loads((folder / METRICS).read_text())
    samples = load_samples(folder)
    truth = load_samples(folder, TRUTH)
    samples = {**samples, **{name: truth[name] for name in STATE_NAMES}}
    want = result_from_samples(samples, "", "", None).metrics(retimed=short)
    assert got["retimed_reference"] == "table"
    for key, value in want.items():
        if key != "ct_s":
            assert got[key] == value, key


def test_the_figures_are_drawn_from_the_streamed_pass(chain_run: Path, tmp_path: Path,
                                                      monkeypatch, caplog) -> None:
    """plots=True: every figure of the run and of the car segment written, none
    failed (finalize logs an ERROR for a figure that failed)."""
    monkeypatch.setattr(runscan, "BASE_CHUNK_ROWS", 41)
    folder = _copy(chain_run, tmp_path)
    for png in folder.glob("*.png"):
        png.unlink()
    info = json.loads((folder / RUN_INFO).read_text())
    with caplog.at_level("ERROR"):
        finalize_run(folder, info, plots=True)
    assert not [r for r in caplog.records if r.levelname == "ERROR"], caplog.text
    names = {png.name for png in folder.glob("*.png")}
    assert {"trajectory.png", "errors.png", "inputs.png", "inter_event.png"} <= names, names
    assert any(name.startswith("car_") for name in names), names
