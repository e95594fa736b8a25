"""TST, the stop frame and the inter-event figure are defined once
(hil.common.transmissions) and every place that shows them agrees:
metrics.json, busload.md/.json (Table 3), the run folder's one inter-event
figure, the MCAP's trigger events and metrics, and the closing table."""
from __future__ import annotations

import contextlib
import io
import json
import re
from pathlib import Path

import can
import pytest

from hil.cli import main
from hil.common.codec import Codec
from hil.common.transmissions import read_transmissions, time_triggered_tst

DURATION_S = 6.0


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("def") / "run"
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        status = main(["run", "--scenario", "round", "--duration", f"{DURATION_S:g}",
                       "--compare-periodic", "--mcap", str(out.parent / "run.mcap"),
                       "--out", str(out)])
    assert status == 0
    (out.parent / "stdout.txt").write_text(printed.getvalue())
    return out


def _bus_frames(log: Path) -> dict[int, int]:
    counts: dict[int, int] = {}
    for msg in can.LogReader(str(log)):
        counts[msg.arbitration_id] = counts.get(msg.arbitration_id, 0) + 1
    return counts


def test_tst_and_the_stop_frame_agree_everywhere(run: Path) -> None:
    codec = Codec()
    ids = {c: codec.frame_id(n) for c, n in (("traction", "TractionCommand"),
                                              ("steering", "SteeringCommand"))}
    for folder, tst_time_triggered in ((run, None), (run / "periodic", True)):
        sent = read_transmissions(folder)
        metrics = json.loads((folder / "metrics.json").read_text())
        assert metrics["tst_t"] == sent.tst("traction")
        assert metrics["tst_delta"] == sent.tst("steering")
        # the bus carries TST + the stop frame (+ arming re-sends: none here)
        frames = _bus_frames(folder / "bus.log")
        for command in ("traction", "steering"):
            assert frames[ids[command]] == sent.frames(command)
        assert sent.stop_frames("traction") == 1 and sent.stop_frames("steering") == 0
        assert frames[ids["traction"]] == metrics["tst_t"] + 1
        if tst_time_triggered:  # one per 10 ms sample of the run's duration
            assert metrics["tst_t"] == metrics["tst_delta"] == time_triggered_tst(DURATION_S) \
                == 600
    # busload.json and busload.md's Table 3 show the same TST
    doc = json.loads((run / "busload.json").read_text())
    metrics = json.loads((run / "metrics.json").read_text())
    periodic = json.loads((run / "periodic" / "metrics.json").read_text())
    assert doc["tst"]["definition"] == "law_triggers"
    assert (doc["tst"]["traction"], doc["tst"]["steering"]) == (metrics["tst_t"],
                                                               metrics["tst_delta"])
    assert doc["tst"]["stop_frames"] == {"traction": 1, "steering": 0}
    assert doc["tst"]["time_triggered_same_duration"] == 600
    assert doc["compare"]["periodic"]["tst"]["traction"] == periodic["tst_t"] == 600
    md = (run / "busload.md").read_text()
    assert (f"| event | {DURATION_S:.2f} | {metrics['tst_t']:,} | {metrics['tst_delta']:,} | "
            f"{metrics['tst_t'] + 1:,} / {metrics['tst_delta']:,} | 1 / 0 | 0 / 0 |") in md
    assert f"| periodic | {DURATION_S:.2f} | 600 | 600 | 601 / 600 | 1 / 0 | 0 / 0 |" in md
    # one inter-event figure in the run folder, linked from busload.md
    assert sorted(p.name for p in run.glob("inter*event*.png")) == ["inter_event.png"]
    assert "![inter-event times](inter_event.png)" in md
    # the closing table: 4 significant digits, TST and the bits against periodic
    out = (run.parent / "stdout.txt").read_text()
    table = out[out.index("summary of"):]
    assert re.search(rf"TST-T\s+{metrics['tst_t']}\s+600\s+−\d+\.\d %", table), table
    saved = doc["savings"]["commands_bits"]
    assert f"{100 * (saved['event'] - saved['periodic']) / saved['periodic']:+.1f} %".replace(
        "-", "−") in table
    assert f"{metrics['mte_le_m']:.4g}" in table
    assert not re.search(r"\d\.\d{6,}", out), "a number printed with more than 4 digits"


def test_the_mcap_carries_the_same_tst(run: Path) -> None:
    reader = pytest.importorskip("mcap.reader")
    triggers: dict[str, int] = {}
    metrics = None
    with open(run.parent / "run.mcap", "rb") as handle:
        for _, channel, message in reader.make_reader(handle).iter_messages():
            if channel.topic.endswith("/controller/trigger"):
                payload = json.loads(message.data)
                key = f"{payload['command']}:{payload.get('kind', 'trigger')}"
                triggers[key] = triggers.get(key, 0) + 1
            elif channel.topic.endswith("/run/metrics"):
                metrics = json.loads(message.data)
    sent = read_transmissions(run)
    assert triggers["traction:trigger"] == sent.tst("traction") == metrics["tst_t"]
    assert triggers["steering:trigger"] == sent.tst("steering") == metrics["tst_delta"]
    assert triggers["traction:neutral"] == 1
