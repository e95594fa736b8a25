"""``hil run`` ended by SIGINT or SIGTERM (embedded paced at 1x, and threads):
the stop sequence runs, the run folder is complete, marked as interrupted, and
the exit status says so; an --out that holds a run is refused unless --force."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from hil.cli import main
from tests.waiting import wait_until

REPO = Path(__file__).resolve().parents[2]


def _start(out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "hil", "run", "--duration", "40", "--out", str(out),
         "--no-plots", "--no-busload", *extra],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"})


def _wait_for_samples(out: Path, process: subprocess.Popen, rows: int, timeout_s: float) -> None:
    """Until samples.csv has ``rows`` data rows (the run is under way)."""
    path = out / "samples.csv"
    if not wait_until(lambda: path.exists() and path.read_text().count("\n") > rows, timeout_s,
                      f"samples.csv had {rows} rows", (("hil run", process),)):
        raise AssertionError(f"no {rows} samples within {timeout_s} s")


@pytest.mark.parametrize("mode, signum", [
    ("--realtime", signal.SIGINT), ("--realtime", signal.SIGTERM),
    ("--threads", signal.SIGINT)])
def test_a_signal_ends_the_run_with_a_complete_folder(tmp_path: Path, mode: str,
                                                      signum: int) -> None:
    out = tmp_path / "run"
    process = _start(out, mode, "--state-timeout", "1.0")
    try:
        _wait_for_samples(out, process, rows=150, timeout_s=60)
        process.send_signal(signum)
        _stdout, stderr = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 130, stderr
    assert "Traceback" not in stderr
    assert "interrupted by signal" in stderr
    for name in ("bus.log", "samples.csv", "triggers.csv", "metrics.json", "run.json",
                 "controller_summary.json", "plant_summary.json", "recorder_summary.json",
                 "plant_applied.csv"):
        assert (out / name).is_file(), name
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["interrupted"] is True and metrics["run"]["interrupted"] is True
    controller = json.loads((out / "controller_summary.json").read_text())
    assert controller["stop_reason"] == "interrupted (signal)"
    assert controller["fault"] is None and controller["neutral_commands"] == 1
    # the indices cover the time that ran (here ≥ 1.5 s, < the 40 s asked for)
    samples = (out / "samples.csv").read_text().count("\n") - 1
    assert 150 <= samples < 4000 and samples == controller["samples"]
    # run.json says how long it ran (the last sample's time + Ts), and what was asked
    last_t = float((out / "samples.csv").read_text().splitlines()[-1].split(",")[0])
    info = json.loads((out / "run.json").read_text())
    assert info["duration_requested_s"] == 40.0
    assert info["duration_s"] == round(last_t + 0.01, 6) < 40.0
    assert metrics["run"]["duration_s"] == info["duration_s"]
    plant = json.loads((out / "plant_summary.json").read_text())
    assert plant["supervision"]["transitions"][-1][1:] == ["safe", "controller_stopping"]


def test_an_out_that_holds_a_run_is_refused_unless_force(tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    assert main(["run", "--duration", "1", "--out", str(out), "--no-plots",
                 "--no-busload"]) == 0
    first = (out / "samples.csv").read_bytes()
    assert main(["run", "--duration", "2", "--out", str(out), "--no-plots",
                 "--no-busload"]) == 2
    err = capsys.readouterr().err
    assert "already holds a run" in err and "--force" in err
    assert (out / "samples.csv").read_bytes() == first  # nothing touched
    (out / "notes.txt").write_text("mine")
    assert main(["run", "--duration", "2", "--out", str(out), "--no-plots", "--no-busload",
                 "--force"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["run"]["duration_s"] == 2.0
    assert (out / "notes.txt").read_text() == "mine"  # only the run's own files replaced


def test_a_signal_during_post_processing_marks_the_run_interrupted(tmp_path: Path,
                                                                   monkeypatch) -> None:
    """issue 20: SIGINT while the bus-load report was written gave exit 130 with
    ``interrupted: false``. Now every folder the command wrote says so."""
    import hil.busload.report as report

    real = report.write_run_report

    def interrupted_report(*args, **kwargs):
        os.kill(os.getpid(), signal.SIGINT)  # the user presses Ctrl-C here
        return real(*args, **kwargs)

    monkeypatch.setattr(report, "write_run_report", interrupted_report)
    previous = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    out = tmp_path / "run"
    try:
        code = main(["run", "--duration", "1", "--out", str(out), "--no-plots"])
    finally:
        signal.signal(signal.SIGINT, previous[0])
        signal.signal(signal.SIGTERM, previous[1])
    assert code == 130
    run = json.loads((out / "run.json").read_text())
    metrics = json.loads((out / "metrics.json").read_text())
    assert run["interrupted"] is True and run["interrupted_during"] == "post-processing"
    assert metrics["interrupted"] is True and metrics["run"]["interrupted"] is True
    assert (out / "busload.md").is_file()  # the report was still written
