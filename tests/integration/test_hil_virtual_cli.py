"""The ``hil run / plant / controller / record`` commands (virtual bus)."""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from hil.cli import main
from tests.linkids import HEX_HB, HEX_POSE, HEX_T, STATE_PERIOD_S


def test_hil_run_embedded_writes_the_run_folder(tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    assert main(["run", "--scenario", "round", "--duration", "6", "--out", str(out),
                 "--no-plots"]) == 0
    printed = capsys.readouterr()
    assert "metrics:" in printed.out and "wrote" in printed.out
    assert "hil run (embedded): t =" in printed.err  # progress
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["run"]["mode"] == "embedded" and metrics["fault"] is None
    assert sum(1 for _ in can.LogReader(str(out / "bus.log"))) == \
        json.loads((out / "recorder_summary.json").read_text())["frames"]


def test_hil_run_rdc_defaults_to_periodic(tmp_path: Path) -> None:
    out = tmp_path / "rdc"
    assert main(["run", "--controller", "rdc", "--duration", "5.5", "--out", str(out),
                 "--no-plots"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["tst_t"] == metrics["tst_delta"] == 550


def test_hil_plant_alone_goes_to_the_safe_state(tmp_path: Path) -> None:
    summary = tmp_path / "plant.json"
    assert main(["plant", "-i", "virtual", "-c", f"solo-{os.getpid()}", "--duration", "0.5",
                 "--summary", str(summary)]) == 0
    data = json.loads(summary.read_text())
    assert data["supervision"]["fault"] == "never_armed"
    assert data["frames_sent"][HEX_POSE] == round(0.5 / STATE_PERIOD_S)  # 0.5 s of state
    assert data["timing"]["cycles"] == round(0.5 / STATE_PERIOD_S)  # one deadline per state frame


def test_hil_record_alone(tmp_path: Path) -> None:
    log = tmp_path / "x.log"
    assert main(["record", "-i", "virtual", "-c", "rec-solo", "--duration", "0.2",
                 "--out", str(log), "--summary", str(tmp_path / "r.json")]) == 0
    assert json.loads((tmp_path / "r.json").read_text())["frames"] == 0
    assert log.exists()


def test_hil_commands_without_a_bus_config_fail_clearly(tmp_path: Path, monkeypatch,
                                                       capsys) -> None:
    for name in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_CONFIG"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setattr(can, "rc", {})
    for argv in (["plant", "--duration", "0.1"], ["record", "--duration", "0.1"],
                 ["controller", "--out", str(tmp_path)]):
        assert main(argv) == 2
        assert "CAN interface configured" in capsys.readouterr().err


def test_controller_process_stops_cleanly_on_sigint(tmp_path: Path) -> None:
    """Ctrl-C: the stop sequence (stopping heartbeats), the outputs, exit 0."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "hil", "controller", "-i", "virtual", "-c", "sigint-test",
         "--out", str(tmp_path), "--ready-file", str(tmp_path / "ready")],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 60
        while not (tmp_path / "ready").exists():
            assert proc.poll() is None, proc.stdout.read().decode()
            assert time.monotonic() < deadline
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)  # its handler is installed before the ready file
        output, _ = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, output.decode()
    summary = json.loads((tmp_path / "controller_summary.json").read_text())
    assert summary["stop_reason"].startswith("interrupted")
    assert summary["mode"] == "stopping" and summary["finished"]
    assert summary["frames_sent"].get(HEX_T) is None  # never armed: no command at all
    assert summary["frames_sent"][HEX_HB] >= 4  # idle heartbeats + stopping heartbeats


def _socketcan_available() -> bool:
    try:
        sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except (OSError, AttributeError):
        return False
    sock.close()
    return True


@pytest.mark.skipif(_socketcan_available(), reason="this host has SocketCAN")
def test_hil_run_on_socketcan_without_kernel_support_fails_clearly(tmp_path: Path,
                                                                    capsys) -> None:
    assert main(["run", "-i", "socketcan", "-c", "vcan0", "--duration", "1",
                 "--out", str(tmp_path / "run")]) == 1
    err = capsys.readouterr().err
    assert "recorder exited with status 2" in err
    assert "cannot open CAN bus" in (tmp_path / "run" / "recorder.stderr.log").read_text()
