"""The bus-load analysis of a log read in blocks (issue 20 item 4:
:func:`hil.busload.offline.analyse_streamed`, what ``hil run``'s report and
``hil busload --compare-periodic`` read) equals the analysis of the whole log,
value for value: a run's link log, a chain's car bus, a log with a clock
glitch (a jump ahead, a frame before the first), a BLF. The blocks are made
small (a kilobyte of text, 97 frames) so that a short log crosses hundreds of
block boundaries."""
from __future__ import annotations

from pathlib import Path

import can
import pytest

import hil.busload.offline as offline
from hil.busload.classes import other
from hil.busload.report import _heartbeat_ids, detect_trigger_mode
from hil.cli import main


@pytest.fixture(scope="module")
def plant_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("busload-streamed") / "plant"
    assert main(["run", "--scenario", "round", "--controller", "et-acc", "--duration", "12",
                 "--out", str(out), "--no-plots", "--no-busload"]) == 0
    return out


@pytest.fixture(scope="module")
def chain_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("busload-streamed") / "chain"
    assert main(["run", "--car", "TESLA_MODEL_3", "--scenario", "round-smooth", "--controller",
                 "et-acc-car", "--duration", "9", "--out", str(out), "--no-plots",
                 "--no-busload"]) == 0
    return out



def _analyses(log: Path, monkeypatch, **kwargs) -> tuple[dict, dict]:
    whole = offline.analyse(offline.load_frames(log), 500_000, **kwargs).to_json()
    monkeypatch.setattr(offline, "STREAM_BLOCK_BYTES", 1000)
    monkeypatch.setattr(offline, "STREAM_BLOCK_FRAMES", 97)
    blocks = offline.analyse_streamed(log, 500_000, **kwargs).to_json()
    return whole, blocks


def test_busload_read_in_blocks_equals_the_whole_log(plant_run: Path, monkeypatch) -> None:
    whole, blocks = _analyses(plant_run / "bus.log", monkeypatch)
    assert whole["total"]["frames"] > 1000
    assert whole["authentication"]["total"]["secoc_bits"] > 0  # the SecOC cost, per block
    assert blocks == whole
    assert _heartbeat_ids()
    streamed_analysis = offline.analyse_streamed(
        plant_run / "bus.log", 500_000, sample_ids=_heartbeat_ids())
    assert detect_trigger_mode(streamed_analysis.sample_frames) == detect_trigger_mode(
        offline.load_frames(plant_run / "bus.log")) == "event"


def test_car_bus_read_in_blocks_equals_the_whole_log(chain_run: Path, monkeypatch) -> None:
    whole, blocks = _analyses(chain_run / "car_bus.log", monkeypatch, classify=other)
    assert whole["total"]["frames"] > 1000
    assert blocks == whole


def test_busload_of_a_log_with_a_clock_glitch(plant_run: Path, tmp_path: Path,
                                              monkeypatch) -> None:
    """A frame stamped 1e7 s on (the windows of the jump not listed) and, later
    in the log, one before the first (the windows start at the earliest frame:
    the streamed analysis reads the log again from it)."""
    lines = (plant_run / "bus.log").read_text().splitlines(keepends=True)

    def restamp(line: str, t: float) -> str:
        return f"({t:.6f}) " + line.split(" ", 1)[1]

    first = float(lines[0].split(")")[0][1:])
    lines[300] = restamp(lines[300], first + 1e7)
    lines[2000] = restamp(lines[2000], first - 3.7)
    log = tmp_path / "glitch.log"
    log.write_text("".join(lines))
    whole, blocks = _analyses(log, monkeypatch)
    assert whole["timestamp_jumps"]["count"] >= 1
    assert blocks == whole


def test_busload_of_a_blf_read_in_blocks(plant_run: Path, tmp_path: Path, monkeypatch) -> None:
    blf = tmp_path / "bus.blf"
    with can.BLFWriter(str(blf)) as writer:
        for msg in can.LogReader(str(plant_run / "bus.log")):
            writer.on_message_received(msg)
    whole, blocks = _analyses(blf, monkeypatch)
    assert whole["total"]["frames"] > 1000
    assert blocks == whole


def test_a_malformed_line_deep_in_the_log_is_named_as_the_whole_log_names_it(
        plant_run: Path, tmp_path: Path, monkeypatch) -> None:
    lines = (plant_run / "bus.log").read_text().splitlines(keepends=True)
    lines[3001] = "(12.5) can0 not-a-frame\n"
    log = tmp_path / "bad.log"
    log.write_text("".join(lines))
    with pytest.raises(ValueError) as whole:
        offline.load_frames(log)
    monkeypatch.setattr(offline, "STREAM_BLOCK_BYTES", 1000)
    with pytest.raises(ValueError) as blocks:
        offline.analyse_streamed(log, 500_000)
    assert f"{log}:3002:" in str(whole.value)
    assert str(blocks.value) == str(whole.value)


def test_busload_json_of_the_report_is_the_whole_log_s(plant_run: Path, tmp_path: Path,
                                                      monkeypatch) -> None:
    """busload.json as ``hil run`` writes it (streamed, encoded into the file)
    is, text for text, json.dumps of the report of the whole log."""
    import json
    import shutil

    from hil.busload.report import report_json, run_transmissions, write_run_report

    folder = tmp_path / "run"
    shutil.copytree(plant_run, folder)
    monkeypatch.setattr(offline, "STREAM_BLOCK_BYTES", 1000)
    write_run_report(folder, 500_000, plots=False)
    whole = offline.analyse(offline.load_frames(folder / "bus.log"), 500_000).with_run(
        *run_transmissions(folder))  # a run folder's TST: its triggers.csv
    assert whole.transmissions is not None
    expected = json.dumps(report_json([("event", whole)], None), indent=1)
    assert (folder / "busload.json").read_text() == expected
