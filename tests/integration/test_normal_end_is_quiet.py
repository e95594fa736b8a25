"""A run that ends as planned says so at INFO: no WARNING line on stderr
(the controller's stop sequence latches the plant's safe state with fault
controller_stopping, which is the end of the run, not a fault). A real fault
still warns."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.linkids import HEX_HB

REPO = Path(__file__).resolve().parents[2]


def _hil(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hil", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=300, env={**os.environ, "PYTHONUNBUFFERED": "1"})


def _warnings(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if "WARNING" in line or "ERROR" in line]


@pytest.mark.parametrize("extra", [
    ("--scenario", "round", "--compare-periodic"),
    ("--car", "TESLA_MODEL_3", "--scenario", "round-smooth")], ids=["link", "car"])
def test_a_planned_end_prints_no_warning(tmp_path: Path, extra: tuple[str, ...]) -> None:
    done = _hil("run", *extra, "--duration", "4", "--out", str(tmp_path / "run"), "-v")
    assert done.returncode == 0, done.stderr
    assert _warnings(done.stderr) == []
    # -v shows the INFO line that says what happened instead
    assert "stopped at t=" in done.stderr and "planned stop" in done.stderr


def test_a_fault_still_warns(tmp_path: Path) -> None:
    """The controller silenced at 1 s: heartbeat lost is a fault, and says so."""
    done = _hil("run", "--duration", "3", "--fault", f"tx:drop=1@{HEX_HB}@1s+2s", "--no-plots",
                "--no-busload", "--out", str(tmp_path / "run"))
    assert "WARNING" in done.stderr and "SAFE STATE" in done.stderr, done.stderr
    assert "heartbeat_lost" in done.stderr
