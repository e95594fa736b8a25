"""Bus load on real SocketCAN (vcan0) against can-utils: canbusload -e and candump.

* ``canbusload -t -e vcan0@500000`` runs while ``cangen`` sends random
  standard and extended frames; ``candump -L`` logs them. Our exact-mode
  figures for the same seconds (the log re-phased to canbusload's seconds)
  agree with canbusload's integer percent within 1 point.
* The live listener on a loaded bus (about 4,000 8-byte frames/s from
  ``cangen``) misses nothing compared with candump's count.
"""
from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest
from tierutil import Peers, count_lines, wait_until

from hil.busload.canbusload import compare_log_with_canbusload, format_comparison
from hil.busload.offline import read_candump_log

pytestmark = pytest.mark.hil

IN_VM = os.environ.get("HIL_IN_VM") == "1"
FRAMES = 2000  # cangen frames of the canbusload comparison, half standard, half extended
FLOOD = 20000  # cangen frames of the listener's flood


def tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        if IN_VM:
            pytest.fail(f"{name} (can-utils) missing inside the test VM")
        pytest.skip(f"{name} (can-utils) not installed: apt-get install can-utils")
    return path


def keep_artifacts(*paths: Path, text: str | None = None, name: str = "") -> None:
    """Copy what the tier measured to $HIL_ARTIFACTS (if set) for the report."""
    root = os.environ.get("HIL_ARTIFACTS")
    if not root:
        return
    target = Path(root) / "busload"
    target.mkdir(parents=True, exist_ok=True)
    for path in paths:
        shutil.copy(path, target / f"{name}{path.name}")
    if text is not None:
        (target / f"{name}summary.txt").write_text(text + "\n")


def test_exact_figures_agree_with_canbusload(vcan_channel, tmp_path):
    cangen = tool("cangen")
    for name in ("canbusload", "candump"):
        tool(name)  # skipped without can-utils on a host
    peers = Peers(tmp_path, vcan_channel)
    try:
        # ~250 frames/s random standard frames, then extended ones (random ID, DLC,
        # data): 8 s on a host, ~60 s in the test VM (a gap there takes ~30 ms)
        for extra in ([], ["-e"]):
            subprocess.run([cangen, vcan_channel, "-g", "4", "-I", "r", "-L", "r", "-D", "r",
                            "-n", str(FRAMES // 2), *extra], check=True, timeout=120)
    finally:
        peers.stop()
    assert peers.expected_frames == FRAMES, "frames on the interface besides cangen's"
    cb_out, log = peers.canbusload_path, peers.candump_log
    table = read_candump_log(log)
    assert len(table) == FRAMES, "candump lost frames"
    report = compare_log_with_canbusload(cb_out.read_text(errors="replace"), table,
                                         bitrate=500_000, interface=vcan_channel)
    print(format_comparison(report))
    keep_artifacts(cb_out, log, text=format_comparison(report), name="canbusload_")
    assert report["warnings"] == []
    assert len(report["pairs"]) >= 6
    assert report["within_tolerance"], format_comparison(report)
    # canbusload's seconds as runs of candump's frames: the same exact lengths, bit for bit
    seq = report["sequence"]
    assert seq["frames_canbusload"] == seq["frames_log"] == FRAMES
    assert seq["seconds"] >= 6
    assert seq["bit_exact_seconds"] == seq["seconds"], format_comparison(report)


def test_listener_misses_nothing_on_a_loaded_bus(vcan_channel, socketcan_bus_factory, tmp_path):
    from hil.busload.listener import BusLoadListener
    from hil.busload.meter import BusLoadMeter

    cangen = tool("cangen")
    tool("candump")  # skipped without can-utils on a host
    meter = BusLoadMeter(500_000)
    listener = BusLoadListener(socketcan_bus_factory(), meter).start()  # bound: it has a socket
    peers = Peers(tmp_path, vcan_channel, canbusload=False)
    try:
        # 0.25 ms gap: ~4,000 8-byte frames/s, a fully loaded 500 kbit/s bus
        subprocess.run([cangen, vcan_channel, "-g", "0.25", "-I", "100", "-L", "8", "-D", "i",
                        "-n", str(FLOOD)], check=True, timeout=300)
        # the slow guest drains the kernel's queue well after cangen ends: wait
        # until the listener has every frame (300 s at most); anything else on
        # the interface shows in the peers' count
        wait_until(lambda: listener.received >= FLOOD, 300.0, "the listener has every frame")
    finally:
        stats = listener.stop()
        peers.stop()
    log = peers.candump_log
    dumped = count_lines(log)
    print(f"candump {dumped} frames, listener {stats}")
    keep_artifacts(text=f"candump {dumped} frames, listener {stats}", name="listener_")
    assert peers.expected_frames == dumped == FLOOD  # nothing else on the interface
    assert stats["received"] == dumped, stats
    assert stats["dropped"] == 0 and stats["processed"] == dumped
    assert meter.frames == dumped
