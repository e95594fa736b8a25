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
from collections import Counter
from pathlib import Path

import pytest

from hil.common.codec import DEFAULT_DBC_PATH
from tests.linkids import (
    ID_AUTH,
    ID_CHALLENGE,
    ID_D,
    ID_HB,
    ID_MOTION,
    ID_POSE,
    ID_STATUS,  # the link's IDs, from the DBC
    ID_SYNC,
    ID_T,
)
from tests.waiting import wait_until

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

CONTROLLER_IDS = (ID_T, ID_D, ID_HB)
PLANT_IDS = (ID_POSE, ID_MOTION, ID_STATUS)
# what an authenticated link adds (the tier's nodes get a throw-away key: conftest.py)
SECOC_CONTROLLER_IDS = (ID_CHALLENGE,)
SECOC_PLANT_IDS = (ID_AUTH, ID_SYNC)


def hexkey(frame_id: int) -> str:
    return f"0x{frame_id:03X}"


def hil_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "hil", *args]


def need_tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        pytest.fail(f"{name} not found: install can-utils (deploy/vm/install-deps.sh)")
    return path


def rx_all_receivers(channel: str) -> set[tuple[str, str]]:
    """The raw CAN sockets that receive every frame of ``channel``: (function,
    userdata) of each of the channel's entries in the kernel's rx_all list
    (``/proc/net/can/rcvlist_all``; a socket without filters is there from its
    bind on)."""
    found = set()
    for line in Path("/proc/net/can/rcvlist_all").read_text().splitlines():
        fields = line.split()
        if len(fields) == 7 and fields[0] == channel:
            found.add((fields[3], fields[4]))
    return found


def frames_sent_on(channel: str) -> int:
    """Every frame any socket has sent on ``channel`` since it came up (the
    interface's tx_packets: vcan counts each one)."""
    return int(Path(f"/sys/class/net/{channel}/statistics/tx_packets").read_text())


def count_lines(path: Path) -> int:
    with open(path, "rb") as handle:
        return handle.read().count(b"\n")


class Peers:
    """``candump -L`` and ``canbusload -t -e`` on the channel, for the length of
    a run: started, and waited for until the kernel lists both sockets as
    receivers; stopped once both have output every frame the interface sent
    meanwhile (candump flushes each frame, canbusload each 1 s block)."""

    BIND_TIMEOUT_S = 60.0
    CATCH_UP_TIMEOUT_S = 60.0

    def __init__(self, run_dir: Path, channel: str, canbusload: bool = True) -> None:
        self.run_dir = run_dir
        self.channel = channel
        self.candump_dir = run_dir / "candump"
        self.candump_dir.mkdir(parents=True, exist_ok=True)
        self.candump_log = self.candump_dir / "candump.log"
        self.canbusload_path = run_dir / "canbusload.txt"
        self._outputs = [open(self.candump_log, "wb")]
        self._candump_err = open(run_dir / "candump.stderr.log", "w")
        self.sent_at_start: int | None = None  # the interface's count once they receive
        self.expected_frames: int | None = None  # frames sent while they ran (at stop)
        self.caught_up: bool | None = None
        before = rx_all_receivers(channel)
        self.processes = [("candump", subprocess.Popen(
            [need_tool("candump"), "-L", channel], stdout=self._outputs[0],
            stderr=self._candump_err))]
        self._frame_counts = [self.candump_frames]
        if canbusload:
            self._outputs.append(open(self.canbusload_path, "w"))
            self.processes.append(("canbusload", subprocess.Popen(
                [need_tool("canbusload"), "-t", "-e", f"{channel}@{BITRATE}"],
                stdout=self._outputs[1], stderr=subprocess.STDOUT)))
            self._frame_counts.append(self.canbusload_frames)
        if not wait_until(lambda: len(rx_all_receivers(channel) - before) >= len(self.processes),
                          self.BIND_TIMEOUT_S, "they receive", tuple(self.processes)):
            self.stop()
            pytest.fail(f"{[n for n, _ in self.processes]} not receiving on {channel} after "
                        f"{self.BIND_TIMEOUT_S:.0f} s")
        self.sent_at_start = frames_sent_on(channel)

    def candump_frames(self) -> int:
        return count_lines(self.candump_log)

    def canbusload_frames(self) -> int:
        from hil.busload.canbusload import parse_canbusload

        text = self.canbusload_path.read_text(errors="replace")
        text = text[:text.rfind("\n") + 1]  # complete lines only: it may be writing a block
        return sum(s.frames for s in parse_canbusload(text) if s.interface == self.channel)

    def stop(self) -> None:
        """Wait (up to CATCH_UP_TIMEOUT_S) until both peers output every frame
        sent on the channel since they started, then stop them. Not caught up
        in time: stopped anyway; the counts the tests compare then differ."""
        if self.sent_at_start is not None and self.expected_frames is None:
            expected = self.expected_frames = frames_sent_on(self.channel) - self.sent_at_start
            self.caught_up = wait_until(lambda: all(c() >= expected for c in self._frame_counts),
                                        self.CATCH_UP_TIMEOUT_S, "the peers caught up")
        for _, process in self.processes:
            stop_process(process, timeout_s=20.0)
        for handle in (*self._outputs, self._candump_err):
            handle.close()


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
    """Until ``path`` exists (a node's ready file); fails if the node exits first."""
    if not wait_until(path.exists, timeout_s, f"{path.name} was written",
                      ((str(process.args[3]), process),)):
        pytest.fail(f"{path.name} not written after {timeout_s:.0f} s")
