"""``hil sweep`` end to end: a tiny sweep on a local Dask cluster (127.0.0.1,
2 workers) equals the same runs done serially, bit for bit; the same command
with --scheduler against a scheduler started here on loopback; resume; a
failing point recorded; bad input as one-line errors. Runs of 6 s keep it small."""
from __future__ import annotations

import contextlib
import json
from pathlib import Path

import pytest

from hil.cli import main
from hil.sweep.table import TIMING_COLUMNS, read_table

# 2 points fail at once (no tyre speed floor: model (5) is singular at u = 0)
SPEC = """
name = "tiny"
scenarios = ["round"]
controllers = ["et-acc"]
duration_s = 6
perturbations = 2
[grid]
"law.b_r" = [0.05, 0.1]
"plant.tyre_speed_floor_mps" = [5.0, 0.0]
"""


def write_spec(tmp_path: Path, text: str = SPEC) -> Path:
    path = tmp_path / "tiny.toml"
    path.write_text(text)
    return path


def comparable(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in row.items()
             if k not in TIMING_COLUMNS and not k.startswith("ct_s")} for row in rows]


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("serial")
    out = tmp / "out"
    code = main(["sweep", str(write_spec(tmp)), "--serial", "--out", str(out), "--no-progress"])
    return code, out


def test_serial_sweep_writes_table_points_plots_summary(serial):
    code, out = serial
    assert code == 1  # the failing point makes the exit status 1, nothing more
    rows = read_table(out / "runs.parquet")
    assert len(rows) == 8
    ok = [r for r in rows if r["status"] == "ok"]
    failed = [r for r in rows if r["status"] == "failed"]
    assert len(ok) == 4 and all(r["plant.tyre_speed_floor_mps"] == 5.0 for r in ok)
    assert len(failed) == 4 and all(r["error"] == "diverged: plant state overflowed after t=0.00 s"
                                    for r in failed)
    assert all(r["mte_le_m"] is None for r in failed)
    for r in ok:
        assert r["tst_t"] == r["traction_frames"] > 0 and r["command_bits"] > 79 * r["command_frames"]
        assert json.loads(r["inputs_json"])["resolved"]["law"]["triggers"]["b_r"] == r["law.b_r"]
    assert [r["perturbation"] for r in rows] == [0, 1] * 4
    points = read_table(out / "points.parquet")
    assert [(p["n_runs"], p["n_ok"], p["n_failed"]) for p in points] == \
        [(2, 2, 0), (2, 0, 2), (2, 2, 0), (2, 0, 2)]
    first = [r for r in ok if r["law.b_r"] == 0.05]
    assert points[0]["tst_delta_min"] == min(r["tst_delta"] for r in first)
    assert points[0]["tst_delta_max"] == max(r["tst_delta"] for r in first)
    assert (out / "runs.csv").read_text().count("\n") == 9
    summary = (out / "summary.md").read_text()
    assert "## Failed runs" in summary and "plant state overflowed" in summary
    assert "![pareto_round](pareto_round.png)" in summary
    assert (out / "pareto_round.png").stat().st_size > 10_000
    assert len((out / "runs.jsonl").read_text().splitlines()) == 8


def test_local_cluster_equals_serial_bit_for_bit(serial, tmp_path, monkeypatch):
    from hil import sweep

    listening = {}
    real_client = sweep.dask_client

    @contextlib.contextmanager
    def spy(*args, **kwargs):  # the real cluster; notes where it listens while in use
        with real_client(*args, **kwargs) as client:
            info = client.scheduler_info()
            listening["scheduler"] = client.scheduler.address
            listening["workers"] = list(info["workers"])
            listening["nannies"] = [w["nanny"] for w in info["workers"].values()]
            yield client

    monkeypatch.setattr(sweep, "dask_client", spy)
    _, serial_out = serial
    out = tmp_path / "cluster"
    assert main(["sweep", str(write_spec(tmp_path)), "--workers", "2", "--out", str(out),
                 "--no-progress", "--no-plots"]) == 1
    rows = read_table(out / "runs.parquet")
    assert comparable(rows) == comparable(read_table(serial_out / "runs.parquet"))
    assert comparable(read_table(out / "points.parquet")) == \
        comparable(read_table(serial_out / "points.parquet"))
    # a local cluster of 2 processes, everything on loopback
    assert len(listening["workers"]) == 2
    for address in [listening["scheduler"], *listening["workers"], *listening["nannies"]]:
        assert address.startswith("tcp://127.0.0.1:"), address
    assert "local Dask cluster (2 processes)" in (out / "summary.md").read_text()


def test_an_existing_scheduler_on_loopback(serial, tmp_path):
    from distributed import LocalCluster

    _, serial_out = serial
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster:
        out = tmp_path / "remote"
        assert main(["sweep", str(write_spec(tmp_path)), "--scheduler", cluster.scheduler_address,
                     "--out", str(out), "--no-progress", "--no-plots"]) == 1
    assert comparable(read_table(out / "runs.parquet")) == \
        comparable(read_table(serial_out / "runs.parquet"))
    assert "Dask cluster at tcp://127.0.0.1:" in (out / "summary.md").read_text()


def test_resume_skips_finished_runs(tmp_path, capsys):
    spec = write_spec(tmp_path, SPEC.replace('"plant.tyre_speed_floor_mps" = [5.0, 0.0]', ""))
    out = tmp_path / "resume"
    args = ["sweep", str(spec), "--serial", "--out", str(out), "--no-progress", "--no-plots"]
    assert main([*args, "--perturbations", "1"]) == 0
    assert "2 runs (2 points), 2 run now" in capsys.readouterr().out
    assert main(args) == 0  # 2 perturbations: the k = 0 runs are done
    assert "4 runs (2 points), 2 run now" in capsys.readouterr().out
    assert "2 taken from the journal" in (out / "summary.md").read_text()
    assert main(args) == 0
    assert "0 run now" in capsys.readouterr().out
    journal = out / "runs.jsonl"
    lines = journal.read_text().splitlines()
    assert len(lines) == 4
    # a run lost from the journal, and a torn last line (killed mid-write): only that one re-runs
    journal.write_text("\n".join(lines[:3]) + "\n" + lines[3][:25])
    assert main(args) == 0
    assert "1 run now" in capsys.readouterr().out
    assert len(read_table(out / "runs.parquet")) == 4
    # other code, other keys: nothing is reused
    assert main([*args, "--param", "law.k_r=4.5"]) == 0
    assert "4 run now" in capsys.readouterr().out


def test_retry_failed_runs_them_again(serial, tmp_path, capsys):
    _, serial_out = serial
    out = tmp_path / "retry"
    out.mkdir()
    (out / "runs.jsonl").write_text((serial_out / "runs.jsonl").read_text())
    args = ["sweep", str(write_spec(tmp_path)), "--serial", "--out", str(out), "--no-progress",
            "--no-plots"]
    assert main(args) == 1
    assert "0 run now" in capsys.readouterr().out
    assert main([*args, "--retry-failed"]) == 1
    assert "4 run now" in capsys.readouterr().out


@pytest.mark.parametrize("text,extra,message", [
    (SPEC.replace("law.b_r", "law.no_such_gain"), [], "unknown parameter 'law.no_such_gain'"),
    (SPEC.replace("[0.05, 0.1]", "[]"), [], "empty grid axis"),
    (SPEC.replace("[0.05, 0.1]", '["wide", 0.1]'), [], "expected a number, got 'wide'"),
    (SPEC.replace("perturbations = 2", 'perturbations = "2"'), [], "perturbations must be int"),
    (SPEC, ["--param", "law.a_r"], "--param must be NAME=VALUE"),
    (SPEC, ["--grid", "plant.mass_kg=heavy"], "expected a number, got 'heavy'"),
    (SPEC, ["--scheduler", "tcp://127.0.0.1:9", "--connect-timeout", "1"],
     "cannot connect to the Dask scheduler at tcp://127.0.0.1:9"),
])
def test_bad_input_is_a_one_line_error(tmp_path, capsys, text, extra, message):
    code = main(["sweep", str(write_spec(tmp_path, text)), "--out", str(tmp_path / "o"),
                 "--no-progress", *extra])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and err[0].startswith("hil sweep: error: ") and message in err[0], err


TWO_LAWS = """
name = "two-laws"
scenarios = ["round"]
controllers = ["et-acc", "et-acc-smooth"]
duration_s = 6
perturbations = 1
[grid]
"plant.mass_kg" = { scale = [0.8, 1.2] }
"""


def test_a_sweep_compares_several_laws_across_a_grid(tmp_path):
    out = tmp_path / "two"
    assert main(["sweep", str(write_spec(tmp_path, TWO_LAWS)), "--serial", "--out", str(out),
                 "--no-progress"]) == 0
    rows = read_table(out / "runs.parquet")
    assert [(r["controller"], r["plant.mass_kg"]) for r in rows] == [
        ("et-acc", 1184.0), ("et-acc", 1776.0), ("et-acc-smooth", 1184.0),
        ("et-acc-smooth", 1776.0)]
    for r in rows:  # the path-frame indices and the verdict are columns of every run
        assert r["status"] == "ok" and r["diverged_at_s"] is None
        assert 0.0 < r["cross_track_mean_m"] <= r["cross_track_max_m"]
    points = read_table(out / "points.parquet")
    assert [p["n_diverged"] for p in points] == [0, 0, 0, 0]
    assert all(p["cross_track_mean_m_median"] == r["cross_track_mean_m"]
               for p, r in zip(points, rows))
    summary = (out / "summary.md").read_text()
    assert "| controller | point | MTE-L_e [m] | MTE-ψ_e [rad] | cross-track [m] |" in summary
    for law in ("et-acc", "et-acc-smooth"):
        assert sum(line.startswith(f"| {law} | mass_kg=") for line in summary.splitlines()) == 2
    assert (out / "pareto_round.png").stat().st_size > 10_000
