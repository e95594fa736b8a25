"""Bridge decoding and payloads, with an in-memory publisher (no zenoh)."""
from __future__ import annotations

from typing import Any

import can
import pytest

from hil.common.codec import (
    Codec,
    ControllerHeartbeat,
    PlantMotion,
    PlantPose,
    PlantStatus,
    SteeringCommand,
    TractionCommand,
    wrap_angle,
)
from hil.telemetry import schema
from hil.telemetry.bridge import Bridge
from hil.telemetry.keys import KeySpace
from hil.telemetry.payloads import StatePairer, json_safe
from hil.telemetry.publisher import QueuedPublisher
from tests.linkids import ID_POSE, ID_T


class FakePublisher:
    """What Bridge needs of QueuedPublisher; keeps every submitted sample with
    the envelope fields the real one adds."""

    def __init__(self) -> None:
        self.samples: list[tuple[str, dict[str, Any]]] = []
        self.periodic: dict[str, Any] = {}
        self.handlers: dict[str, Any] = {}

    def submit(self, topic: str, payload: dict[str, Any]) -> bool:
        self.samples.append((topic, json_safe({**payload, "wall_time_s": 1.0,
                                               "seq": len(self.samples)})))
        return True

    def add_periodic(self, topic, handler, period_s) -> None:
        self.periodic[topic] = handler

    def add_query_handler(self, topic, handler) -> None:
        self.handlers[topic] = handler

    def stats(self) -> dict[str, Any]:
        return {"published": len(self.samples), "queue_drops": 0, "no_session_drops": 0,
                "publish_errors": 0, "unmatched_puts": 0, "queue_depth": 0,
                "queue_capacity": 10, "session_open": False, "session_opens": 0,
                "uptime_s": 0.0}

    def of(self, topic: str) -> list[dict[str, Any]]:
        return [p for t, p in self.samples if t == topic]


@pytest.fixture(scope="module")
def codec() -> Codec:
    return Codec()


def make_bridge(codec: Codec) -> tuple[Bridge, FakePublisher]:
    fake = FakePublisher()
    return Bridge(fake, codec, busload_windows=(0.1,)), fake


def test_decodes_every_frame_kind_into_schema_valid_payloads(codec) -> None:
    bridge, fake = make_bridge(codec)
    frames = [
        PlantPose(x_m=1.5, y_m=-2.0, counter=3),
        PlantMotion(psi_rad=0.5, u_mps=4.0, v_mps=0.1, r_radps=0.2, counter=3),
        TractionCommand(traction_n=812.5, counter=7),
        SteeringCommand(steering_rad=-0.05, counter=2),
        ControllerHeartbeat(mode="running", armed=True, trigger_mode="event", counter=1),
        PlantStatus(safe_state=True, supervision="safe", fault="heartbeat_lost",
                    rejected_frames=4, overruns=1, counter=9),
    ]
    for i, frame in enumerate(frames):
        bridge.handle(codec.encode(frame, timestamp=10.0 + 0.001 * i))
    bridge.handle(codec.encode(PlantPose(x_m=0.0, y_m=0.0, counter=4), timestamp=10.25))
    state = fake.of("state")
    assert len(state) == 1
    assert state[0]["x_m"] == pytest.approx(1.5, abs=1e-3)
    assert state[0]["u_mps"] == pytest.approx(4.0, abs=1e-2)
    assert state[0]["counter"] == 3 and state[0]["sample"] == 1
    assert fake.of("command/traction")[0]["traction_n"] == pytest.approx(812.5, abs=0.5)
    assert fake.of("command/steering")[0]["steering_rad"] == pytest.approx(-0.05, abs=1e-3)
    heartbeat = fake.of("heartbeat")[0]
    assert (heartbeat["mode"], heartbeat["armed"], heartbeat["counter_check"]) == \
        ("running", True, "first")
    status = fake.of("status")[0]
    assert status["fault"] == "heartbeat_lost" and status["rejected_frames"] == 4
    busload = fake.of("busload")  # the 10.25 s frame closed windows [10.0, 10.1) and [10.1, 10.2)
    assert [b["start_s"] for b in busload] == pytest.approx([10.0, 10.1])
    assert busload[0]["frames"] == len(frames)
    stats = bridge.stats()
    assert stats["decoded"] == stats["frames_rx"] == len(frames) + 1
    final = ("bridge/stats", {**stats, "wall_time_s": 1.0, "seq": 0})
    for topic, payload in [*fake.samples, final]:
        assert schema.errors(topic, payload) == [], (topic, payload)


def bad_frames(codec: Codec) -> list[tuple[can.Message, str]]:
    good = codec.encode(TractionCommand(traction_n=10.0, counter=1))
    flipped = bytearray(good.data)
    flipped[-1] ^= 0x01
    return [
        (can.Message(arbitration_id=good.arbitration_id, data=bytes(flipped),
                     is_extended_id=False), "crc"),
        (can.Message(arbitration_id=good.arbitration_id, data=b"\x01", is_extended_id=False),
         "dlc"),
        (can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False), "unknown_id"),
        (can.Message(arbitration_id=ID_POSE, data=bytes(8), is_extended_id=True), "extended"),
        (can.Message(arbitration_id=ID_T, is_remote_frame=True, dlc=8, is_extended_id=False),
         "remote"),
        (can.Message(arbitration_id=ID_T, data=bytes(12), is_fd=True, is_extended_id=False),
         "fd"),
        (can.Message(arbitration_id=0, is_error_frame=True, is_extended_id=False),
         "error_frame"),
    ]


def test_undecodable_frames_are_counted_published_and_never_raise(codec) -> None:
    bridge, fake = make_bridge(codec)
    cases = bad_frames(codec)
    for msg, _ in cases:
        bridge.handle(msg)
    published = fake.of("bridge/undecodable")
    assert [p["reason"] for p in published] == [reason for _, reason in cases]
    assert [p["count"] for p in published] == list(range(1, len(cases) + 1))
    assert bridge.undecodable_by_reason == {reason: 1 for _, reason in cases}
    assert bridge.decoded == 0 and bridge.frames_rx == len(cases)
    for payload in published:
        assert schema.errors("bridge/undecodable", payload) == []
    # a good frame after all that still decodes
    bridge.handle(codec.encode(TractionCommand(traction_n=5.0, counter=2)))
    assert bridge.decoded == 1


def test_a_codec_bug_is_reported_not_raised(codec) -> None:
    bridge, fake = make_bridge(codec)

    class Broken:
        def decode(self, msg):
            raise RuntimeError("boom")

        def message_class(self, arbitration_id):
            return "other"

    bridge.codec = Broken()
    bridge.handle(can.Message(arbitration_id=ID_T, data=bytes(8), is_extended_id=False))
    assert fake.of("bridge/undecodable")[0]["reason"] == "decoder"


def test_counter_anomalies_are_counted(codec) -> None:
    bridge, fake = make_bridge(codec)
    for counter in (0, 1, 1, 5, 6):
        bridge.handle(codec.encode(TractionCommand(traction_n=1.0, counter=counter)))
    checks = [p["counter_check"] for p in fake.of("command/traction")]
    assert checks == ["first", "ok", "repeated", "skipped", "ok"]
    assert bridge.counter_anomalies == {"repeated": 1, "skipped": 1}


def test_state_pairer_pairs_by_counter_and_counts_orphans(codec) -> None:
    pairer = StatePairer()
    pose = lambda c: PlantPose(x_m=float(c), y_m=0.0, counter=c)  # noqa: E731
    motion = lambda c, psi=0.0: PlantMotion(psi_rad=psi, u_mps=1.0, v_mps=0.0,  # noqa: E731
                                            r_radps=0.0, counter=c)
    assert pairer.add(pose(1), 0.0) is None
    assert pairer.add(motion(1), 0.0)["x_m"] == 1.0
    # motion first, then pose: also a pair
    assert pairer.add(motion(2), 0.0) is None
    assert pairer.add(pose(2), 0.0)["counter"] == 2
    # lost motion 3: pose 3 is orphaned when pose 4 arrives
    assert pairer.add(pose(3), 0.0) is None
    assert pairer.add(pose(4), 0.0) is None
    assert pairer.add(motion(4), 0.0)["x_m"] == 4.0
    # lost pose 5: motion 5 never pairs with pose 6
    assert pairer.add(motion(5), 0.0) is None
    assert pairer.add(pose(6), 0.0) is None
    assert pairer.add(motion(6), 0.0)["x_m"] == 6.0
    assert pairer.samples == 4 and pairer.unpaired == 2


def test_heading_is_unwrapped_across_pi() -> None:
    pairer = StatePairer()
    psi_true = [3.0 + 0.05 * k for k in range(20)]  # crosses π
    out = []
    for k, psi in enumerate(psi_true):
        pairer.add(PlantPose(x_m=0.0, y_m=0.0, counter=k % 16), 0.0)
        state = pairer.add(PlantMotion(psi_rad=wrap_angle(psi), u_mps=0.0, v_mps=0.0,
                                       r_radps=0.0, counter=k % 16), 0.0)
        out.append(state["psi_rad"])
    assert out == pytest.approx(psi_true, abs=1e-9)
    assert schema.errors("state", {**state, "wall_time_s": 0.0, "seq": 0}) == []


def test_json_safe() -> None:
    import numpy as np

    value = json_safe({"a": float("nan"), "b": [1.0, float("inf")], "c": np.float64(2.5),
                       "d": (np.int64(3),), "e": np.array([1.0, np.nan]), "f": True})
    assert value == {"a": None, "b": [1.0, None], "c": 2.5, "d": [3], "e": [1.0, None],
                     "f": True}
    with pytest.raises(TypeError):
        json_safe({"x": object()})


def test_schema_rejects_what_it_should() -> None:
    ok = {"wall_time_s": 1.0, "seq": 0, "bus_time_s": 1.0, "traction_n": 1.0, "counter": 3,
          "counter_check": "ok"}
    assert schema.errors("command/traction", ok) == []
    assert schema.errors("command/traction", {**ok, "counter": 16})
    assert schema.errors("command/traction", {k: v for k, v in ok.items() if k != "seq"})
    assert schema.errors("command/traction", {**ok, "traction_n": None})
    assert schema.errors("heartbeat", {**ok, "mode": "flying", "armed": True,
                                       "trigger_mode": "event"})
    with pytest.raises(KeyError):
        schema.validate("no/such/topic", ok)


def test_every_topic_of_the_key_space_has_a_schema() -> None:
    from hil.telemetry.keys import TOPICS

    assert set(TOPICS) == set(schema.topics())


def test_queue_full_drops_are_counted_and_submit_never_blocks() -> None:
    publisher = QueuedPublisher(KeySpace("hil", "unit"), capacity=10)  # thread not started
    results = [publisher.submit("state", {"i": i}) for i in range(25)]
    assert results == [True] * 10 + [False] * 15
    stats = publisher.stats()
    assert stats["queue_drops"] == 15 and stats["queue_depth"] == 10
    assert stats["session_open"] is False
    with pytest.raises(ValueError):
        QueuedPublisher(KeySpace(), capacity=0)


def test_replay_honours_the_duration_in_log_time(codec) -> None:
    """issue 20: ``hil bridge --replay LOG --duration 3`` replayed the whole log.
    Now only the frames within 3 s of log time of the first one, at any pace."""
    frames = [codec.encode(PlantPose(x_m=0.0, y_m=0.0, counter=k % 16), timestamp=100.0 + 0.5 * k)
              for k in range(20)]  # 100.0 .. 109.5 s
    for speed in (0.0, 1000.0):
        bridge, _ = make_bridge(codec)
        assert bridge.replay(iter(frames), speed=speed, duration_s=3.0) == 7  # 100.0 .. 103.0
        assert bridge.stats()["frames_rx"] == 7
    bridge, _ = make_bridge(codec)
    assert bridge.replay(iter(frames), speed=0.0) == 20
