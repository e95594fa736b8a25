"""can-utils read a run's bus log: ``log2asc`` converts it, ``canplayer`` replays
it onto vcan0.

An embedded run (simulated clock) logs epoch times, the run's start second
plus simulated time (run.json ``log_time_offset_s``): ``log2asc`` writes one
ASC header dated on that day (a log starting at 0, in 1970, made it repeat its
header for every frame of the first second) and the frames at their times
relative to the first; python-can's ASC reader reads them back equal.
``canplayer`` sends every frame of the log on vcan0 at its time (candump there
sees the same IDs and bytes, in order). A 2 s run: short in the VM.
"""
from __future__ import annotations

import datetime
import json
import subprocess
from pathlib import Path

import can
import pytest
from tierutil import Peers, hil_command, need_tool

pytestmark = pytest.mark.hil

RUN_S = 2.0  # simulated seconds of the run (about 2.4 s of log with the stop sequence)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("canutils") / "run"
    subprocess.run(hil_command("run", "--duration", f"{RUN_S:g}", "--no-plots", "--no-busload",
                               "--out", str(out)), check=True, timeout=600)
    return out


def _frames(path: Path) -> list[can.Message]:
    return [m for m in can.LogReader(str(path)) if not m.is_error_frame]


def test_log2asc_converts_the_log_with_one_header(run_dir: Path, tmp_path: Path) -> None:
    log2asc = need_tool("log2asc")
    frames = _frames(run_dir / "bus.log")
    offset = json.loads((run_dir / "run.json").read_text())["log_time_offset_s"]
    assert frames[0].timestamp == offset > 1.7e9  # the run's first frame at t = 0
    channel = str(frames[0].channel)  # the log's interface name ("virtual0")
    asc = tmp_path / "bus.asc"
    subprocess.run([log2asc, "-I", str(run_dir / "bus.log"), "-O", str(asc), channel],
                   check=True, timeout=120)
    lines = asc.read_text().splitlines()
    assert sum(line.startswith("base hex") for line in lines) == 1
    dated = [line for line in lines if line.startswith("date ")]
    year = datetime.datetime.fromtimestamp(offset).year
    assert len(dated) == 1 and str(year) in dated[0], dated
    back = [m for m in can.ASCReader(str(asc)) if not m.is_error_frame]
    assert [(m.arbitration_id, bytes(m.data)) for m in back] == \
        [(m.arbitration_id, bytes(m.data)) for m in frames]
    # ASC times are relative to the first frame, to the microsecond
    assert [round(m.timestamp, 6) for m in back] == \
        [round(m.timestamp - frames[0].timestamp, 6) for m in frames]


def test_canplayer_replays_the_log_on_vcan(run_dir: Path, tmp_path: Path,
                                           vcan_channel: str) -> None:
    canplayer = need_tool("canplayer")
    frames = _frames(run_dir / "bus.log")
    channel = str(frames[0].channel)
    peers = Peers(tmp_path, vcan_channel, canbusload=False)
    try:
        # the log's interface played on the tier's channel, at the log's times
        subprocess.run([canplayer, "-I", str(run_dir / "bus.log"), f"{vcan_channel}={channel}"],
                       check=True, timeout=120)
    finally:
        peers.stop()
    assert peers.caught_up and peers.expected_frames == len(frames)
    seen = _frames(peers.candump_log)
    assert [(m.arbitration_id, bytes(m.data)) for m in seen] == \
        [(m.arbitration_id, bytes(m.data)) for m in frames]
