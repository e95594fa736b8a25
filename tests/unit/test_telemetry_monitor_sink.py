"""Monitor model (pure: samples in, text out, time passed in) and the
sink's run summary."""
from __future__ import annotations

import json
import math

import pytest
from telemetry_samples import raw, sample

from hil.telemetry import schema
from hil.telemetry.monitor import MonitorModel
from hil.telemetry.sink import RunSummary


def feed(model: MonitorModel, topic: str, fields: dict, now: float, vehicle="b1") -> None:
    """A complete (schema-valid) sample of ``topic`` with ``fields`` set."""
    assert model.ingest(f"hil/{vehicle}/{topic}", json.dumps(sample(topic, **fields)).encode(),
                        now) is None


def test_monitor_shows_the_live_bench() -> None:
    model = MonitorModel()
    feed(model, "state", {"x_m": 12.5, "y_m": -3.25, "psi_rad": 0.5, "u_mps": 5.0,
                          "r_radps": 0.1, "sample": 42}, 10.0)
    feed(model, "controller/internals", {"t_s": 4.2, "distance_error_m": 0.123,
                                         "heading_error_rad": -0.045}, 10.0)
    feed(model, "command/traction", {"traction_n": 812.5}, 9.7)
    feed(model, "command/steering", {"steering_rad": 0.0123}, 8.0)
    for k in range(10):  # 10 traction events within the last 5 s: 2 Hz
        feed(model, "controller/trigger", {"t_s": k, "command": "traction"}, 6.0 + 0.4 * k)
    feed(model, "controller/trigger", {"t_s": 0, "command": "steering"}, 1.0)  # old
    feed(model, "busload", {"window_s": 1.0, "load": 0.1234, "bitrate": 500000,
                            "by_class": {"state": {"frames": 200, "bits": 1, "load": 0.1}}},
         9.9)
    feed(model, "busload", {"window_s": 0.1, "load": 0.5, "bitrate": 500000,
                            "by_class": {}}, 9.95)
    feed(model, "heartbeat", {"mode": "running", "armed": True, "trigger_mode": "event"}, 9.95)
    feed(model, "status", {"safe_state": False, "fault": "none", "rejected_frames": 0,
                           "overruns": 0}, 9.9)
    text = "\n".join(model.render(10.0))
    assert "── b1 ── LIVE" in text
    assert "12.50" in text and "-3.25" in text and "sample 42" in text
    assert "L_e=   0.123" in text and "ψ_e= -0.045" in text
    assert "812.5 N" in text and "age 300 ms" in text
    assert "0.0123 rad" in text and "age 2.0 s" in text
    assert "triggers     10  rate   2.0 Hz" in text
    assert "triggers      1  rate   0.0 Hz" in text
    assert "12.3 % of 500000 bit/s (1 s window" in text  # the 1 s window is preferred
    assert "running  armed=yes  event" in text and "ok" in text
    assert "fault=none" in text


def test_monitor_flags_stale_bench_lost_heartbeat_and_faults() -> None:
    model = MonitorModel()
    feed(model, "heartbeat", {"mode": "fault", "armed": False, "trigger_mode": "event"}, 1.0)
    feed(model, "status", {"safe_state": True, "fault": "heartbeat_lost",
                           "rejected_frames": 3, "overruns": 0}, 1.0)
    feed(model, "controller/fault", {"t_s": 0.9, "reason": "state_timeout"}, 1.0)
    text = "\n".join(model.render(13.5))
    assert "STALE: nothing for 12.5 s" in text
    assert "LOST" in text and "safe_state=YES" in text and "heartbeat_lost" in text
    assert "CONTROLLER FAULT: state_timeout" in text


def test_monitor_before_any_bench_and_with_garbage() -> None:
    model = MonitorModel()
    assert "waiting for telemetry" in "\n".join(model.render(0.0))
    # no bench b2 yet: garbage is counted without a bench and does not create one
    assert model.ingest("hil/b2/state", b"not json", 1.0) == "not_json"
    assert model.ingest("elsewhere/b2/state", b"{}", 1.0) == "outside_prefix"
    assert model.ingest("hil/b2", b"{}", 1.0) == "outside_prefix"
    assert model.ingest("hil/b\x1b[2J/state", raw("state"), 1.0) == "bad_vehicle_id"
    assert model.vehicles == {}
    # once b2 sent a valid sample, its garbage is counted on it
    assert model.ingest("hil/b2/heartbeat", raw("heartbeat"), 1.0) is None
    assert model.ingest("hil/b2/state", b"not json", 1.0) == "not_json"
    assert model.ingest("hil/b2/state", b"[1, 2]", 1.0) == "not_object"
    assert model.ingest("hil/b2/state", json.dumps({"x_m": 1.0}).encode(), 1.0) == "schema"
    assert model.vehicles["b2"].invalid == 3 and model.vehicles["b2"].samples == 1
    assert model.rejected == {"outside_prefix": 2, "not_json": 1, "bad_vehicle_id": 1}
    text = "\n".join(model.render(1.5))
    assert "(3 invalid samples: not_json 1, not_object 1, schema 1)" in text
    assert ("rejected samples not shown on any bench: bad_vehicle_id 1, not_json 1, "
            "outside_prefix 2") in text
    assert "  state     -" in text  # nothing invalid is shown


def test_monitor_shows_strings_of_a_sample_safely() -> None:
    """A valid sample may carry any string: no escape sequence or newline of it
    reaches the terminal, and it is shortened."""
    model = MonitorModel()
    feed(model, "status", {"fault": "\x1b[2J\n── fake ── LIVE" + "x" * 200}, 1.0)
    feed(model, "controller/fault", {"reason": "a\rb\u202ec"}, 1.0)
    text = "\n".join(model.render(1.0))
    assert "\x1b" not in text and "\r" not in text and "\u202e" not in text
    assert "fault=?[2J?── fake ── LIVE" in text and "…" in text
    assert "── fake" not in text.split("fault=")[0]  # no line of its own
    assert "CONTROLLER FAULT: a?b?c" in text


def test_monitor_memory_is_bounded() -> None:
    model = MonitorModel(max_vehicles=3)
    for k in range(5):  # a further bench takes the place of the least recently heard
        model.ingest(f"hil/v{k}/heartbeat", raw("heartbeat"), 1.0 + k)
    assert sorted(model.vehicles) == ["v2", "v3", "v4"] and model.evicted == 2
    assert model.rejected == {}
    for k in range(12):  # 12 window lengths: the 8 newest are kept
        feed(model, "busload", {"window_s": 0.5 + k}, 10.0 + k, vehicle="v4")
    assert sorted(model.vehicles["v4"].busload) == [4.5 + k for k in range(8)]


def test_fake_benches_never_hide_a_live_one_for_good() -> None:
    """issue 20: 64 fake benches hid the real one from hil monitor for good.
    Now the real one takes a slot at its first sample and keeps it while it
    is heard; a named (pinned) bench is never evicted, however many fakes."""
    model = MonitorModel()
    for k in range(64):
        model.ingest(f"hil/fake{k}/heartbeat", raw("heartbeat"), 1.0)
    model.ingest("hil/bench1/heartbeat", raw("heartbeat"), 2.0)
    assert "bench1" in model.vehicles and len(model.vehicles) == 64
    for k in range(20_000):  # a flood of new ids, the real bench heard every 100 of them
        model.ingest(f"hil/flood{k}/heartbeat", raw("heartbeat"), 3.0 + k * 1e-4)
        if k % 50 == 0:
            model.ingest("hil/bench1/heartbeat", raw("heartbeat"), 3.0 + k * 1e-4)
    assert "bench1" in model.vehicles and len(model.vehicles) == 64
    pinned = MonitorModel(pinned=("bench1",))
    pinned.ingest("hil/bench1/heartbeat", raw("heartbeat"), 0.0)
    for k in range(1000):
        pinned.ingest(f"hil/fake{k}/heartbeat", raw("heartbeat"), 1.0 + k)
    assert "bench1" in pinned.vehicles and len(pinned.vehicles) == 64


def test_monitor_started_late_uses_query_replies_and_the_summary() -> None:
    model = MonitorModel()
    model.ingest("hil/b1/run/summary", json.dumps(sample(
        "run/summary", samples=100, triggers={"traction": 17, "steering": 9},
        distance_error_rms_m=0.2, distance_error_max_m=0.5, final=False)).encode(),
        5.0, from_query=True)
    model.ingest("hil/b1/heartbeat", json.dumps(sample(
        "heartbeat", mode="running", armed=True, trigger_mode="event",
        wall_time_s=1000.0)).encode(), 5.0, from_query=True, wall_now_s=1000.25)
    text = "\n".join(model.render(5.0))
    assert "triggers     17" in text and "triggers      9" in text
    assert "STALE: no live sample yet" in text  # a reply is not a live sample
    assert "age 250 ms" in text  # the stored heartbeat's age, from its wall_time_s


def test_run_summary_indices() -> None:
    summary = RunSummary()
    # L_e = 1, 3, 1 at t = 0, 1, 2: rms sqrt(11/3), max 3, IAE = 2 + 2 = 4 m s
    for t, distance, heading in ((0.0, 1.0, 0.1), (1.0, -3.0, -0.2), (2.0, 1.0, float("nan"))):
        summary.add_internals({"t_s": t, "distance_error_m": distance,
                               "heading_error_rad": heading})
    summary.add_internals({"t_s": float("nan")})  # ignored
    for t, inter in ((0.0, None), (0.5, 0.5), (2.0, 1.5)):
        summary.add_trigger({"command": "traction", "t_s": t, "inter_event_s": inter})
    summary.add_trigger({"command": "steering", "t_s": 1.0, "inter_event_s": float("nan")})
    summary.add_fault({"reason": "law_nan"})
    out = summary.as_dict()
    assert out["samples"] == 3 and out["t_s"] == 2.0
    assert out["distance_error_rms_m"] == pytest.approx(math.sqrt(11 / 3))
    assert out["distance_error_max_m"] == 3.0
    assert out["distance_error_iae_ms"] == pytest.approx(4.0)
    assert out["heading_error_rms_rad"] == pytest.approx(math.sqrt((0.01 + 0.04) / 2))
    assert out["heading_error_max_rad"] == pytest.approx(0.2)
    assert out["triggers"] == {"traction": 3, "steering": 1}
    assert out["trigger_rate_hz"]["traction"] == pytest.approx(1.5)
    assert out["mean_inter_event_s"] == {"traction": pytest.approx(1.0), "steering": None}
    assert out["faults"] == ["law_nan"]
    assert schema.errors("run/summary", {**out, "wall_time_s": 0.0, "seq": 0}) == []


def test_empty_run_summary_is_valid() -> None:
    out = RunSummary().as_dict()
    assert out["samples"] == 0 and out["distance_error_rms_m"] is None
    assert schema.errors("run/summary", {**out, "wall_time_s": 0.0, "seq": 0}) == []


def test_monitor_says_stopped_after_a_planned_stop() -> None:
    """The controller's stop sequence (heartbeat "stopping", the plant latched with
    fault controller_stopping) then silence: the end of a run, not a fault."""
    from hil.link.supervision import PLANNED_STOP
    from hil.telemetry import monitor

    assert monitor.PLANNED_STOP == PLANNED_STOP  # one name on both sides of the layers
    model = MonitorModel()
    feed(model, "heartbeat", {"mode": "stopping", "armed": False, "trigger_mode": "event"}, 1.0)
    feed(model, "status", {"safe_state": True, "fault": "controller_stopping",
                           "rejected_frames": 0, "overruns": 0}, 1.0)
    text = "\n".join(model.render(4.0))
    assert "── b1 ── STOPPED 3.0 s ago" in text
    assert "age 3.0 s  stopped" in text
    assert "plant     stopped (the controller's planned stop" in text
    assert "LOST" not in text and "STALE" not in text and "safe_state=YES" not in text
    # a real fault after the same silence still reads as one
    model = MonitorModel()
    feed(model, "heartbeat", {"mode": "running", "armed": True, "trigger_mode": "event"}, 1.0)
    feed(model, "status", {"safe_state": True, "fault": "heartbeat_lost",
                           "rejected_frames": 0, "overruns": 0}, 1.0)
    text = "\n".join(model.render(4.0))
    assert "STALE: nothing for 3.0 s" in text and "LOST" in text and "safe_state=YES" in text


def test_the_viewers_event_log_says_the_same() -> None:
    """The MCAP/Foxglove event log: the planned stop is info, a fault a warning."""
    from hil.viewers.events import EventLog

    log = EventLog()
    log.events("status", {"safe_state": False, "fault": "none"}, 1)
    (stopped,) = log.events("status", {"safe_state": True, "fault": "controller_stopping"}, 2)
    assert stopped["level"] == 2 and "planned stop" in stopped["message"]  # foxglove.Log INFO
    log = EventLog()
    log.events("status", {"safe_state": False, "fault": "none"}, 1)
    (fault,) = log.events("status", {"safe_state": True, "fault": "heartbeat_lost"}, 2)
    assert fault["level"] == 3 and "SAFE STATE: fault heartbeat_lost" in fault["message"]
