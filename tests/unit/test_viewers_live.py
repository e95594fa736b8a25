"""The live Foxglove view's pure parts: every Zenoh sample validated before it is
forwarded (hostile payloads counted per reason, never raising), the derived
channels (events, the controller's reference), listen-address rules."""
from __future__ import annotations

import json

import pytest

from controller_app.law.reference import round_reference
from hil.telemetry import schema
from hil.viewers.live import (
    MAX_PAYLOAD_BYTES,
    LiveForwarder,
    Refused,
    SampleValidator,
    check_host,
    parse_json,
)

pytest.importorskip("jsonschema")


def state(seq: int = 0, **changes) -> dict:
    payload = {"wall_time_s": 1797132670.5, "seq": seq, "bus_time_s": 0.01 * seq,
               "counter": seq % 16, "x_m": 1.5, "y_m": -2.25, "psi_rad": 0.5,
               "psi_wrapped_rad": 0.5, "u_mps": 3.0, "v_mps": 0.0, "r_radps": 0.1,
               "sample": seq + 1}
    payload.update(changes)
    return payload


def raw(payload: object) -> bytes:
    return json.dumps(payload).encode()


class FakeChannels:
    def __init__(self, fail: bool = False) -> None:
        self.logged: list[tuple[str, str, bytes, int]] = []
        self.fail = fail

    def log(self, name: str, topic: str, data: bytes, log_time_ns: int) -> None:
        if self.fail and topic == "state":
            raise RuntimeError("sink gone")
        self.logged.append((name, topic, data, log_time_ns))

    def of(self, name: str) -> list[dict]:
        return [json.loads(d) for n, _, d, _ in self.logged if n == name]


def test_a_valid_sample_passes_and_the_fixture_is_schema_valid() -> None:
    assert schema.errors("state", state()) == []
    vehicle, topic, payload = SampleValidator().check("hil/bench1/state", raw(state()))
    assert (vehicle, topic, payload) == ("bench1", "state", state())


HOSTILE = [
    ("hil/bench1/state", b"not json at all", "not_json"),
    ("hil/bench1/state", b"\xff\xfe{}", "not_json"),
    ("hil/bench1/state", b"", "not_json"),
    ("hil/bench1/state", b"[" * 200_000, "not_json"),
    ("hil/bench1/state", raw(state()).replace(b'"x_m": 1.5', b'"x_m": NaN'), "bad_number"),
    ("hil/bench1/state", raw(state()).replace(b'"x_m": 1.5', b'"x_m": Infinity'), "bad_number"),
    ("hil/bench1/state", raw(state()).replace(b'"x_m": 1.5', b'"x_m": -Infinity'), "bad_number"),
    ("hil/bench1/state", raw(state()).replace(b'"x_m": 1.5', b'"x_m": 1e999'), "bad_number"),
    ("hil/bench1/state", raw(state()).replace(b'"x_m": 1.5', b'"x_m": 1' + b"0" * 400 + b".5"),
     "bad_number"),
    ("hil/bench1/run/metadata", raw({"wall_time_s": 1.0, "seq": 0, "scenario": "round",
                                     "controller": "et-acc", "trigger_mode": "event",
                                     "parameters": {"deep": [1, 2, 3]}}).replace(b"3]", b"1e999]"),
     "bad_number"),  # inside an object the schema leaves open
    ("hil/bench1/state", raw(state()).replace(b'"seq": 0', b'"seq": ' + b"9" * 5000),
     "not_json"),  # Python's limit on integer digits
    ("hil/bench1/state", b"[1, 2, 3]", "not_object"),
    ("hil/bench1/state", b'"a string"', "not_object"),
    ("hil/bench1/state", raw(state(x_m="abc")), "schema"),
    ("hil/bench1/state", raw({k: v for k, v in state().items() if k != "seq"}), "schema"),
    ("hil/bench1/state", raw(state(counter=99)), "schema"),
    ("hil/bench1/heartbeat", raw(state()), "schema"),
    ("hil/bench1/controller/internals", raw({"wall_time_s": 1.0, "seq": 0, "t_s": 0.1,
                                             "x": {"nested": 1}}), "schema"),
    ("hil/bench1/no/such/topic", raw(state()), "unknown_topic"),
    ("other/bench1/state", raw(state()), "key"),
    ("hil/state", raw(state()), "key"),
    ("hil/bench 1/state", raw(state()), "key"),
    ("hil/bench1/state", b" " * (MAX_PAYLOAD_BYTES + 1), "too_large"),
]


@pytest.mark.parametrize("key,data,reason", HOSTILE,
                         ids=[f"{i}-{r}" for i, (_, _, r) in enumerate(HOSTILE)])
def test_hostile_samples_are_refused_with_their_reason(key, data, reason) -> None:
    with pytest.raises(Refused) as caught:
        SampleValidator().check(key, data)
    assert caught.value.reason == reason


def test_the_vehicle_filter_refuses_other_benches() -> None:
    validator = SampleValidator(vehicle="bench1")
    assert validator.check("hil/bench1/state", raw(state()))[0] == "bench1"
    with pytest.raises(Refused, match="key"):
        validator.check("hil/bench2/state", raw(state()))


def test_parse_json_keeps_ordinary_numbers_exact() -> None:
    assert parse_json(b'{"a": 0.1, "b": -7, "c": 1797132670.9600003, "d": 1e-300}') == \
        {"a": 0.1, "b": -7, "c": 1797132670.9600003, "d": 1e-300}


def test_forwarder_forwards_bytes_counts_refusals_and_never_raises() -> None:
    channels = FakeChannels()
    forwarder = LiveForwarder(channels, SampleValidator())
    good = [raw(state(seq=k)) for k in range(3)]
    assert forwarder.handle("hil/bench1/state", good[0], 5)
    for key, data, _ in HOSTILE:
        assert forwarder.handle(key, data, 6) is False
    for data in good[1:]:
        assert forwarder.handle("hil/bench1/state", data, 7)
    forwarded = [d for n, _, d, _ in channels.logged if n == "/hil/bench1/state"]
    assert forwarded == good  # byte for byte, in order
    expected: dict[str, int] = {}
    for _, _, reason in HOSTILE:
        expected[reason] = expected.get(reason, 0) + 1
    stats = forwarder.stats()
    assert stats["refused"] == expected and stats["forwarded"] == 3
    assert stats["by_topic"] == {"state": 3}

    broken = LiveForwarder(FakeChannels(fail=True), SampleValidator())
    assert broken.handle("hil/bench1/state", good[0], 1) is False  # the sink raised
    assert broken.stats()["refused"] == {"internal": 1}


def test_events_and_reference_are_derived_like_the_export() -> None:
    channels = FakeChannels()
    forwarder = LiveForwarder(channels, SampleValidator())
    envelope = {"wall_time_s": 1797132670.5, "seq": 0}
    assert forwarder.handle("hil/b/run/metadata", raw({**envelope, "scenario": "round",
                                                       "controller": "et-acc",
                                                       "trigger_mode": "event",
                                                       "parameters": {}}), 10)
    times = [0.0, 0.01, 12.34]
    for k, t in enumerate(times):
        assert forwarder.handle("hil/b/controller/internals",
                                raw({**envelope, "seq": k, "t_s": t, "distance_error_m": 0.5}),
                                11 + k)
    references = channels.of("/hil/b/controller/reference")
    assert [r["t_s"] for r in references] == times
    for r, t in zip(references, times):
        ref = round_reference(t)
        assert (r["x_d_m"], r["y_d_m"], r["vx_d_mps"], r["vy_d_mps"], r["ax_d_mps2"],
                r["ay_d_mps2"]) == tuple(ref)
    assert forwarder.handle("hil/b/controller/trigger", raw(
        {**envelope, "t_s": 0.5, "command": "traction", "value": 812.5, "law_value": 815.25,
         "inter_event_s": 0.125, "counter": 3, "kind": "trigger"}), 99)
    (event,) = channels.of("/hil/b/events")
    assert event["level"] == 2 and event["name"] == "controller"
    assert "traction event: T = 812.5 N (law 815.2 N), 0.125 s after the previous" \
        in event["message"]
    assert event["timestamp"] == {"sec": 0, "nsec": 99}


def test_a_csv_scenario_named_by_a_remote_sample_is_never_opened(tmp_path) -> None:
    path = tmp_path / "path.csv"
    path.write_text("t,x,y\n0,0,0\n1,1,1\n")
    channels = FakeChannels()
    forwarder = LiveForwarder(channels, SampleValidator())
    envelope = {"wall_time_s": 1.0, "seq": 0}
    assert forwarder.handle("hil/b/run/metadata", raw({**envelope, "scenario": str(path),
                                                       "controller": "et-acc",
                                                       "trigger_mode": "event",
                                                       "parameters": {}}), 1)
    assert forwarder.handle("hil/b/controller/internals", raw({**envelope, "t_s": 0.5}), 2)
    assert channels.of("/hil/b/controller/reference") == []
    assert forwarder.stats()["reference_unavailable"] == {"b": str(path)}


@pytest.mark.parametrize("host", ["0.0.0.0", "::", "[::]", "", "*", "0:0:0:0:0:0:0:0"])
def test_wildcard_listen_addresses_need_the_flag(host) -> None:
    with pytest.raises(ValueError, match="every network interface"):
        check_host(host, allow_wildcard=False)
    check_host(host, allow_wildcard=True)


@pytest.mark.parametrize("host", ["127.0.0.1", "::1", "localhost", "192.168.7.2"])
def test_named_addresses_are_allowed(host) -> None:
    check_host(host, allow_wildcard=False)


def test_server_refuses_bad_options_before_listening() -> None:
    from hil.telemetry.config import ZenohConfigError, ZenohOptions
    from hil.viewers.live import LiveServer

    with pytest.raises(ValueError, match="every network interface"):
        LiveServer(host="0.0.0.0")
    with pytest.raises(ZenohConfigError, match="binds every network interface"):
        LiveServer(ZenohOptions(listen=("tcp/0.0.0.0:7448",)))
    with pytest.raises(ValueError, match="vehicle id"):
        LiveServer(vehicle="a/b")
    with pytest.raises(ValueError, match="port"):
        LiveServer(port=70000)


def _frame(codec, name: str, **given):
    """A frame of the DBC message ``name``: ``given`` fields, the rest a valid value
    of their kind (the first enumeration value, 0, False)."""
    values = {}
    for field, signal, kind in codec.spec(name).fields:
        if field in given:
            values[field] = given[field]
        elif kind == "choice":
            values[field] = signal.choices[min(signal.choices)]
        else:
            values[field] = {"bool": False, "count": 0}.get(kind, 0.0)
    return getattr(codec.frames, name)(**values, counter=given.get("counter", 0))


def _corpus() -> dict[str, dict]:
    """One valid payload of most telemetry topics, made by the project's own
    payload code, with the publisher's envelope."""
    import can

    from hil.busload.meter import BusLoadMeter
    from hil.common.codec import Codec, SteeringCommand, TractionCommand
    from hil.telemetry.payloads import (
        command_payload,
        heartbeat_payload,
        status_payload,
        undecodable_payload,
    )
    from hil.telemetry.sink import RunSummary

    codec = Codec()
    envelope = {"wall_time_s": 1797132670.5, "seq": 3}
    meter = BusLoadMeter(500_000, windows=(0.1,), classify=codec.message_class)
    windows = []
    for k in range(30):
        windows += meter.add(0.01 * k, codec.encode(TractionCommand(traction_n=10.0 * k)))
    summary = RunSummary()
    summary.add_internals({"t_s": 0.0, "distance_error_m": 0.5, "heading_error_rad": 0.1})
    summary.add_internals({"t_s": 0.01, "distance_error_m": 0.4, "heading_error_rad": 0.05})
    summary.add_trigger({"command": "traction", "inter_event_s": None})
    payloads = {
        "state": state(),
        "command/traction": command_payload(TractionCommand(traction_n=812.5, counter=3),
                                            0.25, "ok")[1],
        "command/steering": command_payload(SteeringCommand(steering_rad=-0.125, counter=4),
                                            0.25, "skipped")[1],
        "heartbeat": heartbeat_payload(_frame(codec, "ControllerHeartbeat", mode="running",
                                              armed=True, trigger_mode="event", counter=5),
                                       0.3, "first"),
        "status": status_payload(_frame(codec, "PlantStatus", safe_state=False, fault="none",
                                        rejected_frames=2, counter=6), 0.3, "ok"),
        "busload": windows[0],
        "bridge/undecodable": undecodable_payload(
            can.Message(arbitration_id=0x555, data=b"\x01\x02", is_extended_id=False),
            "unknown_id", "0x555 is not in the CAN matrix", 1),
        "controller/internals": {"t_s": 0.5, "distance_error_m": 0.25, "sigma": None,
                                 "flag": True},
        "controller/trigger": {"t_s": 0.5, "command": "steering", "value": 0.01,
                               "law_value": None, "inter_event_s": 0.02, "counter": 1,
                               "kind": "trigger"},
        "controller/fault": {"t_s": 1.5, "reason": "stale_state"},
        "run/metadata": {"scenario": "round", "controller": "et-acc", "trigger_mode": "event",
                         "parameters": {"k": 1.5}},
        "run/summary": summary.as_dict(),
    }
    from telemetry_samples import FAMILY_VALID, VALID

    for topic in ("car/commands", *FAMILY_VALID):  # the car side's (hil run --car --zenoh)
        payloads[topic] = {k: v for k, v in {**VALID, **FAMILY_VALID}[topic].items()
                           if k not in envelope}
    return {topic: {**envelope, **payload} for topic, payload in payloads.items()}


def test_the_fast_validator_agrees_with_the_reference_one() -> None:
    """jsonschema-rs (the live view's) and the jsonschema package (the project's
    reference, hil.telemetry.schema) give the same verdict on every topic's
    valid payload and on every one-field mutation of it."""
    pytest.importorskip("jsonschema_rs")
    from hil.viewers.live import fast_schema_errors

    cases = 0
    for topic, payload in _corpus().items():
        assert schema.errors(topic, payload) == [] and fast_schema_errors(topic, payload) == []
        for key in payload:
            for value in ("x", None, True, -1, 1e300, [], 16, "traction"):
                for mutated in ({**payload, key: value},
                                {k: v for k, v in payload.items() if k != key}):
                    reference = bool(schema.errors(topic, mutated))
                    assert bool(fast_schema_errors(topic, mutated)) == reference, \
                        (topic, key, value, mutated)
                    cases += 1
    assert cases > 1500


def _host_of(endpoint: str) -> str | None:
    """The host of one of the Zenoh check's IP endpoints, as --host takes it."""
    from hil.telemetry.config import parse_endpoint

    parsed = parse_endpoint(endpoint)
    return parsed.host if parsed.protocol != "vsock" else None


def test_one_listen_check_refuses_every_wildcard_spelling_for_foxglove_too() -> None:
    """issue 20: ``hil foxglove --host 0`` (also 00.0.0.0, 0.0, 0x0,
    ::ffff:0.0.0.0) bound every interface; the Zenoh check refused 42 spellings.
    Both now use hil.common.listen: every host the Zenoh check refuses as a
    wildcard, the Foxglove server refuses as well."""
    from test_telemetry_config import WILDCARDS

    hosts = {"0", "00.0.0.0", "0.0", "0x0", "::ffff:0.0.0.0", "[::ffff:0.0.0.0]", "000",
             "0x00000000", "0.0.0", "::0", "[::]", "::ffff:0:0", "::%lo"}
    hosts |= {h for h in map(_host_of, WILDCARDS) if h is not None}
    assert len(hosts) >= 15
    for host in sorted(hosts):
        with pytest.raises(ValueError, match="every network interface"):
            check_host(host, allow_wildcard=False)
        check_host(host, allow_wildcard=True)


@pytest.mark.parametrize("host, message", [
    ("bench.example", "names a host"), ("0.0.0.0.nip.io", "names a host"),
    ("224.0.0.224", "multicast"), ("255.255.255.255", "broadcast"),
    ("256.1.1.1", "not an IPv4 address")])
def test_names_multicast_and_junk_are_refused_as_foxglove_hosts(host, message) -> None:
    with pytest.raises(ValueError, match=message):
        check_host(host, allow_wildcard=False)


class ClosingChannels(FakeChannels):
    """FakeChannels whose channels can be closed, like ChannelSet's."""

    def __init__(self) -> None:
        super().__init__()
        self.open: set[str] = set()
        self.closed: list[str] = []

    def log(self, name: str, topic: str, data: bytes, log_time_ns: int) -> None:
        self.open.add(name)
        super().log(name, topic, data, log_time_ns)

    def close_under(self, prefix: str) -> int:
        names = [n for n in self.open if n.startswith(prefix)]
        self.open -= set(names)
        self.closed += names
        return len(names)


def test_all_vehicles_is_bounded_and_fakes_never_crowd_out_a_live_or_named_one() -> None:
    """issue 20: ``hil foxglove --all-vehicles`` grew 155 -> 414 MB for 20,000
    fake vehicle ids. At most MAX_VEHICLES vehicles are served; a new one takes
    the place of the least recently heard (its channels closed); a bench heard
    steadily, or pinned, stays."""
    from hil.viewers.live import MAX_VEHICLES

    channels = ClosingChannels()
    forwarder = LiveForwarder(channels, SampleValidator(), pinned=("named",))
    assert forwarder.handle("hil/named/state", raw(state()), 0)
    t = 1
    for k in range(20_000):
        assert forwarder.handle(f"hil/fake{k}/state", raw(state()), t)
        t += 1
        if k % 50 == 0:
            assert forwarder.handle("hil/bench1/state", raw(state()), t)
            t += 1
    stats = forwarder.stats()
    assert stats["vehicles"] == MAX_VEHICLES
    assert stats["evicted_vehicles"] == 20_000 + 2 - MAX_VEHICLES
    vehicles = {name.split("/")[2] for name in channels.open}
    assert len(vehicles) == MAX_VEHICLES and {"named", "bench1"} <= vehicles
    assert "/hil/fake0/state" in channels.closed


class SchemaChannels(FakeChannels):
    """FakeChannels that also record the schema each channel was made with."""

    def __init__(self) -> None:
        super().__init__()
        self.schemas: dict[str, dict] = {}

    def channel(self, name: str, topic: str, schema: dict | None = None) -> None:
        self.schemas.setdefault(name, schema)


def test_car_bus_samples_are_checked_against_the_cars_dbc() -> None:
    """A car-bus sample (car_bus/<Message>) of a vehicle whose car is known (--car,
    or its run/metadata): the message must be one of the car's DBC, every field a
    signal of it, every value a number; its channel gets the file's schema."""
    pytest.importorskip("opendbc", reason="opendbc (the 'car' extra) is not installed")
    from telemetry_samples import sample

    from hil.viewers.live import car_dbc

    channels = SchemaChannels()
    forwarder = LiveForwarder(channels, SampleValidator(), car="TESLA_MODEL_3")
    good = sample("car_bus/DI_speed")
    assert forwarder.handle("hil/bench1/car_bus/DI_speed", raw(good), 1)
    assert forwarder.handle("hil/bench1/adas_bus/SCCM_steeringAngleSensor",
                            raw(sample("adas_bus/SCCM_steeringAngleSensor")), 2)
    cases = [("car_bus/NoSuchMessage", good, "unknown_topic"),
             ("car_bus/DI_speed/extra", good, "unknown_topic"),
             ("can_bus/DI_speed", good, "unknown_topic"),
             ("car_bus/DI_speed", {**good, "DI_notASignal": 1.0}, "schema"),
             ("car_bus/DI_speed", {**good, "DI_vehicleSpeed": "fast"}, "schema"),
             ("car_bus/DI_speed", {**good, "DI_vehicleSpeed": None}, "schema"),
             ("car_bus/DI_speed", {k: v for k, v in good.items() if k != "bus_time_s"},
              "schema"),
             ("car_bus/DI_speed", {**good, "bad key": 1.0}, "schema")]
    for topic, payload, _ in cases:
        assert not forwarder.handle(f"hil/bench1/{topic}", raw(payload), 3), topic
    refused: dict[str, int] = {}
    for _, _, reason in cases:
        refused[reason] = refused.get(reason, 0) + 1
    assert forwarder.stats()["refused"] == refused
    assert [n for n, *_ in channels.logged] == ["/hil/bench1/car_bus/DI_speed",
                                                "/hil/bench1/adas_bus/SCCM_steeringAngleSensor"]
    schema_of = channels.schemas["/hil/bench1/car_bus/DI_speed"]
    file_schema = car_dbc("TESLA_MODEL_3").schema("DI_speed")
    assert schema_of["title"] == file_schema["title"] == "dbc.tesla_model3_party.DI_speed"
    assert {k: v for k, v in schema_of["properties"].items()
            if k not in ("wall_time_s", "seq")} == file_schema["properties"]


def test_the_car_of_a_vehicle_comes_from_its_run_metadata_and_names_no_path() -> None:
    pytest.importorskip("opendbc", reason="opendbc (the 'car' extra) is not installed")
    from telemetry_samples import sample

    forwarder = LiveForwarder(FakeChannels(), SampleValidator())
    meta = sample("run/metadata")
    assert forwarder.handle("hil/a/run/metadata", raw({**meta, "car": "TESLA_MODEL_3"}), 1)
    assert forwarder.handle("hil/b/run/metadata", raw({**meta, "car": "../../etc/passwd"}), 1)
    unknown = {**sample("car_bus/DI_speed"), "DI_notASignal": 1.0}
    assert not forwarder.handle("hil/a/car_bus/DI_speed", raw(unknown), 2)  # Tesla's DBC
    assert forwarder.handle("hil/b/car_bus/DI_speed", raw(unknown), 2)  # no DBC: bounded
    assert forwarder.dbc_of("a").label == "tesla_model3_party" and forwarder.dbc_of("b") is None


def test_car_bus_topics_of_an_unknown_car_are_bounded_per_vehicle() -> None:
    """Without the car's DBC any message name passes the schema, so the number of
    car-bus channels a vehicle can make is bounded (a client cannot make channels
    without end); a topic already served keeps being forwarded."""
    from telemetry_samples import raw as sample_raw

    from hil.viewers.live import MAX_BUS_TOPICS

    forwarder = LiveForwarder(FakeChannels(), SampleValidator())
    data = sample_raw("car_bus/DI_speed")
    for k in range(MAX_BUS_TOPICS):
        assert forwarder.handle(f"hil/bench1/car_bus/M{k}", data, k)
    assert not forwarder.handle("hil/bench1/adas_bus/one_more", data, 1)
    assert forwarder.handle("hil/bench1/car_bus/M0", data, 2)
    assert forwarder.handle("hil/bench2/car_bus/M0", data, 3)  # per vehicle
    assert forwarder.stats()["refused"] == {"too_many_topics": 1}
