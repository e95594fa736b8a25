"""Real Zenoh sessions on loopback, separate processes: a router (``hil
router``), a bench (an embedded ``hil run`` with the Zenoh part, or ``hil
bridge --replay``) and the subscriber (this test process).

Checks: every state sample of a scenario and every trigger event arrives
(counts equal the bus log / triggers.csv), every sample matches the JSON
schema and carries the JSON encoding, queryables answer, undecodable frames
are counted and published and never crash the bridge.
"""
from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import can
import pytest
from zenoh_testutil import (
    HIL,
    Collector,
    Proc,
    free_port,
    open_client,
    start_router,
    wait_until,
    write_scenario_log,
)

from hil.telemetry import schema
from tests.linkids import ID_MOTION, ID_POSE, STATE_PERIOD_S

pytestmark = pytest.mark.timeout(180)

HARNESS = Path(__file__).with_name("zenoh_bench_harness.py")


@pytest.fixture()
def router():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = start_router(endpoint)
    yield endpoint
    proc.stop()


@pytest.fixture()
def reader(router):
    session = open_client(router)
    yield session
    session.close()


def _schema_errors(collector: Collector, vehicle: str) -> list[str]:
    problems = []
    for key, payload, encoding, _ in collector.samples:
        topic = key.split("/", 2)[2]
        if not key.startswith(f"hil/{vehicle}/"):
            problems.append(f"unexpected key {key}")
            continue
        if encoding != "application/json":
            problems.append(f"{key}: encoding {encoding}")
        problems += [f"{key}: {e}" for e in schema.errors(topic, payload)]
    return problems


def _log_counts(path: Path) -> dict[int, int]:
    counts: dict[int, int] = {}
    for msg in can.LogReader(str(path)):
        counts[msg.arbitration_id] = counts.get(msg.arbitration_id, 0) + 1
    return counts


@pytest.mark.parametrize("realtime", [False, True], ids=["simulated-clock", "realtime"])
def test_every_state_sample_and_trigger_event_of_a_run_arrives(router, reader, tmp_path,
                                                                realtime) -> None:
    vehicle = f"run{int(realtime)}"
    collector = Collector()
    sub = reader.declare_subscriber(f"hil/{vehicle}/**", collector)
    run_dir = tmp_path / "run"
    duration = 4.0 if realtime else 10.0
    bench = Proc([sys.executable, str(HARNESS), router, vehicle, str(run_dir), str(duration),
                  *(["--realtime"] if realtime else [])], name="bench")
    replies: dict[str, dict] = {}
    try:
        if realtime:  # ask the queryables while the bench is live
            assert wait_until(lambda: collector.count(f"hil/{vehicle}/state") > 100, 30.0), \
                bench.output()
            for reply in reader.get(f"hil/{vehicle}/**", timeout=3.0):
                if reply.ok is not None:
                    replies[str(reply.ok.key_expr)] = json.loads(reply.ok.payload.to_bytes())
        assert bench.wait(120.0) == 0, bench.output()
        assert '"done": true' in bench.output()
        # the last samples in flight: the bridge's final stats and the sink's final
        # summary are published after everything else of the run
        assert wait_until(lambda: collector.of(f"hil/{vehicle}/bridge/stats") and any(
            s["final"] for s in collector.of(f"hil/{vehicle}/run/summary")), 20.0)
    finally:
        sub.undeclare()
        bench.kill()

    state_frames = _log_counts(run_dir / "bus.log")
    pose, motion = state_frames.get(ID_POSE, 0), state_frames.get(ID_MOTION, 0)
    assert pose == motion and pose > 0.9 * duration / STATE_PERIOD_S
    states = collector.of(f"hil/{vehicle}/state")
    assert len(states) == pose  # every state update of the scenario
    assert [s["sample"] for s in states] == list(range(1, pose + 1))
    assert [s["seq"] for s in states] == list(range(pose))  # nothing dropped anywhere

    with open(run_dir / "triggers.csv", newline="") as handle:
        triggers = [row for row in csv.DictReader(handle) if row["kind"] == "trigger"]
    events = collector.of(f"hil/{vehicle}/controller/trigger")
    assert len(events) == len(triggers) > 0  # every trigger event
    assert [(e["command"], e["t_s"]) for e in events] == \
        [(t["command"], float(t["t_s"])) for t in triggers]
    first = {e["command"]: e for e in reversed(events)}
    assert all(e["inter_event_s"] is None for e in first.values())  # NaN -> null

    assert collector.of(f"hil/{vehicle}/busload"), "no bus-load windows"
    assert collector.of(f"hil/{vehicle}/heartbeat") and collector.of(f"hil/{vehicle}/status")
    internals = collector.of(f"hil/{vehicle}/controller/internals")
    assert internals and all("distance_error_m" in p for p in internals)
    summaries = collector.of(f"hil/{vehicle}/run/summary")
    final = [s for s in summaries if s["final"]]
    assert len(final) == 1
    assert final[0]["triggers"]["traction"] == sum(t["command"] == "traction" for t in triggers)
    assert final[0]["samples"] == len(internals)
    metadata = collector.of(f"hil/{vehicle}/run/metadata")
    assert metadata and metadata[0]["controller"] == "et-acc" and metadata[0]["parameters"]
    stats = collector.of(f"hil/{vehicle}/bridge/stats")[-1]
    assert stats["queue_drops"] == 0 and stats["undecodable"] == 0
    assert stats["state_samples"] == pose and stats["state_unpaired"] == 0
    assert _schema_errors(collector, vehicle) == []
    if realtime:
        for topic in ("status", "heartbeat", "state", "run/metadata", "run/summary",
                      "bridge/stats", "sink/stats"):
            key = f"hil/{vehicle}/{topic}"
            assert key in replies, sorted(replies)
            assert schema.errors(topic, replies[key]) == []
        assert replies[f"hil/{vehicle}/run/summary"]["samples"] > 0
        assert replies[f"hil/{vehicle}/run/metadata"]["scenario"] == "round"


def _garbage() -> list[tuple[can.Message, str]]:
    from hil.common.codec import Codec, TractionCommand

    codec = Codec()
    good = codec.encode(TractionCommand(traction_n=10.0, counter=1))
    bad_crc = bytearray(good.data)
    bad_crc[0] ^= 0xFF
    return [
        (can.Message(arbitration_id=good.arbitration_id, data=bytes(bad_crc),
                     is_extended_id=False), "crc"),
        (can.Message(arbitration_id=good.arbitration_id, data=bytes(good.data[:3]),
                     is_extended_id=False), "dlc"),
        (can.Message(arbitration_id=0x555, data=b"\x00" * 8, is_extended_id=False),
         "unknown_id"),
        (can.Message(arbitration_id=0x18FF00C8, data=b"\x00" * 8, is_extended_id=True),
         "extended"),
        (can.Message(arbitration_id=good.arbitration_id, is_remote_frame=True, dlc=8,
                     is_extended_id=False), "remote"),
        (can.Message(arbitration_id=good.arbitration_id, data=bytes(good.data) + b"\x00" * 8,
                     is_fd=True, is_extended_id=False), "fd"),
        (can.Message(arbitration_id=0x20, is_error_frame=True, data=b"\x00" * 8,
                     is_extended_id=False), "error_frame"),
    ]


def test_replayed_log_with_undecodable_frames(router, reader, tmp_path) -> None:
    garbage = _garbage()
    log = tmp_path / "bench.log"
    counts = write_scenario_log(log, seconds=5.0, garbage=[m for m, _ in garbage])
    assert counts["garbage"] == len(garbage)
    collector = Collector()
    sub = reader.declare_subscriber("hil/replay/**", collector)
    summary = tmp_path / "bridge.json"
    bridge = Proc([*HIL, "bridge", "--connect", router, "--vehicle", "replay", "--replay",
                   str(log), "--replay-speed", "5", "--wait-subscriber", "20",
                   "--summary", str(summary)], name="bridge")
    try:
        code = bridge.process.wait(120)
        assert code == 0, bridge.output()
        wait_until(lambda: any(s["frames_rx"] == sum(counts.values())
                               for s in collector.of("hil/replay/bridge/stats")), 5.0)
    finally:
        sub.undeclare()
        bridge.kill()
    assert collector.count("hil/replay/state") == counts["PlantPose"]
    assert collector.count("hil/replay/command/traction") == counts["TractionCommand"]
    undecodable = collector.of("hil/replay/bridge/undecodable")
    assert sorted(u["reason"] for u in undecodable) == sorted(r for _, r in garbage)
    final = json.loads(summary.read_text())
    assert final["undecodable"] == len(garbage)
    assert final["undecodable_by_reason"] == {r: 1 for _, r in garbage}
    assert final["frames_rx"] == sum(counts.values())
    assert final["queue_drops"] == 0
    published_final = collector.of("hil/replay/bridge/stats")[-1]
    assert published_final["undecodable_by_reason"] == final["undecodable_by_reason"]
    assert _schema_errors(collector, "replay") == []
