"""hil.common.process.fork_module: a node forked from a process that has its
imports behaves as ``python -m hil ...`` does (exit status, log, signals).

Each case runs in a fresh interpreter (this pytest process may run threads
left by other tests, and fork_module refuses to fork then)."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import pytest

pytestmark = pytest.mark.skipif(not hasattr(os, "fork"), reason="no os.fork")

CASES = r'''
import json, signal, subprocess, sys, threading
from pathlib import Path
from hil.common.process import ForkRefused, fork_module, wait_ready
case, d = sys.argv[1], Path(sys.argv[2])
out = {}
if case == "record":
    child = fork_module("hil", ["record", "-i", "virtual", "-c", "fork-test", "--duration",
                                "0.05", "--out", str(d / "a.log"), "--summary",
                                str(d / "a.json")], d / "a.stderr.log")
    out["status"] = child.wait(timeout=60)
elif case == "usage":
    child = fork_module("hil", ["record", "--duration", "-1"], d / "bad.log")
    out["status"] = child.wait(timeout=60)
elif case == "signals":
    ready = d / "ready.plant"
    child = fork_module("hil", ["plant", "-i", "virtual", "-c", "fork-plant", "--summary",
                                str(d / "plant.json"), "--ready-file", str(ready)],
                        d / "plant.log")
    wait_ready(ready, child, "plant", 60.0)
    out["running"] = child.poll() is None
    child.send_signal(signal.SIGINT)
    out["sigint_status"] = child.wait(timeout=30)
    child.send_signal(signal.SIGINT)  # reaped: not signalled again, no error
    ready.unlink()
    other = fork_module("hil", ["plant", "-i", "virtual", "-c", "fork-plant-2",
                                "--ready-file", str(ready)], d / "plant2.log")
    wait_ready(ready, other, "plant", 60.0)
    try:
        other.wait(timeout=0.05)
    except subprocess.TimeoutExpired:
        out["timeout_expired"] = True
    other.kill()
    out["sigkill_status"] = other.wait(timeout=30)
elif case == "thread":
    release = threading.Event()
    worker = threading.Thread(target=release.wait)
    worker.start()
    try:
        fork_module("hil", ["--help"], d / "x.log")
    except ForkRefused as exc:
        out["refused"] = str(exc)
    release.set()
    worker.join()
print(json.dumps(out))
'''


def run_case(case: str, folder) -> dict:
    probe = subprocess.run([sys.executable, "-c", CASES, case, str(folder)], capture_output=True,
                           text=True, timeout=180)
    assert probe.returncode == 0, probe.stderr
    return json.loads(probe.stdout.strip().splitlines()[-1])


def test_a_forked_command_exits_and_writes_as_the_same_command_run_by_python(tmp_path):
    assert run_case("record", tmp_path) == {"status": 0}
    summary = json.loads((tmp_path / "a.json").read_text())
    assert (tmp_path / "a.log").is_file() and summary["frames"] == 0
    assert subprocess.run([sys.executable, "-m", "hil", "record", "-i", "virtual", "-c", "x",
                           "--duration", "0.05", "--out", str(tmp_path / "b.log"), "--summary",
                           str(tmp_path / "b.json")], capture_output=True,
                          timeout=120).returncode == 0
    assert json.loads((tmp_path / "b.json").read_text()).keys() == summary.keys()


def test_a_usage_error_is_the_status_and_the_one_line_message_in_the_log(tmp_path):
    assert run_case("usage", tmp_path) == {"status": 2}
    direct = subprocess.run([sys.executable, "-m", "hil", "record", "--duration", "-1"],
                            capture_output=True, text=True, timeout=120)
    assert direct.returncode == 2
    assert (tmp_path / "bad.log").read_text().strip().splitlines()[-1] == \
        direct.stderr.strip().splitlines()[-1]


def test_sigint_runs_the_nodes_stop_sequence_and_sigkill_kills(tmp_path):
    assert run_case("signals", tmp_path) == {
        "running": True, "sigint_status": 0, "timeout_expired": True,
        "sigkill_status": -signal.SIGKILL}
    assert json.loads((tmp_path / "plant.json").read_text())["node"] == "plant"


def test_no_fork_while_another_thread_runs(tmp_path):
    assert run_case("thread", tmp_path) == {"refused": "2 threads run in this process"}
    assert not (tmp_path / "x.log").exists()
