"""The VM runner passes the guest command's output and exit status through.

These run on the host (marker ``vm_host``) and boot the test VM a few times
(about 10 s each under TCG). They are the proof that a failing test inside
the VM really fails the tier: a non-zero exit in the guest comes back as the
same non-zero exit of ``deploy/vm/run.sh`` (and of ``run-hil-tier.sh``).
"""
from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[2]
VM_RUNNER = REPO_ROOT / "deploy" / "vm" / "run.sh"

pytestmark = [pytest.mark.hil, pytest.mark.vm_host]


def run_in_vm(*command: str, options: tuple[str, ...] = (), timeout_s: float = 300,
              env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(VM_RUNNER), *options, "--", *command], cwd=REPO_ROOT, capture_output=True,
        text=True, timeout=timeout_s, env={**os.environ, **(env or {})})


def test_nonzero_exit_status_and_both_streams_pass_through():
    result = run_in_vm(
        "sh", "-c",
        'echo "out in_vm=$HIL_IN_VM var=$HIL_TEST_MARKER cwd=$(pwd)"; echo "err line" >&2; '
        "test -d /sys/class/net/vcan0 && test -d /sys/class/net/vcan1 && echo both-vcans-up; "
        "exit 3",
        options=("--vcan1",), env={"HIL_TEST_MARKER": "with space & $dollar"})
    assert result.returncode == 3, result.stderr
    assert f"out in_vm=1 var=with space & $dollar cwd={REPO_ROOT}" in result.stdout
    assert "both-vcans-up" in result.stdout
    assert "err line" in result.stderr
    assert "err line" not in result.stdout
    assert "exit status 3" in result.stderr  # the runner's one-line summary


def test_false_in_the_guest_fails_the_runner():
    result = run_in_vm("false")
    assert result.returncode == 1, result.stderr


def test_python_of_the_checkout_runs_in_the_guest_on_socketcan():
    code = ("import socket, sys; s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, "
            "socket.CAN_RAW); s.bind(('vcan0',)); print('bound', sys.prefix)")
    result = run_in_vm(str(REPO_ROOT / ".venv" / "bin" / "python"), "-c", code)
    assert result.returncode == 0, result.stderr
    assert "bound" in result.stdout


def test_hung_guest_is_killed_at_the_time_limit():
    started = time.monotonic()
    result = run_in_vm("sleep", "600", options=("--timeout", "30"))
    elapsed_s = time.monotonic() - started
    assert result.returncode == 124, result.stderr
    assert "time limit of 30 s" in result.stderr
    assert elapsed_s < 300  # killed, not left to run its 600 s
