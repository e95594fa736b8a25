"""The 3D panel's channels (hil.viewers.scene): which payload makes which pose,
the file's whole paths (thinned by a fixed stride), the live trails (bounded,
one point per step, one update per period), car/truth's estimate error, and
the live forwarder deriving them from Zenoh samples like the export does."""
from __future__ import annotations

import json
import math

import pytest

from hil.telemetry import schema
from hil.telemetry.payloads import truth_payload
from hil.viewers import scene
from hil.viewers.events import EventLog
from hil.viewers.live import LiveForwarder, SampleValidator
from tests.unit.test_viewers_live import FakeChannels, raw, state

ENVELOPE = {"wall_time_s": 1797132670.5, "seq": 0}
TRUTH = {"t_s": 2.5, "x_m": 10.0, "y_m": 5.0, "psi_rad": 7.0, "u_mps": 4.0, "v_mps": 0.25,
         "r_radps": 0.125, "traction_applied_n": 812.5, "steering_applied_rad": 0.03125,
         "car_engaged": 1.0}
ESTIMATE = {"x_m": 10.5, "y_m": 4.75, "psi_rad": 7.0 - 2 * math.pi + 0.01, "u_mps": 4.5,
            "v_mps": 0.0, "r_radps": 0.0}


def test_each_source_makes_its_pose() -> None:
    (tf, tf_payload), (pose, pose_payload) = scene.derive("state", state(), 7)
    assert (tf, pose) == ("tf", "pose/estimate")
    assert tf_payload["child_frame_id"] == scene.VEHICLE_FRAME
    assert tf_payload["parent_frame_id"] == pose_payload["frame_id"] == scene.WORLD_FRAME
    assert tf_payload["translation"] == pose_payload["pose"]["position"] == \
        {"x": 1.5, "y": -2.25, "z": 0.0}
    assert tf_payload["rotation"] == scene.yaw_quaternion(0.5)
    assert tf_payload["timestamp"] == {"sec": 0, "nsec": 7}
    ((topic, truth),) = scene.derive("car/truth", TRUTH, 10**9 + 3)
    assert topic == "pose/truth" and truth["pose"] == scene.pose(10.0, 5.0, 7.0)
    reference = {"t_s": 1.0, "x_d_m": 3.0, "y_d_m": 4.0, "vx_d_mps": 0.0, "vy_d_mps": 2.0,
                 "ax_d_mps2": 0.0, "ay_d_mps2": 0.0}
    ((topic, ref),) = scene.derive("controller/reference", reference, 5)
    assert topic == "pose/reference" and ref["pose"] == scene.pose(3.0, 4.0, math.pi / 2)
    assert scene.derive("controller/internals", {"t_s": 1.0}, 5) == []


@pytest.mark.parametrize("bad", [None, math.nan, math.inf, "1.0", True])
def test_a_value_that_is_not_a_finite_number_makes_no_message(bad) -> None:
    assert scene.derive("state", {**state(), "x_m": bad}, 1) == []
    assert scene.derive("car/truth", {**TRUTH, "psi_rad": bad}, 1) == []
    assert scene.planar_pose("controller/reference", {"x_d_m": 1.0, "y_d_m": 2.0,
                                                      "vx_d_mps": bad, "vy_d_mps": 0.0}) is None


def test_a_file_holds_each_path_whole_or_thinned_by_a_fixed_stride() -> None:
    points = [(float(k), 0.0) for k in range(10)]
    assert scene.thinned(points, 10) == points
    assert scene.thinned(points, 4) == [(0.0, 0.0), (3.0, 0.0), (6.0, 0.0), (9.0, 0.0)]
    assert scene.thinned(points, 3) == [(0.0, 0.0), (4.0, 0.0), (8.0, 0.0), (9.0, 0.0)]
    update = scene.path_scene(42, {"reference": points, "estimate": [], "truth": points[:2]})
    assert [e["id"] for e in update["entities"]] == ["path/reference", "path/truth"]
    (line,) = update["entities"][0]["lines"]
    assert [(p["x"], p["y"]) for p in line["points"]] == points
    assert update["entities"][0]["lifetime"] == {"sec": 0, "nsec": 0}  # kept until replaced


def test_live_trails_are_bounded_stepped_and_rate_limited() -> None:
    trails = scene.LiveTrails(points=3, step_s=0.2, period_s=1.0)
    second = 10**9
    assert trails.add("state", {**state(), "bus_time_s": 0.0, "x_m": 0.0}, 0) is not None
    assert trails.add("state", {**state(), "bus_time_s": 0.1, "x_m": 1.0}, 1) is None  # step
    assert trails.add("state", {**state(), "bus_time_s": 0.2, "x_m": 2.0}, 2) is None  # period
    for k, t in enumerate((0.4, 0.6, 0.8)):
        trails.add("state", {**state(), "bus_time_s": t, "x_m": 3.0 + k}, 3 + k)
    update = trails.add("status", {"safe_state": False}, second)  # the period has passed
    (entity,) = update["entities"]
    assert [p["x"] for p in entity["lines"][0]["points"]] == [3.0, 4.0, 5.0]  # the last 3
    assert trails.add("status", {}, 3 * second) is None  # nothing new: no update
    update = trails.add("state", {**state(), "bus_time_s": 0.0, "x_m": 9.0}, 3 * second)
    assert [p["x"] for p in update["entities"][0]["lines"][0]["points"]] == [9.0]  # a new run


def test_car_truth_carries_the_estimates_error() -> None:
    payload = truth_payload(TRUTH, ESTIMATE)
    assert schema.errors("car/truth", {**ENVELOPE, **payload}) == []
    error = payload["estimate_error"]
    assert (error["x_m"], error["y_m"], error["u_mps"], error["v_mps"], error["r_radps"]) == \
        (0.5, -0.25, 0.5, -0.25, -0.125)
    assert error["position_m"] == math.hypot(0.5, -0.25)
    assert error["psi_rad"] == pytest.approx(0.01, abs=1e-12)  # wrapped, not -2π + 0.01
    assert payload["car_engaged"] is True and payload["t_s"] == 2.5
    before_any_estimate = truth_payload(TRUTH, dict.fromkeys(ESTIMATE, math.nan))
    assert set(before_any_estimate["estimate_error"].values()) == {None}
    assert schema.errors("car/truth", {**ENVELOPE, **before_any_estimate}) == []


def test_the_car_engaging_and_disengaging_are_events() -> None:
    log = EventLog()
    truth = truth_payload(TRUTH, ESTIMATE)
    assert log.events("car/truth", {**truth, "car_engaged": False}, 1) == []
    (engaged,) = log.events("car/truth", truth, 2)
    assert engaged["message"] == "car engaged at t = 2.50 s" and engaged["name"] == "car"
    assert log.events("car/truth", truth, 3) == []
    (disengaged,) = log.events("car/truth", {**truth, "car_engaged": False}, 4)
    assert "disengaged" in disengaged["message"] and disengaged["level"] == 2


def test_the_live_forwarder_derives_the_3d_channels() -> None:
    channels = FakeChannels()
    forwarder = LiveForwarder(channels, SampleValidator())
    assert forwarder.handle("hil/b/state", raw(state()), 10)
    truth = {**ENVELOPE, **truth_payload(TRUTH, ESTIMATE)}
    assert forwarder.handle("hil/b/car/truth", raw(truth), 20)
    assert forwarder.handle("hil/b/run/metadata", raw({**ENVELOPE, "scenario": "round",
                                                       "controller": "et-acc",
                                                       "trigger_mode": "event",
                                                       "parameters": {}}), 30)
    assert forwarder.handle("hil/b/controller/internals", raw({**ENVELOPE, "t_s": 0.5}), 40)
    assert channels.of("/hil/b/tf") == [scene.frame_transform(10, "vehicle", 1.5, -2.25, 0.5)]
    assert channels.of("/hil/b/pose/estimate") == [scene.pose_in_frame(10, 1.5, -2.25, 0.5)]
    assert channels.of("/hil/b/pose/truth") == [scene.pose_in_frame(20, 10.0, 5.0, 7.0)]
    (reference,) = channels.of("/hil/b/controller/reference")
    assert channels.of("/hil/b/pose/reference") == [scene.pose_in_frame(
        40, reference["x_d_m"], reference["y_d_m"],
        math.atan2(reference["vy_d_mps"], reference["vx_d_mps"]))]
    (first,) = channels.of("/hil/b/scene")  # the first state; the rest within the period
    assert [e["id"] for e in first["entities"]] == ["path/estimate"]
    engaged = [e for e in channels.of("/hil/b/events") if e["name"] == "car"]
    assert [e["message"] for e in engaged] == ["car engaged at t = 2.50 s"]
    stats = forwarder.stats()
    assert stats["refused"] == {} and stats["forwarded"] == 4
    assert stats["derived"] == len(channels.logged) - 4
    assert json.loads(json.dumps(first)) == first


def test_the_servers_timer_sends_the_last_stretch_of_a_trail() -> None:
    """A run that ends within a period: its last points go out on the tick."""
    channels = FakeChannels()
    forwarder = LiveForwarder(channels, SampleValidator())
    second = 10**9
    assert forwarder.handle("hil/b/state", raw(state(bus_time_s=0.0)), 0)
    assert forwarder.handle("hil/b/state", raw(state(seq=1, bus_time_s=0.5, x_m=7.0)), 1)
    assert len(channels.of("/hil/b/scene")) == 1  # the first point only, period not over
    assert forwarder.tick(second - 1) == 0
    assert forwarder.tick(second) == 1
    (entity,) = channels.of("/hil/b/scene")[-1]["entities"]
    assert [p["x"] for p in entity["lines"][0]["points"]] == [1.5, 7.0]
    assert forwarder.tick(5 * second) == 0  # nothing new
    assert forwarder.stats()["derived"] == len(channels.logged) - 2
