"""``hil sweep`` end to end: a tiny sweep on a local Dask cluster (127.0.0.1,
2 workers) equals the same runs done serially, bit for bit; the same command
with --scheduler against a ``dask scheduler`` and a ``dask worker`` started
here as processes on loopback (as in two terminals); batches; resume from the
Parquet journal (and from an earlier version's runs.jsonl); Ctrl-C as a
terminal sends it (SIGINT to the process group); a failing point recorded;
bad input as one-line errors. Runs of 6 s keep it small."""
from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from hil.cli import main
from hil.sweep.execute import Journal
from hil.sweep.table import TIMING_COLUMNS, read_table
from tests.waiting import wait_until

ROOT = Path(__file__).resolve().parents[2]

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
        assert r["tst_t"] == r["traction_frames"] > 0
        assert r["command_bits"] > 79 * r["command_frames"]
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
    journal = Journal(out)
    assert len(journal.parts()) == 1  # compacted at the end of the sweep
    assert len(journal.load()) == 8 and not (out / "runs.jsonl").exists()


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


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stop(process: subprocess.Popen) -> None:
    if process.poll() is None:
        process.terminate()
        try:
            process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout=30)


def test_an_existing_cluster_of_dask_processes_on_loopback(serial, tmp_path):
    """docs/sweep.md: ``dask scheduler`` and ``dask worker`` in two terminals,
    then ``hil sweep --scheduler tcp://127.0.0.1:PORT`` (here with 3 runs per task)."""
    _, serial_out = serial
    dask = str(Path(sys.executable).with_name("dask"))
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    info = tmp_path / "scheduler.json"
    scheduler = subprocess.Popen(
        [dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard",
         "--scheduler-file", str(info)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    worker = None
    try:
        assert wait_until(info.exists, 60.0), "dask scheduler did not start"
        worker = subprocess.Popen(
            [dask, "worker", address, "--nthreads", "1", "--nworkers", "1", "--host",
             "127.0.0.1", "--no-dashboard"], stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL)
        from distributed import Client

        with Client(address, timeout="30s") as probe:
            probe.wait_for_workers(1, timeout=120)
            listening = [address, *probe.scheduler_info()["workers"]]
        assert all(a.startswith("tcp://127.0.0.1:") for a in listening), listening
        out = tmp_path / "remote"
        assert main(["sweep", str(write_spec(tmp_path)), "--scheduler", address, "--batch", "3",
                     "--out", str(out), "--no-progress", "--no-plots"]) == 1
        assert worker.poll() is None and scheduler.poll() is None  # the cluster stays up
    finally:
        if worker is not None:
            stop(worker)
        stop(scheduler)
    assert comparable(read_table(out / "runs.parquet")) == \
        comparable(read_table(serial_out / "runs.parquet"))
    summary = (out / "summary.md").read_text()
    assert f"Dask cluster at {address}" in summary and "3 runs per task" in summary


def test_resume_skips_finished_runs(tmp_path, capsys, caplog):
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
    journal = Journal(out)
    rows = list(journal.load().values())
    assert len(rows) == 4 and len(journal.parts()) == 1
    # as an interrupted sweep leaves it: parts of its own, one of them damaged
    # (a disk error; an interrupted write leaves only a hidden .tmp), a .tmp beside
    journal.parts()[0].unlink()
    journal.append(rows[:2])
    journal.append(rows[2:3])
    damaged = journal.append(rows[3:])
    damaged.write_bytes(damaged.read_bytes()[:40])
    (journal.dir / ".part-00-0-0.parquet.tmp").write_bytes(b"PAR1 half")
    with caplog.at_level("WARNING", logger="hil.sweep.execute"):
        assert main(args) == 0
    assert "1 run now" in capsys.readouterr().out
    assert "unreadable journal part: ignored" in caplog.text
    assert len(read_table(out / "runs.parquet")) == 4
    assert len(journal.parts()) == 1 and not list(journal.dir.glob(".*.tmp"))
    # other code, other keys: nothing is reused
    assert main([*args, "--param", "law.k_r=4.5"]) == 0
    assert "4 run now" in capsys.readouterr().out


def test_the_runs_jsonl_journal_of_an_earlier_version_is_read(tmp_path, capsys):
    spec = write_spec(tmp_path, SPEC.replace('"plant.tyre_speed_floor_mps" = [5.0, 0.0]', ""))
    out = tmp_path / "legacy"
    args = ["sweep", str(spec), "--serial", "--out", str(out), "--no-progress", "--no-plots"]
    assert main(args) == 0
    rows = list(Journal(out).load().values())
    (out / "journal").rename(tmp_path / "moved")
    lines = [json.dumps(r) for r in rows]  # one line per run, the last one torn
    (out / "runs.jsonl").write_text("\n".join(lines[:3]) + "\n" + lines[3][:25])
    assert main(args) == 0
    assert "1 run now" in capsys.readouterr().out
    assert len(Journal(out).load()) == 4


def test_retry_failed_runs_them_again(serial, tmp_path, capsys):
    _, serial_out = serial
    out = tmp_path / "retry"
    out.mkdir()
    journal = Journal(out)
    journal.append(list(Journal(serial_out).load().values()))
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


INTERRUPTED = ("hil sweep: interrupted; the runs done so far are in the journal, run the same "
               "command again to resume")
# 600 runs of 10 s (~6 ms each): long enough to be interrupted in the middle
LONG_SPEC = """
name = "long"
scenarios = ["round"]
controllers = ["et-acc"]
duration_s = 10
perturbations = 600
"""


def sweep_process(spec: Path, out: Path, *extra: str) -> subprocess.Popen:
    """``hil sweep`` in a session of its own, so a SIGINT to its process
    group reaches it and the cluster it starts, as a terminal's Ctrl-C does."""
    return subprocess.Popen(
        [sys.executable, "-m", "hil", "sweep", str(spec), "--out", str(out), "--no-progress",
         "--no-plots", *extra], cwd=ROOT, start_new_session=True, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})


def interrupt(process: subprocess.Popen, when, timeout_s: float = 180.0) -> tuple[str, str]:
    try:
        assert wait_until(lambda: when() or process.poll() is not None, timeout_s)
        assert process.poll() is None, "the sweep ended before it could be interrupted"
        os.killpg(process.pid, signal.SIGINT)
        return process.communicate(timeout=120)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()


@pytest.mark.parametrize("where", ["--workers=2", "--serial"])
def test_ctrl_c_is_one_line_keeps_the_journal_and_exits_130(tmp_path, where):
    spec = write_spec(tmp_path, LONG_SPEC)
    out = tmp_path / "out"
    process = sweep_process(spec, out, where, "--batch", "20")
    journal = Journal(out)
    _stdout, stderr = interrupt(process, lambda: len(journal.parts()) >= 2)
    assert process.returncode == 130
    assert stderr.splitlines() == [INTERRUPTED], stderr
    done = journal.load()
    assert 40 <= len(done) < 600 and all(r["status"] == "ok" for r in done.values())
    # the same command again runs only what the journal lacks, and keeps what it had
    resumed = subprocess.run(
        [sys.executable, "-m", "hil", "sweep", str(spec), "--out", str(out), "--no-progress",
         "--no-plots", "--serial"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr
    assert f"600 runs (1 points), {600 - len(done)} run now" in resumed.stdout
    assert f"{len(done)} from the journal" in resumed.stdout
    final = Journal(out).load()
    assert len(final) == 600
    assert all(final[key] == row for key, row in done.items())


def test_ctrl_c_while_the_local_cluster_starts(tmp_path):
    """The moment the earlier version printed tracebacks of half-started workers."""
    spec = write_spec(tmp_path, LONG_SPEC)
    out = tmp_path / "out"
    process = sweep_process(spec, out, "--workers", "2")
    _, stderr = interrupt(process, (out / "spec.json").exists)  # written before the cluster
    assert process.returncode == 130, stderr
    assert stderr.splitlines() == [INTERRUPTED], stderr
