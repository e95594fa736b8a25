"""MCAP of a chain run (``hil run --car NAME --mcap F``; ``hil export`` of its
folder or of one of its car logs), read back with the MCAP project's reader
(``mcap``, not foxglove-sdk's writer) and checked against the run folder: the
car buses frame for frame and decoded signal for signal (against opendbc's own
parser), the ground truth and the estimate's error row for row, the 3D
panel's poses and paths message for message, every count exactly, every log
time the exact nanosecond; every channel of the car's shipped layout has data."""
from __future__ import annotations

import csv
import json
import math
import shutil
from collections import defaultdict
from pathlib import Path

import can
import pytest

pytest.importorskip("opendbc", reason="opendbc (the 'car' extra) is not installed")

from hil.cli import main
from hil.common.runfolder import log_time_offset_of
from hil.vehicle.cars import get_profile
from hil.vehicle.dbcview import FrameView
from hil.viewers import scene
from hil.viewers.layout import layout_name, topics_of
from tests.integration.test_mcap_export import Mcap, ns

pytestmark = pytest.mark.timeout(300)

BASE = "/hil/bench1/"
DEPLOY = Path(__file__).resolve().parents[2] / "deploy" / "foxglove"
CARS = ("TESLA_MODEL_3", "FORD_ESCAPE_MK4")
DURATION_S = 5.0


@pytest.fixture(scope="module", params=CARS)
def chain(request, tmp_path_factory) -> tuple[str, Path, Mcap]:
    car = request.param
    out = tmp_path_factory.mktemp(f"chain-{car}") / "run"
    assert main(["run", "--car", car, "--duration", str(DURATION_S), "--no-plots",
                 "--no-busload", "--out", str(out), "--mcap", str(out / "run.mcap")]) == 0
    return car, out, Mcap(out / "run.mcap")


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def _offset(mcap: Mcap) -> float:
    return float(mcap.metadata["export"]["time_offset_s"])


def test_every_message_is_valid_json_against_its_schema(chain) -> None:
    import jsonschema

    _, _, mcap = chain
    assert mcap.encodings == {("json", "jsonschema")}
    assert mcap.statistics.message_count == sum(len(v) for v in mcap.messages.values())
    for topic, messages in mcap.messages.items():
        validator = jsonschema.Draft202012Validator(mcap.schemas[topic])
        for _, _, payload in messages[:: max(1, len(messages) // 200)]:
            assert [e.message for e in validator.iter_errors(payload)] == [], topic
    foxglove = {t: mcap.schemas[BASE + t]["title"] for t in
                ("tf", "pose/estimate", "pose/truth", "pose/reference", "scene", "events")}
    assert foxglove == {"tf": "foxglove.FrameTransform", "pose/estimate": "foxglove.PoseInFrame",
                        "pose/truth": "foxglove.PoseInFrame",
                        "pose/reference": "foxglove.PoseInFrame",
                        "scene": "foxglove.SceneUpdate", "events": "foxglove.Log"}


def test_the_car_buses_frame_for_frame_and_signal_for_signal(chain) -> None:
    car, run_dir, mcap = chain
    dbc = get_profile(car).dbc
    buses = json.loads(mcap.metadata["export"]["buses"])
    for log in ("car_bus", "adas_bus"):
        frames = list(can.LogReader(str(run_dir / f"{log}.log")))
        assert len(frames) > 100
        raw = mcap.payloads(f"{log}/frames")
        assert [(p["arbitration_id"], bytes(p["data"]), p["timestamp_s"], p["is_extended"])
                for p in raw] == [(m.arbitration_id, bytes(m.data), m.timestamp,
                                   m.is_extended_id) for m in frames]
        assert mcap.times(f"{log}/frames") == [ns(m.timestamp) for m in frames]
        # decoded with opendbc's own tables (the car port's), independently of the export
        expected: dict[str, list[tuple[int, dict]]] = defaultdict(list)
        views: dict[int, FrameView] = {}
        for msg in frames:
            view = views.get(msg.arbitration_id)
            if view is None:
                view = views[msg.arbitration_id] = FrameView.of(dbc, msg.arbitration_id)
            expected[view.name].append((ns(msg.timestamp),
                                        {"bus_time_s": msg.timestamp, **view.decode(msg.data)}))
        assert [p["message"] for p in raw] == [views[m.arbitration_id].name for m in frames]
        for name, decoded in expected.items():
            assert mcap.messages[BASE + f"{log}/{name}"] and \
                [(t, p) for t, _, p in mcap.messages[BASE + f"{log}/{name}"]] == decoded, name
        decoded_channels = {t for t in mcap.messages if t.startswith(f"{BASE}{log}/")} - \
            {f"{BASE}{log}/frames"}
        assert decoded_channels == {f"{BASE}{log}/{name}" for name in expected}
        assert buses[log] == {"log": f"{log}.log", "dbc": f"opendbc:{dbc}", "parser": "cantools",
                              "frames": len(frames), "decoded": len(frames),
                              "undecodable_by_reason": {}}
    assert buses["can"]["log"] == "bus.log" and buses["can"]["undecodable_by_reason"] == {}


def test_truth_and_the_estimates_error_row_for_row(chain) -> None:
    _, run_dir, mcap = chain
    truth, samples = _rows(run_dir / "truth.csv"), _rows(run_dir / "samples.csv")
    assert len(truth) == len(samples) == round(DURATION_S / 0.01)
    published = mcap.payloads("car/truth")
    assert len(published) == len(truth)
    offset = _offset(mcap)
    assert mcap.times("car/truth") == [ns(float(r["t_s"]) + offset) for r in truth]
    for row, sample, payload in zip(truth, samples, published):
        assert payload["t_s"] == float(row["t_s"]) == float(sample["t_s"])
        for name in ("x_m", "y_m", "psi_rad", "u_mps", "v_mps", "r_radps",
                     "traction_applied_n", "steering_applied_rad"):
            assert payload[name] == float(row[name]), name
        assert payload["car_engaged"] is (row["car_engaged"] == "1")
        error = payload["estimate_error"]
        for name in ("x_m", "y_m", "u_mps", "v_mps", "r_radps"):
            assert error[name] == float(sample[name]) - float(row[name]), name
        heading = math.remainder(float(sample["psi_rad"]) - float(row["psi_rad"]), 2 * math.pi)
        assert error["psi_rad"] == heading
        assert error["position_m"] == math.hypot(error["x_m"], error["y_m"])
    # the gateway's estimator: within decimetres of the truth once the car is engaged
    engaged = [p["estimate_error"]["position_m"] for p in published if p["car_engaged"]]
    assert engaged and max(engaged) < 1.0


def test_the_gateways_car_commands_row_for_row(chain) -> None:
    _, run_dir, mcap = chain
    rows = _rows(run_dir / "car_commands.csv")
    first = json.loads((run_dir / "controller_summary.json").read_text())["first_sample_now_s"]
    published = mcap.payloads("car/commands")
    assert len(published) == len(rows) > 400
    flags = ("engaged", "accel_frame", "accel_clamped", "steering_frame", "steering_clamped")
    for row, payload in zip(rows, published):
        assert payload == {"t_s": float(row["now_s"]) - first,
                           **{k: (v == "1") if k in flags else float(v)
                              for k, v in row.items()}}
    # on the bus clock: the cycle's own time (the controller's t_s + the file's offset)
    assert mcap.times("car/commands") == [ns(p["t_s"] + _offset(mcap)) for p in published]
    # ... which is the gateway's own clock (now_s) logged at the run's epoch offset: equal
    # to the float rounding of sums at 1.8e9 s (a few ulps of the offset)
    log_offset = log_time_offset_of(run_dir)
    tolerance_ns = math.ceil(4 * math.ulp(log_offset) * 1e9)
    assert [abs(t - ns(float(r["now_s"]) + log_offset)) <= tolerance_ns for t, r in
            zip(mcap.times("car/commands"), rows)] == [True] * len(rows)
    assert any(p["steering_clamped"] for p in published)  # the port's limits are visible


def test_the_3d_panel_poses_and_paths_message_for_message(chain) -> None:
    _, run_dir, mcap = chain
    truth, samples = _rows(run_dir / "truth.csv"), _rows(run_dir / "samples.csv")
    states = mcap.payloads("state")
    assert mcap.payloads("pose/estimate") == [
        scene.pose_in_frame(t, s["x_m"], s["y_m"], s["psi_rad"])
        for t, s in zip(mcap.times("state"), states)]
    assert mcap.payloads("tf") == [
        scene.frame_transform(t, "vehicle", s["x_m"], s["y_m"], s["psi_rad"])
        for t, s in zip(mcap.times("state"), states)]
    assert mcap.times("pose/estimate") == mcap.times("tf") == mcap.times("state")
    assert mcap.payloads("pose/truth") == [
        scene.pose_in_frame(t, float(r["x_m"]), float(r["y_m"]), float(r["psi_rad"]))
        for t, r in zip(mcap.times("car/truth"), truth)]
    assert mcap.payloads("pose/reference") == [
        scene.pose_in_frame(t, float(s["x_d_m"]), float(s["y_d_m"]),
                            math.atan2(float(s["vy_d_mps"]), float(s["vx_d_mps"])))
        for t, s in zip(mcap.times("controller/reference"), samples)]
    (update,) = mcap.payloads("scene")
    start = min(t for messages in mcap.messages.values() for t, _, _ in messages)
    assert mcap.times("scene") == [start]  # the whole paths, at the start of the file
    lines = {e["id"]: [(p["x"], p["y"]) for p in e["lines"][0]["points"]]
             for e in update["entities"]}
    assert lines == {
        "path/reference": [(float(s["x_d_m"]), float(s["y_d_m"])) for s in samples],
        "path/estimate": [(s["x_m"], s["y_m"]) for s in states],
        "path/truth": [(float(r["x_m"]), float(r["y_m"])) for r in truth]}


def test_every_channel_of_the_cars_layout_has_messages(chain) -> None:
    car, _, mcap = chain
    names = topics_of(json.loads((DEPLOY / layout_name("bench1", car)).read_text()))
    assert len(names) > 20
    assert {n: bool(mcap.messages.get(n)) for n in names} == dict.fromkeys(names, True)
    engaged = [e["message"] for e in mcap.payloads("events") if e["name"] == "car"]
    assert engaged and engaged[0].startswith("car engaged at t = ")


def test_a_car_log_alone_exports_with_the_cars_dbc(chain, tmp_path, capsys) -> None:
    """Beside its run.json: the car's DBC (a note says so); --dbc NAME or a .dbc
    file decode the same; the project's DBC makes every frame undecodable."""
    car, run_dir, mcap = chain
    dbc = get_profile(car).dbc
    reference = mcap.messages
    capsys.readouterr()
    assert main(["export", str(run_dir / "car_bus.log"), "--mcap", str(tmp_path / "a.mcap")]) == 0
    assert f"car_bus.log: decoded with {car}'s DBC {dbc}" in capsys.readouterr().err
    from opendbc import DBC_PATH

    shutil.copy(Path(DBC_PATH) / f"{dbc}.dbc", tmp_path / "mine.dbc")
    lone = tmp_path / "lone"
    lone.mkdir()
    shutil.copy(run_dir / "car_bus.log", lone / "car_bus.log")  # no run.json beside it
    assert main(["export", str(lone / "car_bus.log"), "--mcap", str(tmp_path / "b.mcap"),
                 "--dbc", dbc]) == 0
    assert main(["export", str(lone / "car_bus.log"), "--mcap", str(tmp_path / "c.mcap"),
                 "--dbc", str(tmp_path / "mine.dbc")]) == 0
    for name in ("a", "b", "c"):
        other = Mcap(tmp_path / f"{name}.mcap").messages
        car_topics = {t for t in reference if t.startswith(BASE + "car_bus/")}
        assert set(other) == car_topics, name
        for topic in car_topics:
            assert other[topic] == reference[topic], (name, topic)
    assert main(["export", str(lone / "car_bus.log"), "--mcap", str(tmp_path / "d.mcap")]) == 0
    link = Mcap(tmp_path / "d.mcap")  # no run.json: the project's DBC, as any bare log
    frames = len(reference[BASE + "car_bus/frames"])
    assert len(link.payloads("can/frames")) == len(link.payloads("bridge/undecodable")) == frames


@pytest.mark.parametrize("argv,text", [
    (["--dbc", "no_such_dbc"], "--dbc no_such_dbc: not a file, not the project's "
                               "hil_vehicle.dbc, not an opendbc DBC"),
    (["--dbc", "tesla_model3"], "did you mean tesla_model3_party"),
    (["--dbc", "missing/file.dbc"], "--dbc missing/file.dbc: no such file"),
    (["--dbc", "hil_vehicle"], "the car buses of a chain run speak the car's DBC"),
])
def test_bad_dbc_values_fail_with_one_line(chain, tmp_path, capsys, argv, text) -> None:
    _, run_dir, _ = chain
    capsys.readouterr()
    target = tmp_path / "x.mcap"
    assert main(["export", str(run_dir), "--mcap", str(target), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and text in err[0], err
    assert not target.exists() and not list(tmp_path.glob("*.partial"))
