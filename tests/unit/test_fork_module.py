"""hil_common.process.fork_module: a node forked from a process that has its
imports behaves as ``python -m hil ...`` does (exit status, log, signals)."""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time

import pytest

from hil_common.process import ForkRefused, fork_module, wait_ready

pytestmark = pytest.mark.skipif(not hasattr(__import__("os"), "fork"), reason="no os.fork")


def test_a_forked_command_exits_and_logs_as_the_same_command_run_by_python(tmp_path):
    def argv(stem: str) -> list[str]:
        return ["record", "-i", "virtual", "-c", "fork-test", "--duration", "0.05",
                "--out", str(tmp_path / f"{stem}.log"), "--summary", str(tmp_path / f"{stem}.json")]

    child = fork_module("hil", argv("a"), tmp_path / "a.stderr.log")
    assert child.wait(timeout=60) == 0
    summary = json.loads((tmp_path / "a.json").read_text())
    assert (tmp_path / "a.log").is_file() and summary["frames"] == 0
    assert subprocess.run([sys.executable, "-m", "hil", *argv("b")], capture_output=True,
                          timeout=120).returncode == 0
    assert json.loads((tmp_path / "b.json").read_text()).keys() == summary.keys()


def test_a_usage_error_is_the_status_and_the_one_line_message(tmp_path):
    child = fork_module("hil", ["record", "--duration", "-1"], tmp_path / "bad.log")
    assert child.wait(timeout=60) == 2
    text = (tmp_path / "bad.log").read_text()
    direct = subprocess.run([sys.executable, "-m", "hil", "record", "--duration", "-1"],
                            capture_output=True, text=True, timeout=120)
    assert direct.returncode == 2 and text.strip().splitlines()[-1] == \
        direct.stderr.strip().splitlines()[-1]


def test_sigint_runs_the_nodes_stop_sequence_and_sigkill_kills(tmp_path):
    ready = tmp_path / "ready.plant"
    child = fork_module("hil", ["plant", "-i", "virtual", "-c", "fork-plant", "--summary",
                                str(tmp_path / "plant.json"), "--ready-file", str(ready)],
                        tmp_path / "plant.log")
    wait_ready(ready, child, "plant", 60.0)
    assert child.poll() is None
    child.send_signal(signal.SIGINT)
    assert child.wait(timeout=30) == 0
    assert json.loads((tmp_path / "plant.json").read_text())["node"] == "plant"
    child.send_signal(signal.SIGINT)  # reaped: not signalled again (no error)

    ready.unlink()
    other = fork_module("hil", ["plant", "-i", "virtual", "-c", "fork-plant-2",
                                "--ready-file", str(ready)], tmp_path / "plant2.log")
    wait_ready(ready, other, "plant", 60.0)
    with pytest.raises(subprocess.TimeoutExpired):
        other.wait(timeout=0.05)
    other.kill()
    assert other.wait(timeout=30) == -signal.SIGKILL


def test_no_fork_while_another_thread_runs(tmp_path):
    release = threading.Event()
    worker = threading.Thread(target=release.wait, daemon=True)
    worker.start()
    try:
        with pytest.raises(ForkRefused, match="2 threads"):
            fork_module("hil", ["--help"], tmp_path / "x.log")
    finally:
        release.set()
        worker.join(timeout=5)
    deadline = time.monotonic() + 5
    while threading.active_count() > 1 and time.monotonic() < deadline:
        time.sleep(0.01)
