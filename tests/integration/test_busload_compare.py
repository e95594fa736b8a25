"""The N-run bus-load page: ``hil run --compare-with LAW --compare-periodic`` and
``hil busload --compare RUN_DIR ...``, checked against each run's bus log (read
with python-can, bits by the bit-by-bit oracle), its metrics.json and run.json,
and against ``hil busload LOG --json`` of every log."""
from __future__ import annotations

import json
import shutil
from collections import Counter
from pathlib import Path

import can
import pytest

from hil.busload.report import COMPARE_METRICS
from hil.cli import main
from hil.common.codec import Codec
from hil.common.framelen import reference_length  # the bit-by-bit oracle
from tests.linkids import HEX_T

pytestmark = pytest.mark.slow

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
LABELS = ["et-acc (event)", "et-acc-smooth (event)", "et-acc (periodic)"]


def _class_counts(log: Path) -> tuple[Counter, Counter]:
    """Frames and exact bits per message class, straight from the log."""
    codec = Codec()
    frames: Counter = Counter()
    bits: Counter = Counter()
    with can.LogReader(str(log)) as reader:
        for msg in reader:
            name = "other" if msg.is_extended_id else codec.message_class(msg.arbitration_id)
            frames[name] += 1
            bits[name] += reference_length(msg.arbitration_id, bytes(msg.data),
                                           is_extended=msg.is_extended_id)
    return frames, bits


@pytest.fixture(scope="module")
def three_runs(tmp_path_factory) -> tuple[Path, list[Path]]:
    root = tmp_path_factory.mktemp("compare") / "round"
    status = main(["run", "--scenario", "round", "--duration", "8", "--compare-with",
                   "et-acc-smooth", "--compare-periodic", "--no-plots", "--out", str(root)])
    assert status == 0
    return root, [root, root / "et-acc-smooth", root / "periodic"]


def test_hil_run_page_equals_the_per_run_analyses(three_runs, tmp_path: Path) -> None:
    root, dirs = three_runs
    doc = json.loads((root / "busload_compare.json").read_text())
    assert [r["label"] for r in doc["runs"]] == LABELS
    assert doc["baseline"] == "et-acc (periodic)"
    assert doc["scenario"] == "round" and doc["bitrate"] == 500_000 and doc["mode"] == "exact"
    counts = [_class_counts(d / "bus.log") for d in dirs]
    for run, run_dir, (frames, bits) in zip(doc["runs"], dirs, counts):
        info = json.loads((run_dir / "run.json").read_text())
        assert (run["controller"], run["trigger_mode"]) == (info["controller"],
                                                            info["trigger_mode"])
        assert run["dir"] == str(run_dir)
        by_class = run["busload"]["by_class"]
        assert {c: e["frames"] for c, e in by_class.items() if e["frames"]} == dict(frames)
        assert {c: e["bits"] for c, e in by_class.items() if e["bits"]} == dict(bits)
        assert run["busload"]["frames"] == sum(frames.values())
        assert run["busload"]["bits"] == sum(bits.values())
        metrics = json.loads((run_dir / "metrics.json").read_text())
        assert run["metrics"] == {key: metrics[key] for key, _, _ in COMPARE_METRICS}
        # the per-run analysis of the same log (hil busload LOG --json): the same figures
        single = tmp_path / f"{run_dir.name}.json"
        assert main(["busload", str(run_dir / "bus.log"), "--json", str(single)]) == 0
        one = json.loads(single.read_text())
        assert run["busload"]["load"] == one["total"]["load"]
        assert run["busload"]["peak_load"] == one["total"]["peak_load"]
        assert run["busload"]["duration_s"] == one["duration_s"]
        for c, entry in by_class.items():
            assert entry == {key: one["by_class"][c][key]
                             for key in ("frames", "bits", "load", "peak_load")}, c
    # the laws differ on the bus (else the test could not tell the runs apart)
    assert counts[0][0]["traction"] != counts[1][0]["traction"]
    # the periodic baseline: both commands every 10 ms sample, 800 triggers in 8 s
    assert doc["runs"][2]["metrics"]["tst_t"] == doc["runs"][2]["metrics"]["tst_delta"] == 800
    # savings = baseline - run, exactly, from the logs' counts
    base_frames, base_bits = counts[2]
    for run, (frames, bits) in zip(doc["runs"], counts):
        savings = run["savings"]
        for command in ("traction", "steering"):
            entry = savings["by_class"][command]["frames"]
            assert entry["saved"] == base_frames[command] - frames[command]
            assert entry["saved_fraction"] == (
                (base_frames[command] - frames[command]) / base_frames[command])
        assert savings["commands_bits"]["saved"] == (
            base_bits["traction"] + base_bits["steering"] - bits["traction"] - bits["steering"])
        assert savings["total"]["bits"]["saved"] == sum(base_bits.values()) - sum(bits.values())
    assert doc["runs"][2]["savings"]["total"]["frames"]["saved"] == 0
    text = (root / "busload_compare.md").read_text()
    assert "| | et-acc (event) | et-acc-smooth (event) | et-acc (periodic) |" in text
    frames_t = " | ".join(f"{f['traction']:,}" for f, _ in counts)
    assert f"| frames traction T ({HEX_T}) | {frames_t} |" in text
    assert "| trigger mode | event | event | periodic |" in text
    assert "--compare-with et-acc-smooth --compare-periodic" in text
    # 8 s: no sample from 20 s on, so no chatter figure (stated, not invented)
    assert "| δ chatter: largest 1 s peak-to-peak from 20 s [rad] | n/a | n/a | n/a |" in text
    # the single-run report of the main run is still written (against the baseline)
    assert json.loads((root / "busload.json").read_text())["label"] == "event"


def test_busload_compare_cli_writes_the_same_page(three_runs, tmp_path: Path,
                                                  capsys) -> None:
    root, dirs = three_runs
    out = tmp_path / "page"
    status = main(["busload", "--compare", *map(str, dirs), "--out", str(out),
                   "--json", str(tmp_path / "page.json")])
    assert status == 0
    printed = capsys.readouterr().out
    assert printed.startswith("# Bus load and chatter: 3 runs of the round scenario")
    doc = json.loads((out / "busload_compare.json").read_text())
    assert doc == json.loads((root / "busload_compare.json").read_text())
    assert doc == json.loads((tmp_path / "page.json").read_text())
    png = (out / "busload_compare.png").read_bytes()
    assert png.startswith(PNG_MAGIC) and len(png) > 20_000
    assert "![frames, bits and load per message class" in (out / "busload_compare.md").read_text()


def test_equal_laws_are_told_apart_by_their_folders(three_runs, tmp_path: Path) -> None:
    _, dirs = three_runs
    copy = tmp_path / "again"
    shutil.copytree(dirs[0], copy, ignore=shutil.ignore_patterns("et-acc-smooth", "periodic"))
    assert main(["busload", "--compare", str(dirs[0]), str(copy), "--json",
                 str(tmp_path / "two.json")]) == 0
    doc = json.loads((tmp_path / "two.json").read_text())
    assert [r["label"] for r in doc["runs"]] == ["et-acc (event, round)", "et-acc (event, again)"]
    assert doc["baseline"] is None and all(r["savings"] is None for r in doc["runs"])
    assert doc["runs"][0]["busload"] == doc["runs"][1]["busload"]


def _one_line_error(capsys, argv: list[str], code: int = 1) -> str:
    assert main(argv) == code
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    return err.strip()


def test_missing_and_foreign_folders_are_one_line_errors(three_runs, tmp_path: Path,
                                                         capsys) -> None:
    _, dirs = three_runs
    good = str(dirs[0])
    missing = tmp_path / "nope"
    assert _one_line_error(capsys, ["busload", "--compare", good, str(missing)]) == \
        f"hil busload: {missing}: no such run folder"
    empty = tmp_path / "empty"
    empty.mkdir()
    assert _one_line_error(capsys, ["busload", "--compare", str(empty), good]) == \
        f"hil busload: {empty}: not a hil run folder (no run.json)"

    def folder(name: str, run_json: str | None = None, log_from: Path | None = dirs[0],
               metrics: bool = True) -> Path:
        path = tmp_path / name
        path.mkdir()
        (path / "run.json").write_text(run_json if run_json is not None
                                       else (dirs[0] / "run.json").read_text())
        if metrics:
            shutil.copy(dirs[0] / "metrics.json", path)
        if log_from is not None:
            shutil.copy(log_from / "bus.log", path)
        return path

    garbage = folder("garbage", run_json="{not json")
    assert _one_line_error(capsys, ["busload", "--compare", str(garbage)]).startswith(
        f"hil busload: {garbage / 'run.json'}: unreadable (")
    foreign = folder("foreign", run_json='{"name": "someone else\'s"}')
    assert "not a hil run's run.json" in _one_line_error(
        capsys, ["busload", "--compare", str(foreign)])
    no_log = folder("nolog", log_from=None)
    assert "no bus log (bus.log, bus.blf, bus.asc, bus.mf4) in" in _one_line_error(
        capsys, ["busload", "--compare", str(no_log)])
    no_metrics = folder("nometrics", metrics=False)
    assert _one_line_error(capsys, ["busload", "--compare", str(no_metrics)]) == \
        f"hil busload: {no_metrics}: no metrics.json (the run did not finish)"
    # run.json of the event run next to the periodic run's bus log
    mixed = folder("mixed", log_from=dirs[2])
    assert _one_line_error(capsys, ["busload", "--compare", str(mixed)]) == (
        f"hil busload: {mixed}: run.json says trigger mode 'event', the controller "
        "heartbeats in bus.log say 'periodic'")
    info = json.loads((dirs[0] / "run.json").read_text())
    sudden = folder("sudden", run_json=json.dumps({**info, "scenario": "sudden"}))
    assert "the runs are of different scenarios (round in" in _one_line_error(
        capsys, ["busload", "--compare", good, str(sudden)])
    assert _one_line_error(capsys, ["busload", "--compare", good, good]) == \
        f"hil busload: {good}: given twice"
    assert _one_line_error(capsys, ["busload", "--compare", good, "--live", "-c", "vcan0"], 2) \
        .startswith("hil busload: --compare takes run folders")


def test_compare_with_refusals_run_nothing(three_runs, tmp_path: Path, capsys) -> None:
    root, _ = three_runs
    out = tmp_path / "r"
    assert _one_line_error(capsys, ["run", "--duration", "8", "--compare-with", "et-acc",
                                    "--out", str(out)], 2) == \
        "hil run: --compare-with et-acc: that is the run's own --controller"
    assert _one_line_error(capsys, ["run", "--duration", "8", "--compare-with", "rdc",
                                    "rdc", "--out", str(out)], 2) == \
        "hil run: --compare-with rdc: given twice"
    assert not out.exists()
    # an earlier comparison's run in DIR/LAW/ is not overwritten without --force
    shutil.copytree(root / "et-acc-smooth", out / "et-acc-smooth")
    assert _one_line_error(capsys, ["run", "--duration", "8", "--compare-with",
                                    "et-acc-smooth", "--out", str(out)], 2) == (
        f"hil run: {out / 'et-acc-smooth'} already holds a run; choose another --out or "
        "pass --force to replace it")
    assert not (out / "run.json").exists()
    with pytest.raises(SystemExit) as exit_info:  # refused by the parser
        main(["run", "--compare-with", "no-such-law", "--out", str(out)])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("hil run: error: argument --compare-with: invalid choice: "
                          "'no-such-law'") and len(err.strip().splitlines()) == 1


def test_force_clears_the_runs_of_an_earlier_comparison(three_runs, tmp_path: Path) -> None:
    from hil.cli.cmd_run import _clear_run

    root, _ = three_runs
    out = tmp_path / "old"
    shutil.copytree(root, out)
    (out / "notes").mkdir()  # not a run: left alone
    _clear_run(out)
    assert not (out / "et-acc-smooth").exists() and not (out / "periodic").exists()
    assert not (out / "busload_compare.md").exists() and not (out / "run.json").exists()
    assert (out / "notes").is_dir()
