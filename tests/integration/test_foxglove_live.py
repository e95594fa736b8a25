"""The live Foxglove view end to end, on loopback: a router (``hil router``), a
bench (an embedded run with the Zenoh part, its own process), the Foxglove
WebSocket server of ``hil.viewers.live`` and a WebSocket client speaking the
Foxglove protocol (``websockets``, subprotocol ``foxglove.sdk.v1``: the
protocol formerly named ``foxglove.websocket.v1``, which foxglove-sdk 0.30 no
longer accepts). The client subscribes to every advertised channel before
the bench starts and receives the live run: counts and values are compared
with the run folder the bench wrote."""
from __future__ import annotations

import asyncio
import csv
import json
import math
import struct
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import can
import pytest
from zenoh_testutil import HIL, Proc, free_port, open_client, start_router, wait_until

from hil.common.recorder import run_time_s
from hil.common.runfolder import log_time_offset_of
from hil.telemetry.config import ZenohOptions
from hil.viewers.layout import LAYOUT_NAME, topics_of
from hil.viewers.live import LiveServer
from tests.linkids import ID_D, ID_HB, ID_MOTION, ID_POSE, ID_STATUS, ID_T

websockets = pytest.importorskip("websockets")
pytest.importorskip("foxglove")

pytestmark = pytest.mark.timeout(240)

HARNESS = Path(__file__).with_name("zenoh_bench_harness.py")
LAYOUT = Path(__file__).resolve().parents[2] / "deploy" / "foxglove" / LAYOUT_NAME
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


@pytest.fixture()
def router():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = start_router(endpoint)
    yield endpoint
    proc.stop()


class Subscriptions:
    """A foxglove ServerListener that counts client subscriptions (to wait on)."""

    def __init__(self) -> None:
        self.topics: set[str] = set()
        self._lock = threading.Lock()

    def on_subscribe(self, client: Any, channel: Any) -> None:
        with self._lock:
            self.topics.add(channel.topic)

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        return None

    def count(self) -> int:
        with self._lock:
            return len(self.topics)


class FoxgloveClient:
    """The client half of the protocol: serverInfo, advertise, subscribe, binary
    message data (opcode 0x01, uint32 subscription id, uint64 log time, payload)."""

    def __init__(self, ws: Any) -> None:
        self.ws = ws
        self.channels: dict[int, dict] = {}
        self.by_topic: dict[str, dict] = {}
        self.subscription_topic: dict[int, str] = {}
        self.messages: dict[str, list[tuple[int, bytes]]] = defaultdict(list)
        self.arrivals: list[str] = []  # topic of every message, in arrival order
        self.server_info: dict | None = None
        self.next_id = 1

    async def receive(self, timeout_s: float) -> None:
        frame = await asyncio.wait_for(self.ws.recv(), timeout_s)
        if isinstance(frame, str):
            op = json.loads(frame)
            if op["op"] == "serverInfo":
                self.server_info = op
            elif op["op"] == "advertise":
                for channel in op["channels"]:
                    self.channels[channel["id"]] = channel
                    self.by_topic[channel["topic"]] = channel
            return
        assert frame[0] == 0x01, f"unexpected binary opcode {frame[0]}"
        subscription, log_time = struct.unpack_from("<IQ", frame, 1)
        topic = self.subscription_topic[subscription]
        self.messages[topic].append((log_time, frame[13:]))
        self.arrivals.append(topic)

    async def subscribe(self, topics: list[str]) -> None:
        subscriptions = []
        for topic in topics:
            subscriptions.append({"id": self.next_id, "channelId": self.by_topic[topic]["id"]})
            self.subscription_topic[self.next_id] = topic
            self.next_id += 1
        await self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))

    def payloads(self, topic: str) -> list[Any]:
        return [json.loads(data) for _, data in self.messages[topic]]


async def wait_async(predicate, timeout_s: float) -> bool:
    """wait_until inside the event loop (the WebSocket keeps being served)."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() >= deadline:
            return False
        await asyncio.sleep(0.02)
    return True


async def pump_until(client: FoxgloveClient, done, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while not done():
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return False
        try:
            await client.receive(min(remaining, 0.5))
        except TimeoutError:
            continue
    return True


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def _float_or_none(text: str) -> float | None:
    value = float(text)
    return None if math.isnan(value) else value


def _expected_counts(run_dir: Path) -> dict[str, int]:
    """Messages per topic that a run folder fixes exactly."""
    ids: dict[int, int] = defaultdict(int)
    for msg in can.LogReader(str(run_dir / "bus.log")):
        ids[msg.arbitration_id] += 1
    return {"state": ids[ID_POSE], "command/traction": ids[ID_T],
            "command/steering": ids[ID_D], "heartbeat": ids[ID_HB], "status": ids[ID_STATUS],
            "controller/internals": len(_rows(run_dir / "samples.csv")),
            "controller/trigger": sum(r["kind"] == "trigger"
                                      for r in _rows(run_dir / "triggers.csv")),
            "run/metadata": 1}


def test_a_live_run_reaches_a_foxglove_client(router, tmp_path) -> None:
    vehicle = "fox1"
    base = f"/hil/{vehicle}/"
    subscriptions = Subscriptions()
    server = LiveServer(ZenohOptions(connect=(router,)), vehicle=vehicle, port=0,
                        backlog=500_000, server_listener=subscriptions).start()
    run_dir = tmp_path / "run"
    bench: Proc | None = None

    async def session() -> FoxgloveClient:
        nonlocal bench
        async with websockets.connect(server.url, subprotocols=SUBPROTOCOLS,
                                      max_size=None, ping_interval=None) as ws:
            assert ws.subprotocol == "foxglove.sdk.v1"
            client = FoxgloveClient(ws)
            expected = {base + t for t in ("state", "command/traction", "command/steering",
                                           "heartbeat", "status", "busload",
                                           "controller/internals", "controller/trigger",
                                           "controller/reference", "events", "run/summary",
                                           "run/metadata", "bridge/stats")}
            assert await pump_until(client, lambda: expected <= set(client.by_topic), 20.0), \
                sorted(client.by_topic)
            topics = sorted(t for t in client.by_topic if t.startswith(base))
            await client.subscribe(topics)
            assert await wait_async(lambda: subscriptions.count() == len(topics), 20.0)
            # the server's Zenoh subscriber is up: the bench starts when it matches
            assert server.wait_subscribed(30.0)
            bench = Proc([sys.executable, str(HARNESS), router, vehicle, str(run_dir), "6"],
                         name="bench")

            expected_counts: dict[str, int] = {}

            def finished() -> bool:
                """The bench is gone and everything it published has come: the
                topics whose counts the run folder fixes are complete, and the
                client holds every message the server has forwarded or derived."""
                if not expected_counts:
                    if bench.process.poll() is None:
                        return False
                    expected_counts.update(_expected_counts(run_dir))
                if any(len(client.messages[base + t]) != n for t, n in expected_counts.items()):
                    return False
                summaries = client.payloads(base + "run/summary")
                if not summaries or not summaries[-1]["final"]:
                    return False
                stats = server.forwarder.stats()
                return len(client.arrivals) - len(client.messages["/viewer/stats"]) == \
                    stats["forwarded"] + stats["derived"]

            assert await pump_until(client, finished, 150.0), bench.output()
            return client

    try:
        client = asyncio.run(session())
        assert bench is not None and bench.wait(30.0) is not None
        # the bench's result line (its exit status is the harness's: see the report
        # of this branch about a rare abort of the bench process at interpreter exit)
        assert '"done": true, "fault": null' in bench.output(), bench.output()
    finally:
        if bench is not None:
            bench.kill()
        stats = server.stop()

    assert client.server_info is not None and client.server_info["name"] == "hil foxglove"
    for channel in client.by_topic.values():
        assert channel["encoding"] == "json" and channel["schemaEncoding"] == "jsonschema"
    # every panel of the shipped layout has live data (layout for bench1: same topics)
    layout_topics = {t.replace("/hil/bench1/", base) for t in
                     topics_of(json.loads(LAYOUT.read_text()))}
    assert {t: bool(client.messages.get(t)) for t in layout_topics} == \
        dict.fromkeys(layout_topics, True)

    frames = list(can.LogReader(str(run_dir / "bus.log")))
    poses = [m for m in frames if m.arbitration_id == ID_POSE]
    states = client.payloads(base + "state")
    assert len(states) == len(poses) > 500
    assert [s["sample"] for s in states] == list(range(1, len(poses) + 1))
    assert [s["seq"] for s in states] == list(range(len(poses)))  # nothing lost anywhere
    # the live bus time is the float itself on the run's clock; bus.log (candump text)
    # keeps 6 decimals, at the run's epoch offset
    offset = log_time_offset_of(run_dir)
    assert [float(f"{s['bus_time_s']:.6f}") for s in states] == \
        [run_time_s(m.timestamp, offset) for m in frames if m.arbitration_id == ID_MOTION]
    assert len(client.payloads(base + "command/traction")) == \
        sum(m.arbitration_id == ID_T for m in frames)

    triggers = [row for row in _rows(run_dir / "triggers.csv") if row["kind"] == "trigger"]
    events = client.payloads(base + "controller/trigger")
    assert [(e["t_s"], e["command"], e["value"], e["law_value"], e["inter_event_s"])
            for e in events] == \
        [(float(r["t_s"]), r["command"], float(r["value"]), _float_or_none(r["law_value"]),
          _float_or_none(r["inter_event_s"])) for r in triggers]
    samples = _rows(run_dir / "samples.csv")
    internals = client.payloads(base + "controller/internals")
    assert len(internals) == len(samples) == 600
    assert [i["distance_error_m"] for i in internals] == \
        [float(r["internal.distance_error_m"]) for r in samples]
    references = client.payloads(base + "controller/reference")
    assert [(r["t_s"], r["x_d_m"], r["y_d_m"]) for r in references] == \
        [(float(s["t_s"]), float(s["x_d_m"]), float(s["y_d_m"])) for s in samples]

    log = client.payloads(base + "events")
    trigger_lines = [e for e in log if e["name"] == "controller" and " event: " in e["message"]]
    assert len(trigger_lines) == len(triggers)
    assert [e["message"].split("mode ")[1].split(" ")[0] for e in log
            if "heartbeat: mode" in e["message"]] == ["idle", "running", "stopping"]
    for log_time, data in client.messages[base + "events"]:
        stamp = json.loads(data)["timestamp"]
        assert stamp["sec"] * 10**9 + stamp["nsec"] == log_time

    assert stats["refused"] == {}
    for topic, count in _expected_counts(run_dir).items():  # forwarded = received = run folder
        assert stats["by_topic"][topic] == count == len(client.messages[base + topic]), topic
    assert stats["derived"] >= len(log) + len(references)


@pytest.mark.parametrize("car", ["TESLA_MODEL_3", "FORD_ESCAPE_MK4"])
def test_a_live_chain_run_shows_the_truth_beside_the_estimate(router, tmp_path, car) -> None:
    """A chain run (hil run --car) with Zenoh: car/truth arrives row for row as
    truth.csv, with the estimate's error of samples.csv; car/commands row for
    row as car_commands.csv; the car buses' messages as the same decoding of
    the run's car_bus.log/adas_bus.log under the same rate bound, with the
    file's channel schemas; the 3D panel's channels are derived message for
    message; every channel of the car's layout has data live."""
    pytest.importorskip("opendbc", reason="opendbc (the 'car' extra) is not installed")
    from hil.viewers import scene
    from hil.viewers.layout import car_bus_topics, layout_name

    vehicle = "car1"
    base = f"/hil/{vehicle}/"
    subscriptions = Subscriptions()
    server = LiveServer(ZenohOptions(connect=(router,)), vehicle=vehicle, port=0,
                        backlog=500_000, server_listener=subscriptions, car=car).start()
    run_dir = tmp_path / "run"
    bench: Proc | None = None
    subscribed: set[str] = set()

    async def session() -> FoxgloveClient:
        nonlocal bench
        async with websockets.connect(server.url, subprotocols=SUBPROTOCOLS,
                                      max_size=None, ping_interval=None) as ws:
            client = FoxgloveClient(ws)
            wanted = {base + t for t in ("car/truth", "car/commands", "tf", "pose/truth",
                                         "scene", "state", *car_bus_topics(car))}
            assert await pump_until(client, lambda: wanted <= set(client.by_topic), 20.0)
            topics = sorted(t for t in client.by_topic if t.startswith(base))
            subscribed.update(topics)
            await client.subscribe(topics)
            assert await wait_async(lambda: subscriptions.count() == len(topics), 20.0)
            assert server.wait_subscribed(30.0)
            bench = Proc([sys.executable, str(HARNESS), router, vehicle, str(run_dir), "4",
                          "--car", car], name="bench")
            rows: list[dict[str, str]] = []
            command_rows: list[dict[str, str]] = []

            def finished() -> bool:
                if not rows:
                    if bench.process.poll() is None:
                        return False
                    rows.extend(_rows(run_dir / "truth.csv"))
                    command_rows.extend(_rows(run_dir / "car_commands.csv"))
                stats = server.forwarder.stats()
                # the car-bus messages no layout names get their channel with their
                # first sample: not subscribed here (a subscription at once to a new
                # channel is what foxglove-sdk 0.30 refuses now and then)
                unsubscribed = sum(n for topic, n in stats["by_topic"].items()
                                   if base + topic not in subscribed)
                return len(client.messages[base + "car/truth"]) == len(rows) and \
                    len(client.messages[base + "car/commands"]) == len(command_rows) and \
                    len(client.arrivals) - len(client.messages["/viewer/stats"]) == \
                    stats["forwarded"] + stats["derived"] - unsubscribed

            assert await pump_until(client, finished, 150.0), bench.output()

            def whole_trails() -> bool:
                """The server's timer sends the trails' last stretch (within 1 s)."""
                scenes = client.payloads(base + "scene")
                return bool(scenes) and len(scenes[-1]["entities"]) == 3 and \
                    len(scenes[-1]["entities"][-1]["lines"][0]["points"]) == \
                    len(rows) // 20
            assert await pump_until(client, whole_trails, 20.0), \
                [[len(e["lines"][0]["points"]) for e in s["entities"]]
                 for s in client.payloads(base + "scene")]
            return client

    try:
        client = asyncio.run(session())
        assert '"done": true, "fault": null' in bench.output(), bench.output()
    finally:
        if bench is not None:
            bench.kill()
        stats = server.stop()
    assert stats["refused"] == {}
    truth, samples = _rows(run_dir / "truth.csv"), _rows(run_dir / "samples.csv")
    published = client.payloads(base + "car/truth")
    assert len(published) == len(truth) == len(samples) == 400
    for row, sample, payload in zip(truth, samples, published):
        assert [payload[k] for k in ("t_s", "x_m", "y_m", "psi_rad", "u_mps", "r_radps")] == \
            [float(row[k]) for k in ("t_s", "x_m", "y_m", "psi_rad", "u_mps", "r_radps")]
        assert payload["car_engaged"] is (row["car_engaged"] == "1")
        assert payload["estimate_error"]["x_m"] == float(sample["x_m"]) - float(row["x_m"])
    # the 3D panel: one pose per truth row and per state, at the forwarding time
    poses = client.messages[base + "pose/truth"]
    assert len(poses) == len(truth)
    for (log_time, data), row in zip(poses, truth):
        assert json.loads(data) == scene.pose_in_frame(log_time, float(row["x_m"]),
                                                       float(row["y_m"]),
                                                       float(row["psi_rad"]))
    states = client.payloads(base + "state")
    assert len(client.messages[base + "tf"]) == len(client.messages[base + "pose/estimate"]) \
        == len(states) > 300
    last = json.loads(client.messages[base + "scene"][-1][1])
    trails = {e["id"]: e["lines"][0]["points"] for e in last["entities"]}
    assert set(trails) == {"path/reference", "path/estimate", "path/truth"}
    # one point per 0.2 s of the samples' time, the first at t = 0: 400 rows -> 20
    assert [(p["x"], p["y"]) for p in trails["path/truth"]] == \
        [(float(r["x_m"]), float(r["y_m"])) for r in truth[::20]]
    done = json.loads(next(line for line in bench.output().splitlines()
                           if line.startswith('{"done"')))
    _check_car_side_live(client, base, run_dir, car, stats["by_topic"],
                         done["log_time_offset_s"])
    layout = json.loads((LAYOUT.parent / layout_name("bench1", car)).read_text())
    live = {t.replace("/hil/bench1/", base) for t in topics_of(layout)}
    assert any("car_bus/" in t for t in live) and base + "car/commands" in live
    assert {t: bool(client.messages.get(t)) for t in live} == dict.fromkeys(live, True)


def _check_car_side_live(client: FoxgloveClient, base: str, run_dir: Path, car: str,
                         forwarded: dict[str, int], log_time_offset_s: float | None) -> None:
    """car/commands equal car_commands.csv row for row (t_s as the file export
    places it); car_bus/<Message>, adas_bus/<Message> are the BusSampler's
    replay of the run's car logs (the live view's rate bound, 20 Hz a message;
    on the run's clock: the log's epoch offset taken off): every message
    forwarded as many times, those the layout names (advertised at start,
    subscribed) value for value, bus_time_s to the log's microsecond, with the
    file export's schema (dbc.<dbc>.<Message>) plus the envelope."""
    from hil.common.runfolder import CAR_COMMAND_COLUMNS, load_car_commands
    from hil.vehicle.cars import get_profile
    from hil.viewers.dbcdecode import DEFAULT_LIVE_RATE_HZ, BusSampler, resolve_dbc
    from hil.viewers.layout import car_bus_topics
    from hil.viewers.schemas import CAR_COMMAND_FLAGS

    envelope = ("wall_time_s", "seq")
    data = load_car_commands(run_dir)
    published = client.payloads(base + "car/commands")
    assert len(published) == data["t_s"].size > 300
    for k, payload in enumerate(published):
        assert payload["seq"] == k
        assert set(payload) == {"t_s", *CAR_COMMAND_COLUMNS, *envelope}
        for name in ("t_s", *CAR_COMMAND_COLUMNS):
            expected = float(data[name][k])
            assert payload[name] == (bool(expected) if name in CAR_COMMAND_FLAGS
                                     else expected), (k, name)
    from hil.common.recorder import run_time_s

    table = resolve_dbc(get_profile(car).dbc)
    # the logs carry epoch times (run.json's log_time_offset_s + t); live, a frame's
    # bus_time_s is the run's own time, as the bridge's topics'
    offset = log_time_offset_s
    expected: dict[str, list[dict]] = defaultdict(list)
    for group in ("car_bus", "adas_bus"):
        log = run_dir / f"{group}.log"
        if not log.is_file():
            continue
        sampler = BusSampler(table, group, DEFAULT_LIVE_RATE_HZ)
        for msg in can.LogReader(str(log)):
            msg.timestamp = run_time_s(msg.timestamp, offset)
            found = sampler.sample(msg)
            if found is not None:
                expected[found[0]].append(found[1])
    assert {t: n for t, n in forwarded.items() if t.startswith(("car_bus/", "adas_bus/"))} \
        == {t: len(rows) for t, rows in expected.items()}
    assert set(car_bus_topics(car)) <= set(expected)
    for topic in car_bus_topics(car):
        rows = expected[topic]
        got = client.payloads(base + topic)
        assert len(got) == len(rows), topic
        for payload, row in zip(got, rows):
            assert abs(payload.pop("bus_time_s") - row.pop("bus_time_s")) <= 5e-7
            assert [payload.pop(k) for k in envelope] and payload == row, topic
        schema = json.loads(client.by_topic[base + topic]["schema"])
        file_schema = table.schema(topic.split("/", 1)[1])
        assert client.by_topic[base + topic]["schemaName"] == file_schema["title"]
        assert {k: v for k, v in schema["properties"].items() if k not in envelope} == \
            file_schema["properties"]


def test_a_client_of_the_old_subprotocol_is_refused_and_the_log_says_why(router,
                                                                         caplog) -> None:
    """foxglove-sdk answers a client that offers only foxglove.websocket.v1 with
    HTTP 400 and logs only "handshake failed"; the server's WARNING says why."""
    import logging

    server = LiveServer(ZenohOptions(connect=(router,)), vehicle="old", port=0).start()

    async def old_client() -> int:
        try:
            async with websockets.connect(server.url, subprotocols=["foxglove.websocket.v1"]):
                return 101
        except websockets.exceptions.InvalidStatus as exc:
            return exc.response.status_code

    try:
        with caplog.at_level(logging.WARNING, logger="hil.viewers.live"):
            assert asyncio.run(old_client()) == 400
            assert wait_until(lambda: any("refused in the WebSocket handshake" in r.getMessage()
                                          for r in caplog.records), 10.0)
    finally:
        stats = server.stop()
    (line,) = [r.getMessage() for r in caplog.records if r.name == "hil.viewers.live"]
    assert line.startswith("Foxglove client 127.0.0.1:")
    assert "speaks subprotocol foxglove.sdk.v1 only" in line
    assert "offers only foxglove.websocket.v1" in line
    assert stats["handshakes_refused"] == 1


def test_hostile_samples_are_counted_and_the_server_keeps_serving(router) -> None:
    """Garbage on the key space is refused per reason, valid samples around it
    get through byte for byte, the server keeps serving.

    Every sample is put with congestion control BLOCK: the counts below are
    exact, and with zenoh's default for a put (DROP: a message waits at most
    1 ms for a free batch, 50 ms for a fragment) the 100 kB sample (two
    fragments fill the two batches of the data queue) and the valid one after
    it were dropped at the publisher about once in six runs with the other
    core busy (a second subscriber missed the same two)."""
    import zenoh

    subscriptions = Subscriptions()
    server = LiveServer(ZenohOptions(connect=(router,)), vehicle="evil", port=0,
                        server_listener=subscriptions).start()
    session = open_client(router)

    class Lossless:
        def put(self, key: str, data: bytes) -> None:
            session.put(key, data, congestion_control=zenoh.CongestionControl.BLOCK)

        def close(self) -> None:
            session.close()

    publisher = Lossless()
    key = "hil/evil/state"
    state = {"wall_time_s": 1.0, "seq": 0, "bus_time_s": 0.5, "counter": 1, "x_m": 1.0,
             "y_m": 2.0, "psi_rad": 0.1, "psi_wrapped_rad": 0.1, "u_mps": 1.0, "v_mps": 0.0,
             "r_radps": 0.0, "sample": 1}
    garbage = [(key, b"\x00\x01 not json", "not_json"),
               (key, json.dumps({**state, "x_m": "one"}).encode(), "schema"),
               (key, json.dumps(state).replace('"x_m": 1.0', '"x_m": NaN').encode(),
                "bad_number"),
               (key, b"1e999", "bad_number"),
               (key, b"[]", "not_object"),
               ("hil/evil/made/up", json.dumps(state).encode(), "unknown_topic"),
               ("hil/evil/status", b"{" * 100_000, "not_json")]
    # the car side's topics (car_bus/<Message>: any message name, no car known here)
    car_message = {"wall_time_s": 1.0, "seq": 0, "bus_time_s": 0.5, "DI_vehicleSpeed": 3.5}
    garbage += [("hil/evil/car_bus/DI_speed", json.dumps({**car_message, "DI_vehicleSpeed":
                                                          "fast"}).encode(), "schema"),
                ("hil/evil/car_bus/DI_speed", json.dumps({**car_message, "bad key": 1}).encode(),
                 "schema"),
                ("hil/evil/car_bus/DI_speed/deeper", json.dumps(car_message).encode(),
                 "unknown_topic"),
                ("hil/evil/adas_bus/SCCM", b"[]", "not_object"),
                ("hil/evil/car/commands", json.dumps({"wall_time_s": 1.0, "seq": 0,
                                                      "t_s": 1.0}).encode(), "schema")]
    second = {**state, "seq": 10_000, "sample": 2, "x_m": 1.25}
    valid: list[int] = []  # the valid samples put (their seq; -1: second)
    try:
        assert server.wait_subscribed(30.0)
        assert _wait_matching(session, key, 20.0)

        async def foxglove_session() -> FoxgloveClient:
            async with websockets.connect(server.url, subprotocols=SUBPROTOCOLS,
                                          max_size=None, ping_interval=None) as ws:
                client = FoxgloveClient(ws)
                assert await pump_until(client, lambda: "/hil/evil/state" in client.by_topic,
                                        20.0)
                await client.subscribe(["/hil/evil/state"])
                assert await wait_async(lambda: subscriptions.count() == 1, 20.0)
                # foxglove-sdk calls on_subscribe before the client's sink is attached
                # (foxglove-sdk PR #533): valid samples until one arrives = attached
                deadline = time.monotonic() + 20.0
                while not client.messages["/hil/evil/state"] and time.monotonic() < deadline:
                    publisher.put(key, json.dumps({**state, "seq": len(valid)}).encode())
                    valid.append(len(valid))
                    await pump_until(client, lambda: bool(client.messages["/hil/evil/state"]),
                                     0.05)
                assert client.messages["/hil/evil/state"]
                for k, data, _ in garbage:
                    publisher.put(k, data)
                publisher.put(key, json.dumps(second).encode())
                valid.append(-1)
                assert await pump_until(
                    client, lambda: client.messages["/hil/evil/state"][-1][1]
                    == json.dumps(second).encode(), 60.0), \
                    (server.forwarder.stats(), len(valid), client.messages["/hil/evil/state"][-3:])
                received = client.payloads("/hil/evil/state")
                assert received[:-1] == [{**state, "seq": k} for k in valid[-len(received):-1]]
                assert await wait_async(lambda: sum(server.forwarder.stats()["refused"]
                                                    .values()) == len(garbage), 20.0)
                return client

        asyncio.run(foxglove_session())
    finally:
        publisher.close()
        stats = server.stop()
    expected: dict[str, int] = {}
    for _, _, reason in garbage:
        expected[reason] = expected.get(reason, 0) + 1
    assert stats["refused"] == expected
    assert stats["forwarded"] == len(valid)


def test_every_vehicle_mode_advertises_a_new_bench_with_its_first_sample(router) -> None:
    server = LiveServer(ZenohOptions(connect=(router,)), port=0).start()
    publisher = open_client(router)
    state = {"wall_time_s": 1.0, "seq": 0, "bus_time_s": 0.5, "counter": 1, "x_m": 1.0,
             "y_m": 2.0, "psi_rad": 0.1, "psi_wrapped_rad": 0.1, "u_mps": 1.0, "v_mps": 0.0,
             "r_radps": 0.0, "sample": 1}
    try:
        assert server.wait_subscribed(30.0)
        assert _wait_matching(publisher, "hil/lazy/state", 20.0)

        async def session() -> FoxgloveClient:
            async with websockets.connect(server.url, subprotocols=SUBPROTOCOLS,
                                          ping_interval=None) as ws:
                client = FoxgloveClient(ws)
                assert await pump_until(client, lambda: "/viewer/stats" in client.by_topic, 20)
                assert not any(t.startswith("/hil/") for t in client.by_topic)
                publisher.put("hil/lazy/state", json.dumps(state).encode())
                assert await pump_until(client, lambda: "/hil/lazy/state" in client.by_topic,
                                        20.0)
                return client

        client = asyncio.run(session())
    finally:
        publisher.close()
        stats = server.stop()
    assert client.by_topic["/hil/lazy/state"]["schemaName"] == "hil.state"
    assert stats["forwarded"] == 1 and stats["refused"] == {}


def _wait_matching(session: Any, key: str, timeout_s: float) -> bool:
    """Wait until the server's subscriber has reached the router (a publisher of
    ours on ``key`` matches it)."""
    import zenoh

    probe = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    try:
        return wait_until(lambda: bool(probe.matching_status.matching), timeout_s)
    finally:
        probe.undeclare()


def test_hil_foxglove_cli_serves_and_refuses_wildcards(router) -> None:
    proc = Proc([*HIL, "foxglove", "--port", "0", "--connect", router, "--duration", "30"],
                name="foxglove")
    try:
        assert proc.wait_line("serving ws://127.0.0.1:", 30.0), proc.output()
        line = next(text for text in proc.lines if "serving ws://" in text)
        url = line.split("serving ")[1].split(" ")[0]

        async def hello() -> dict:
            async with websockets.connect(url, subprotocols=SUBPROTOCOLS) as ws:
                return json.loads(await asyncio.wait_for(ws.recv(), 10.0))

        info = asyncio.run(hello())
        assert info["op"] == "serverInfo"
    finally:
        assert proc.stop() == 0, proc.output()
    assert json.loads(proc.lines[-1])["refused"] == {}
    for argv, text in ((["--host", "0.0.0.0"], "every network interface"),
                       (["--listen", "tcp/0.0.0.0:7448"], "binds every network interface"),
                       (["--port", "99999"], "--port: must be in [0, 65535], got 99999"),
                       (["--car", "NO_SUCH_CAR"], "argument --car: invalid choice: "
                                                  "'NO_SUCH_CAR'")):
        bad = Proc([*HIL, "foxglove", "--connect", router, *argv], name="bad")
        assert bad.wait(60.0) == 2, bad.output()
        assert len(bad.lines) == 1 and text in bad.lines[0], bad.output()
