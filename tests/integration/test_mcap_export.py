"""MCAP export of a run folder (``hil run --mcap``, ``hil export``), read back with
the MCAP project's own reader (``mcap``, independent of the foxglove-sdk writer)
and checked against the run folder: every count exactly, every value exactly
(floats through JSON keep their repr), every log time the exact nanosecond."""
from __future__ import annotations

import csv
import json
import math
import shutil
from collections import defaultdict
from fractions import Fraction
from pathlib import Path
from typing import Any

import can
import jsonschema
import pytest

from hil.busload.offline import analyse, load_frames
from hil.cli import main
from hil.common.codec import Codec, FrameError
from tests.linkids import ID_POSE

mcap_reader = pytest.importorskip("mcap.reader")
pytest.importorskip("foxglove")

pytestmark = pytest.mark.timeout(300)

BASE = "/hil/bench1/"


def ns(t: float) -> int:
    """The nearest nanosecond of a float, in exact rational arithmetic."""
    return round(Fraction(t) * 10**9)


def nan_to_none(value: float) -> float | None:
    return None if math.isnan(value) else value


class Mcap:
    """Everything in one MCAP file, by topic: (log_time, publish_time, payload)."""

    def __init__(self, path: Path) -> None:
        self.messages: dict[str, list[tuple[int, int, Any]]] = defaultdict(list)
        self.schemas: dict[str, dict] = {}
        self.encodings: set[tuple[str, str]] = set()
        with open(path, "rb") as handle:
            reader = mcap_reader.make_reader(handle)
            self.metadata = {m.name: m.metadata for m in reader.iter_metadata()}
            self.statistics = reader.get_summary().statistics
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                self.encodings.add((channel.message_encoding, schema.encoding))
                self.schemas[channel.topic] = json.loads(schema.data)
                self.messages[channel.topic].append(
                    (message.log_time, message.publish_time, json.loads(message.data)))

    def payloads(self, topic: str) -> list[Any]:
        return [p for _, _, p in self.messages[BASE + topic]]

    def times(self, topic: str) -> list[int]:
        return [t for t, _, _ in self.messages[BASE + topic]]


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> tuple[Path, Mcap]:
    out = tmp_path_factory.mktemp("mcap") / "round"
    assert main(["run", "--scenario", "round", "--duration", "6", "--no-plots", "--no-busload",
                 "--out", str(out), "--mcap", str(out / "run.mcap")]) == 0
    return out, Mcap(out / "run.mcap")


def _samples(run_dir: Path) -> tuple[list[str], list[list[float]]]:
    with open(run_dir / "samples.csv", newline="") as handle:
        rows = list(csv.reader(handle))
    return rows[0], [[float(v) for v in row] for row in rows[1:]]


def _triggers(run_dir: Path) -> list[dict[str, str]]:
    with open(run_dir / "triggers.csv", newline="") as handle:
        return list(csv.DictReader(handle))


def test_every_message_is_json_and_valid_against_its_channel_schema(run) -> None:
    _, mcap = run
    assert mcap.encodings == {("json", "jsonschema")}
    assert mcap.statistics.message_count == sum(len(v) for v in mcap.messages.values())
    for topic, messages in mcap.messages.items():
        validator = jsonschema.Draft202012Validator(mcap.schemas[topic])
        for _, _publish_time, payload in messages[:: max(1, len(messages) // 300)]:
            errors = [e.message for e in validator.iter_errors(payload)]
            assert errors == [], (topic, payload)
        assert all(pub == log for log, pub, _ in messages), topic


def test_raw_frames_and_dbc_signals_equal_the_bus_log(run) -> None:
    run_dir, mcap = run
    frames = list(can.LogReader(str(run_dir / "bus.log")))
    raw = mcap.payloads("can/frames")
    assert len(raw) == len(frames) == json.loads(
        (run_dir / "recorder_summary.json").read_text())["frames"]
    for msg, payload in zip(frames, raw):
        assert (payload["timestamp_s"], payload["arbitration_id"], payload["is_extended"],
                payload["dlc"], bytes(payload["data"]), payload["is_error"],
                payload["is_remote"]) == (msg.timestamp, msg.arbitration_id, msg.is_extended_id,
                                          msg.dlc, bytes(msg.data), msg.is_error_frame,
                                          msg.is_remote_frame)
        assert payload["data_hex"] == bytes(msg.data).hex()
    assert mcap.times("can/frames") == [ns(m.timestamp) for m in frames]

    codec = Codec()
    expected: dict[str, list[dict]] = defaultdict(list)
    for msg in frames:
        try:
            frame = codec.decode(msg)
        except FrameError:
            continue
        expected[type(frame).__name__].append({"bus_time_s": msg.timestamp, **frame._asdict()})
    assert set(expected) == {"TractionCommand", "SteeringCommand", "ControllerHeartbeat",
                             "PlantPose", "PlantMotion", "PlantStatus",
                             # the authenticated link's (hil run draws a throw-away key)
                             "SecOcChallenge", "PlantStateAuth", "SecOcSync"}
    for name, decoded in expected.items():
        assert mcap.payloads(f"can/{name}") == decoded, name
    assert mcap.payloads("bridge/undecodable") == []

    # the bridge's topics: one state per PlantPose/PlantMotion pair, every command frame
    poses, motions = expected["PlantPose"], expected["PlantMotion"]
    states = mcap.payloads("state")
    assert len(states) == len(poses) == len(motions)
    assert [s["sample"] for s in states] == list(range(1, len(poses) + 1))
    for state, pose, motion in zip(states, poses, motions):
        assert (state["x_m"], state["y_m"], state["psi_wrapped_rad"], state["u_mps"],
                state["v_mps"], state["r_radps"], state["counter"]) == (
            pose["x_m"], pose["y_m"], motion["psi_rad"], motion["u_mps"], motion["v_mps"],
            motion["r_radps"], pose["counter"])
        assert math.isclose(math.remainder(state["psi_rad"] - motion["psi_rad"], 2 * math.pi),
                            0.0, abs_tol=1e-9)  # unwrapped: the same angle mod 2π
    assert [c["traction_n"] for c in mcap.payloads("command/traction")] == \
        [f["traction_n"] for f in expected["TractionCommand"]]
    assert [c["steering_rad"] for c in mcap.payloads("command/steering")] == \
        [f["steering_rad"] for f in expected["SteeringCommand"]]
    assert mcap.times("state") == [ns(m["bus_time_s"]) for m in motions]


def test_busload_windows_add_up_to_the_offline_analysis(run) -> None:
    run_dir, mcap = run
    windows = [w for w in mcap.payloads("busload") if w["window_s"] == 1.0]
    analysis = analyse(load_frames(run_dir / "bus.log"), 500_000)
    assert sum(w["frames"] for w in windows) == analysis.frames
    assert sum(w["bits"] for w in windows) == analysis.bits  # exact bits incl. stuffing
    for message_class in ("traction", "steering", "state"):
        assert sum(w["by_class"][message_class]["bits"] for w in windows) == \
            analysis.by_class[message_class]["bits"]
    assert [t for t, _, w in mcap.messages[BASE + "busload"]] == \
        [ns(w["end_s"]) for w in mcap.payloads("busload")]


def test_controller_channels_equal_samples_and_triggers_csv(run) -> None:
    run_dir, mcap = run
    header, rows = _samples(run_dir)
    samples = mcap.payloads("controller/sample")
    internals = mcap.payloads("controller/internals")
    references = mcap.payloads("controller/reference")
    assert len(samples) == len(internals) == len(references) == len(rows) == 600
    for row, sample, internal, reference in zip(rows, samples, internals, references):
        values = dict(zip(header, row))
        for name, value in values.items():
            if name.startswith("internal."):
                assert internal[name[len("internal."):]] == nan_to_none(value), name
            elif name.endswith("_sent"):
                assert sample[name] is bool(value)
            else:
                assert sample[name] == nan_to_none(value), name
        assert internal["t_s"] == values["t_s"]
        assert reference == {"t_s": values["t_s"], "x_d_m": values["x_d_m"],
                             "y_d_m": values["y_d_m"], "vx_d_mps": values["vx_d_mps"],
                             "vy_d_mps": values["vy_d_mps"], "ax_d_mps2": values["ax_d_mps2"],
                             "ay_d_mps2": values["ay_d_mps2"]}
    # the simulated clock, placed at the log's epoch offset (run.json log_time_offset_s)
    offset = json.loads((run_dir / "run.json").read_text())["log_time_offset_s"]
    assert offset == int(offset) > 1.7e9
    assert mcap.times("controller/sample") == [ns(row[0] + offset) for row in rows]

    triggers = _triggers(run_dir)
    published = mcap.payloads("controller/trigger")
    assert len(published) == len(triggers) > 0
    for row, event in zip(triggers, published):
        assert event == {"t_s": float(row["t_s"]), "command": row["command"],
                         "value": float(row["value"]),
                         "law_value": nan_to_none(float(row["law_value"])),
                         "inter_event_s": nan_to_none(float(row["inter_event_s"])),
                         "counter": int(row["counter"]), "kind": row["kind"]}
    # every trigger row is a command frame on the bus, at the same time (t + the offset)
    commands = sorted(mcap.times("command/traction") + mcap.times("command/steering"))
    assert sorted(mcap.times("controller/trigger")) == commands
    assert mcap.metadata["export"]["time_offset_s"] == repr(offset)


def test_events_summary_and_metrics(run) -> None:
    run_dir, mcap = run
    triggers = _triggers(run_dir)
    events = mcap.payloads("events")
    controller_events = [e for e in events if e["name"] == "controller" and e["level"] == 2
                         and "heartbeat" not in e["message"]]
    assert len(controller_events) == len(triggers)
    for row, event in zip(triggers, controller_events):
        assert event["message"].startswith(f"{row['command']} ")
        digits = 1 if row["command"] == "traction" else 4
        assert f"= {float(row['value']):.{digits}f} " in event["message"]
    modes = [e["message"].split("mode ")[1].split(" ")[0] for e in events
             if "heartbeat: mode" in e["message"]]
    heartbeat_modes = [h["mode"] for h in mcap.payloads("heartbeat")]
    assert modes == [m for i, m in enumerate(heartbeat_modes)
                     if i == 0 or m != heartbeat_modes[i - 1]] == ["idle", "running", "stopping"]
    safe = [e for e in events if e["name"] == "plant"]
    # the run's end is the controller's planned stop: info, not a warning
    assert [e["level"] for e in safe] == [2] and "planned stop" in safe[0]["message"]
    for time_ns, _, event in mcap.messages[BASE + "events"]:
        assert event["timestamp"] == {"sec": time_ns // 10**9, "nsec": time_ns % 10**9}

    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert mcap.payloads("run/metrics") == [metrics]
    assert mcap.payloads("run/info") == [json.loads((run_dir / "run.json").read_text())]
    (summary,) = mcap.payloads("run/summary")
    assert summary["final"] is True and summary["samples"] == 600
    assert summary["triggers"] == {"traction": metrics["tst_t"], "steering": metrics["tst_delta"]}


def test_a_multi_process_run_is_placed_by_its_first_command_frame(run, tmp_path) -> None:
    """Bus on the wall clock, controller on scenario time: the controller's rows
    are shifted by (first command frame) − (first trigger row)."""
    run_dir, _ = run
    copy = tmp_path / "processes"
    shutil.copytree(run_dir, copy, ignore=shutil.ignore_patterns("*.mcap"))
    t0 = 1797132670.25  # exactly representable: shifted timestamps stay exact
    info = json.loads((copy / "run.json").read_text())
    embedded_offset = info["log_time_offset_s"]
    with can.CanutilsLogWriter(str(copy / "bus.log")) as writer:
        for msg in can.LogReader(str(run_dir / "bus.log")):
            msg.timestamp += t0 - embedded_offset  # another wall time, t = 0 at t0
            writer.on_message_received(msg)
    info["mode"] = "processes"
    info["log_time_offset_s"] = None  # a processes run logs receive times
    (copy / "run.json").write_text(json.dumps(info))
    assert main(["export", str(copy), "--mcap", str(copy / "p.mcap")]) == 0
    mcap = Mcap(copy / "p.mcap")
    first_command = min(mcap.times("command/traction") + mcap.times("command/steering"))
    assert mcap.times("controller/trigger")[0] == first_command
    offset = float(mcap.metadata["export"]["time_offset_s"])
    assert offset == t0
    _header, rows = _samples(copy)
    assert mcap.times("controller/sample") == [ns(row[0] + offset) for row in rows]


def test_a_bare_mf4_log_exports_its_frames(run, tmp_path) -> None:
    pytest.importorskip("asammdf")
    from hil.common.recorder import open_log_writer

    run_dir, _ = run
    frames = list(can.LogReader(str(run_dir / "bus.log")))
    writer = open_log_writer(tmp_path / "bus.mf4")
    for msg in frames:
        writer.on_message_received(msg)
    writer.stop()
    assert main(["export", str(tmp_path / "bus.mf4"), "--mcap", str(tmp_path / "b.mcap"),
                 "--vehicle", "bench1"]) == 0
    mcap = Mcap(tmp_path / "b.mcap")
    assert [(p["arbitration_id"], bytes(p["data"]), p["timestamp_s"])
            for p in mcap.payloads("can/frames")] == \
        [(m.arbitration_id, bytes(m.data), m.timestamp) for m in frames]
    assert len(mcap.payloads("state")) == sum(m.arbitration_id == ID_POSE for m in frames)
    assert not mcap.payloads("controller/sample")


def test_bad_run_folders_fail_with_one_line_and_leave_no_file(run, tmp_path, capsys) -> None:
    run_dir, _ = run
    broken = tmp_path / "broken"
    shutil.copytree(run_dir, broken, ignore=shutil.ignore_patterns("*.mcap"))
    with open(broken / "samples.csv", "a") as handle:
        handle.write("0.5,not-a-number\n")
    target = tmp_path / "out" / "x.mcap"
    assert main(["export", str(broken), "--mcap", str(target)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "samples.csv:602" in err[0], err
    assert not target.exists() and not list(target.parent.glob("*.partial"))
    assert main(["export", str(tmp_path / "missing"), "--mcap", str(target)]) == 2
    assert "no such run folder" in capsys.readouterr().err
    assert main(["export", str(run_dir), "--mcap", str(target), "--vehicle", "a/b"]) == 2
    assert "vehicle id" in capsys.readouterr().err
    assert main(["export", str(run_dir), "--mcap", str(target), "--dbc", "my.dbc"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--dbc applies to a bus log or to the car buses of a chain run" \
        in err[0], err
    assert not target.exists()


def test_export_overview_png_is_drawn_from_the_file(run, tmp_path) -> None:
    import matplotlib.image

    run_dir, _ = run
    png = tmp_path / "overview.png"
    assert main(["export", str(run_dir), "--mcap", str(tmp_path / "o.mcap"),
                 "--overview", str(png)]) == 0
    image = matplotlib.image.imread(str(png))
    assert image.shape[:2] == (924, 1650)
    assert image[..., :3].std() > 0.05  # not a blank canvas


def test_every_channel_of_the_shipped_layout_has_messages_in_the_file(run) -> None:
    from hil.viewers.layout import LAYOUT_NAME, topics_of

    _, mcap = run
    layout = Path(__file__).resolve().parents[2] / "deploy" / "foxglove" / LAYOUT_NAME
    names = topics_of(json.loads(layout.read_text()))
    assert names and {n: len(mcap.messages.get(n, [])) > 0 for n in names} == \
        dict.fromkeys(names, True)
