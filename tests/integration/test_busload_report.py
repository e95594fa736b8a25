"""Bus-load report end to end: codec-built synthetic runs -> logs -> report / CLI."""
from __future__ import annotations

import json
from collections import Counter

import can
import pytest

from hil.busload.report import write_run_report
from hil.busload.synthetic import synthetic_run, write_log
from hil.cli import main
from hil.common.framelen import message_length
from tests.linkids import HEX_D, HEX_T, ID_HB

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    event = synthetic_run(duration_s=20.0, trigger_mode="event", seed=11)
    periodic = synthetic_run(duration_s=20.0, trigger_mode="periodic", seed=11)
    write_log(event, root / "event" / "bus.log")
    write_log(periodic, root / "periodic" / "bus.log")
    return root, event, periodic


def test_run_report_numbers_match_the_bus_log(runs):
    root, event, periodic = runs
    md = write_run_report(root / "event", 500_000, compare_dir=root / "periodic")
    assert md == root / "event" / "busload.md"
    doc = json.loads((root / "event" / "busload.json").read_text())
    assert doc["label"] == "event"  # from the controller heartbeats on the bus
    # frames per ID match the log; bits match the unit-tested exact lengths
    frames_per_id = Counter(f"0x{m.arbitration_id:03X}" for m in event)
    bits_per_id = Counter()
    for m in event:
        bits_per_id[f"0x{m.arbitration_id:03X}"] += message_length(m)
    assert {k: v["frames"] for k, v in doc["by_id"].items()} == dict(frames_per_id)
    assert {k: v["bits"] for k, v in doc["by_id"].items()} == dict(bits_per_id)
    assert doc["total"]["frames"] == len(event)
    assert doc["total"]["bits"] == sum(bits_per_id.values())
    assert doc["bitrate"] == 500_000 and doc["duration_s"] > 19.9
    # TST: command frames on the bus (no triggers.csv in these folders)
    assert doc["tst"]["definition"] == "bus_frames" and doc["tst"]["stop_frames"] is None
    assert doc["tst"]["traction"] == frames_per_id[HEX_T]
    assert doc["tst"]["steering"] == frames_per_id[HEX_D]
    assert doc["compare"]["periodic"]["tst"]["traction"] == 2000
    assert doc["tst"]["time_triggered_same_duration"] == 2000
    # savings: periodic minus event, in frames and bits
    savings = doc["savings"]
    periodic_bits = sum(message_length(m) for m in periodic)
    assert savings["total"]["frames"]["saved"] == len(periodic) - len(event)
    assert savings["total"]["bits"]["saved"] == periodic_bits - doc["total"]["bits"]
    assert savings["by_class"]["traction"]["frames"]["saved"] == 2000 - frames_per_id[HEX_T]
    assert savings["by_class"]["state"]["frames"]["saved"] == 0
    assert 0.8 < savings["commands_bits"]["saved_fraction"] < 1.0
    text = md.read_text()
    for needle in ("## Per message class", f"### traction T ({HEX_T})",
                   f"### steering δ ({HEX_D})",
                   "## Savings: event against periodic", "| paper, ET-ACC | 50 | 163 | 357 |",
                   "| paper, time-triggered | 50 | 5,000 | 5,000 |", "peak load 100 ms",
                   "peak load 1 s", "share of the traffic", "![inter-event times](inter_event.png)",
                   "![bus load over time](load_over_time.png)"):
        assert needle in text, needle
    for png in ("inter_event.png", "load_over_time.png"):  # a run folder's file names
        data = (root / "event" / png).read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 20_000


def test_cli_single_log_json_schema(runs, tmp_path, capsys):
    root, event, _ = runs
    out = tmp_path / "load.json"
    assert main(["busload", str(root / "event" / "bus.log"), "--bitrate", "500000",
                 "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert {"bitrate", "duration_s", "total", "by_id"} <= set(doc)
    assert set(doc["total"]) >= {"frames", "bits", "load"}
    assert set(doc["by_id"][HEX_T]) >= {"frames", "bits", "load"}
    assert doc["total"]["load"] == pytest.approx(
        doc["total"]["bits"] / (500_000 * doc["duration_s"]))
    assert doc["mode"] == "exact"
    assert f"### traction T ({HEX_T})" in capsys.readouterr().out
    worst = tmp_path / "worst.json"
    assert main(["busload", str(root / "event" / "bus.log"), "--frame-length", "worst",
                 "--json", str(worst)]) == 0
    assert json.loads(worst.read_text())["total"]["bits"] == sum(
        message_length(m, "worst") for m in event)


def test_cli_comparison_writes_the_report(runs, tmp_path):
    root, _, _ = runs
    out = tmp_path / "report"
    assert main(["busload", str(root / "event" / "bus.log"), str(root / "periodic" / "bus.log"),
                 "--out", str(out), "--labels", "ET-ACC,time-triggered"]) == 0
    assert {p.name for p in out.iterdir()} == {"busload.md", "busload.json", "interevent.png",
                                               "load_over_time.png"}
    assert "## Savings: ET-ACC against time-triggered" in (out / "busload.md").read_text()


def test_cli_errors(tmp_path, capsys):
    assert main(["busload", str(tmp_path / "missing.log")]) == 1
    assert "not found" in capsys.readouterr().err
    fd = tmp_path / "fd.log"
    fd.write_text("(1.000000) vcan0 0C8#0011\n(1.010000) vcan0 0C8##1001122\n")
    assert main(["busload", str(fd)]) == 1
    assert "CAN FD" in capsys.readouterr().err
    assert main(["busload"]) == 2
    assert main(["busload", "a.log", "b.log", "c.log"]) == 2
    with pytest.raises(SystemExit) as refused:  # refused while parsing (type= of --bitrate)
        main(["busload", "a.log", "--bitrate", "0"])
    assert refused.value.code == 2


def test_blf_log_gives_the_same_report(runs, tmp_path):
    _, event, _ = runs
    copies = [can.Message(timestamp=m.timestamp, arbitration_id=m.arbitration_id,
                          is_extended_id=False, data=m.data) for m in event]
    write_log(copies, tmp_path / "bus.blf")
    out = tmp_path / "blf.json"
    assert main(["busload", str(tmp_path / "bus.blf"), "--json", str(out)]) == 0
    assert json.loads(out.read_text())["total"]["bits"] == sum(message_length(m) for m in event)


def test_cli_canbusload_cross_check(runs, tmp_path, capsys):
    from hil.busload.canbusload import simulate_canbusload_output as simulated_canbusload

    root, event, _ = runs
    good = tmp_path / "canbusload.txt"
    good.write_text(simulated_canbusload(event, 500_000, phase_s=0.61))
    assert main(["busload", str(root / "event" / "bus.log"), "--canbusload", str(good)]) == 0
    assert "AGREE" in capsys.readouterr().out
    bad = tmp_path / "canbusload_bad.txt"
    bad.write_text(simulated_canbusload(event, 500_000, phase_s=0.61, percent_bias=2))
    assert main(["busload", str(root / "event" / "bus.log"), "--canbusload", str(bad)]) == 3
    garbage = tmp_path / "garbage.txt"
    garbage.write_text("socket: Address family not supported by protocol\n")
    assert main(["busload", str(root / "event" / "bus.log"), "--canbusload", str(garbage)]) == 1


def test_run_labels_come_from_the_heartbeats(runs, tmp_path):
    root, _, periodic = runs
    swapped = tmp_path / "swapped"
    write_log(periodic, swapped / "bus.log")
    write_run_report(swapped, 500_000, compare_dir=root / "event", plots=False)
    doc = json.loads((swapped / "busload.json").read_text())
    assert doc["label"] == "periodic" and list(doc["compare"]) == ["event"]
    # no heartbeat on the bus: generic labels
    quiet = tmp_path / "quiet"
    write_log([m for m in periodic if m.arbitration_id != ID_HB], quiet / "bus.log")
    write_run_report(quiet, 500_000, plots=False)
    assert json.loads((quiet / "busload.json").read_text())["label"] == "run"
    with pytest.raises(FileNotFoundError, match="no bus log"):
        write_run_report(tmp_path / "empty", 500_000)
