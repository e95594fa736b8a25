"""``hil run --compare-periodic``: the bus-load report of the run and its
time-triggered baseline, checked against the bus logs themselves."""
from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import can
import pytest

from hil.cli import main
from hil.common.framelen import reference_length  # the bit-by-bit oracle
from tests.linkids import HEX_D, HEX_T, STATE_PERIOD_S

pytestmark = pytest.mark.slow


def _log_counts(log: Path) -> tuple[Counter, Counter]:
    frames: Counter = Counter()
    bits: Counter = Counter()
    with can.LogReader(str(log)) as reader:
        for msg in reader:
            key = f"0x{msg.arbitration_id:03X}"
            frames[key] += 1
            bits[key] += reference_length(msg.arbitration_id, bytes(msg.data),
                                          is_extended=msg.is_extended_id)
    return frames, bits


def test_compare_periodic_report_matches_both_bus_logs(tmp_path: Path) -> None:
    out = tmp_path / "run"
    status = main(["run", "--scenario", "round", "--duration", "8", "--compare-periodic",
                   "--no-plots", "--out", str(out)])
    assert status == 0
    report = json.loads((out / "busload.json").read_text())
    assert (out / "busload.md").read_text().startswith("# Bus-load report")
    assert report["bitrate"] == 500_000 and report["mode"] == "exact"

    event_frames, event_bits = _log_counts(out / "bus.log")
    periodic_frames, periodic_bits = _log_counts(out / "periodic" / "bus.log")
    for key, entry in report["by_id"].items():
        assert entry["frames"] == event_frames[key], key
        assert entry["bits"] == event_bits[key], key
    for key, entry in report["compare"]["periodic"]["by_id"].items():
        assert entry["frames"] == periodic_frames[key], key
        assert entry["bits"] == periodic_bits[key], key

    # the frames on the bus are the controller's transmissions (+1 neutral T at stop)
    controller = json.loads((out / "controller_summary.json").read_text())
    assert controller["frames_sent"][HEX_T] == event_frames[HEX_T]
    assert controller["frames_sent"][HEX_D] == event_frames[HEX_D]
    metrics = json.loads((out / "metrics.json").read_text())
    assert event_frames[HEX_D] == metrics["tst_delta"]
    # the baseline sends both commands every state sample: 800 in 8 s
    periodic_metrics = json.loads((out / "periodic" / "metrics.json").read_text())
    assert periodic_metrics["tst_t"] == periodic_metrics["tst_delta"] == round(8 / STATE_PERIOD_S)

    savings = report["savings"]["by_class"]
    for channel, sent in (("traction", event_frames[HEX_T]),
                          ("steering", event_frames[HEX_D])):
        entry = savings[channel]["frames"]
        assert entry["event"] == sent
        assert entry["saved"] == entry["periodic"] - entry["event"] > 0
    total_bits = report["savings"]["total"]["bits"]
    assert total_bits["event"] == sum(event_bits.values())
    assert total_bits["periodic"] == sum(periodic_bits.values())
