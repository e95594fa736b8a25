"""What the hil tier's test modules share: paths, the time scale, the node
commands, can-utils peers, the cantools decode of a candump log."""
from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest

from hil_common.codec import DEFAULT_DBC_PATH

REPO_ROOT = Path(__file__).resolve().parents[2]
ARTIFACTS = Path(os.environ.get("HIL_ARTIFACTS", REPO_ROOT / "build" / "hil-artifacts"))
TIME_SCALE = float(os.environ.get("HIL_TIER_TIME_SCALE", "0.1"))
# simulated seconds of the event-triggered run: 20 s of round by default (200 s of
# wall time in the VM; the CI budget); HIL_TIER_DURATION_S=0 runs the whole scenario
_EVENT_DURATION = float(os.environ.get("HIL_TIER_DURATION_S", "20"))
EVENT_DURATION_S = _EVENT_DURATION if _EVENT_DURATION > 0 else None
PERIODIC_DURATION_S = float(os.environ.get("HIL_TIER_PERIODIC_DURATION_S", "5"))
RATE_1X_DURATION_S = float(os.environ.get("HIL_TIER_1X_DURATION_S", "3"))
BITRATE = 500_000
SCENARIO = "round"
STARTUP_ALLOWANCE_S = 600.0  # process start-up in the VM (imports over 9p, JIT): generous

ID_T, ID_D, ID_HB, ID_POSE, ID_MOTION, ID_STATUS = 0x0C8, 0x0C9, 0x0CA, 0x100, 0x101, 0x110
CONTROLLER_IDS = (ID_T, ID_D, ID_HB)
PLANT_IDS = (ID_POSE, ID_MOTION, ID_STATUS)


def hexkey(frame_id: int) -> str:
    return f"0x{frame_id:03X}"


def hil_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "hil", *args]


def need_tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        pytest.fail(f"{name} not found: install can-utils (deploy/vm/install-deps.sh)")
    return path


class Peers:
    """candump -l and canbusload -e on the channel, for the length of a run."""

    def __init__(self, run_dir: Path, channel: str) -> None:
        self.run_dir = run_dir
        self.candump_dir = run_dir / "candump"
        self.candump_dir.mkdir(parents=True, exist_ok=True)
        self.canbusload_path = run_dir / "canbusload.txt"
        self._canbusload_out = open(self.canbusload_path, "w")
        self._candump_err = open(run_dir / "candump.stderr.log", "w")
        self.candump = subprocess.Popen([need_tool("candump"), "-l", channel],
                                        cwd=self.candump_dir, stdout=self._candump_err,
                                        stderr=subprocess.STDOUT)
        self.canbusload = subprocess.Popen(
            [need_tool("canbusload"), "-t", "-e", f"{channel}@{BITRATE}"],
            stdout=self._canbusload_out, stderr=subprocess.STDOUT)
        time.sleep(1.0)  # both are C programs: bound to the socket long before this
        for name, process in (("candump", self.candump), ("canbusload", self.canbusload)):
            if process.poll() is not None:
                pytest.fail(f"{name} exited at once with status {process.returncode}")

    def stop(self) -> None:
        # canbusload prints a block once a second: let it print the last full
        # second after the traffic ended, so its blocks cover every frame
        time.sleep(2.5)
        for process in (self.candump, self.canbusload):
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
        for process in (self.candump, self.canbusload):
            try:
                process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        self._canbusload_out.close()
        self._candump_err.close()

    @property
    def candump_log(self) -> Path:
        logs = sorted(self.candump_dir.glob("candump-*.log"))
        assert len(logs) == 1, f"expected one candump -l log in {self.candump_dir}: {logs}"
        return logs[0]


_DECODED = re.compile(r"^\(\s*[\d.]+\)\s+(\S+)\s+([0-9A-Fa-f]+)#([0-9A-Fa-f]*)\s+::\s+(.*)$")


def cantools_decode(log: Path, out: Path) -> dict:
    """The cantools CLI over the candump log: counts per ID and per message name."""
    with open(log, "rb") as stdin:
        result = subprocess.run(
            [sys.executable, "-m", "cantools", "decode", "--single-line", str(DEFAULT_DBC_PATH)],
            stdin=stdin, capture_output=True, text=True, timeout=1200)
    out.write_text(result.stdout)
    assert result.returncode == 0, result.stderr[-2000:]
    per_id: Counter = Counter()
    per_name: Counter = Counter()
    undecoded = []
    lines = result.stdout.splitlines()
    for line in lines:
        match = _DECODED.match(line)
        if match is None:
            undecoded.append(line)
            continue
        frame_id = int(match.group(2), 16)
        decoded = match.group(4)
        name = decoded.split("(", 1)[0]
        if not decoded.endswith(")") or name.startswith("Unknown"):
            undecoded.append(line)
        per_id[frame_id] += 1
        per_name[name] += 1
    return {"lines": len(lines), "per_id": per_id, "per_name": per_name,
            "undecoded": undecoded}


def read_json(path: Path) -> dict:
    return json.loads(path.read_text())


def miss_rate(plant_summary: dict) -> dict:
    timing = plant_summary["timing"]
    cycles = int(timing["cycles"])
    overruns = int(timing["overruns"])
    return {"time_scale": timing.get("time_scale"), "cycles": cycles, "overruns": overruns,
            "miss_rate": overruns / cycles if cycles else None,
            "lateness_ms": timing.get("lateness_ms"),
            "period_nominal_ms": timing.get("period_nominal_ms")}


def stop_process(process: subprocess.Popen, timeout_s: float = 60.0) -> int:
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
    return process.returncode


def wait_for_file(path: Path, process: subprocess.Popen, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not path.exists():
        if process.poll() is not None:
            pytest.fail(f"{process.args[3]} exited with {process.returncode} before it was ready")
        if time.monotonic() > deadline:
            pytest.fail(f"{path.name} not written after {timeout_s:.0f} s")
        time.sleep(0.1)
