"""``--dbc NAME_OR_PATH`` (hil.viewers.dbcdecode): the project's name, an opendbc
DBC name (files and generated ones), a .dbc file; cantools' tables, opendbc's
parser for the DBCs cantools refuses (the same values, frame for frame);
frames the DBC does not decode counted per reason; one-line errors."""
from __future__ import annotations

import shutil

import can
import pytest

from hil.viewers.dbcdecode import DbcError, Undecodable, bus_topic, opendbc_names, resolve_dbc

pytest.importorskip("opendbc", reason="opendbc (the 'car' extra) is not installed")

from hil.vehicle.dbcview import FrameView


def frame(arbitration_id: int, data: bytes, extended: bool = False, **flags) -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=extended,
                       timestamp=1.5, **flags)


def view_of(dbc: str, info) -> FrameView:
    """opendbc's view of a message (a DBC's extended IDs carry bit 31)."""
    return FrameView.of(dbc, info.frame_id | (0x80000000 if info.is_extended else 0))


def test_names_resolve_to_their_tables() -> None:
    assert resolve_dbc(None) is None
    assert resolve_dbc("hil_vehicle") is None and resolve_dbc("hil_vehicle.dbc") is None
    tesla = resolve_dbc("tesla_model3_party")
    assert (tesla.label, tesla.origin, tesla.parser) == ("tesla_model3_party",
                                                          "opendbc:tesla_model3_party",
                                                          "cantools")
    speed = next(m for m in tesla.messages.values() if m.name == "DI_speed")
    assert speed.frame_id == 0x257 and speed.length == 8
    assert {s.name: s.unit for s in speed.signals}["DI_vehicleSpeed"] == "kph"
    generated = resolve_dbc("toyota_nodsu_pt_generated")  # made by opendbc at load time
    assert generated.messages
    assert "tesla_model3_party" in opendbc_names() and "toyota_nodsu_pt_generated" in \
        opendbc_names()


def test_a_dbc_cantools_refuses_is_read_with_opendbcs_parser_to_the_same_values() -> None:
    palisade = resolve_dbc("hyundai_palisade_2023_generated")  # unused VAL_ entries
    assert palisade.parser == "opendbc"
    checked = 0
    for info in list(palisade.messages.values())[:40]:
        view = view_of("hyundai_palisade_2023_generated", info)
        data = bytes((17 * k + info.frame_id) % 256 for k in range(info.length))
        got_info, values = palisade.decode(frame(info.frame_id, data, info.is_extended))
        assert got_info is info and values == view.decode(data), info.name
        checked += 1
    assert checked == 40


@pytest.mark.parametrize("dbc", ["tesla_model3_party", "ford_lincoln_base_pt"])
def test_cantools_and_opendbc_agree_on_the_cars_dbcs(dbc) -> None:
    """Every message, on arbitrary bytes: the values cantools gives are opendbc's,
    (a multiplexed message: the signals of its multiplexer value; bytes that
    name no multiplexer value are counted as not decoded)."""
    table = resolve_dbc(dbc)
    compared = 0
    for info in table.messages.values():
        view = view_of(dbc, info)
        data = bytes((29 * k + 7) % 256 for k in range(info.length))
        try:
            _, values = table.decode(frame(info.frame_id, data, info.is_extended))
        except Undecodable as exc:
            assert exc.reason == "decoder" and "multiplexer" in exc.message, info.name
            continue
        # as doubles: cantools keeps a 64-bit integer signal exact, opendbc's float not
        assert {k: float(v) for k, v in values.items()}.items() <= \
            view.decode(data).items(), info.name
        compared += 1
    assert compared >= 0.9 * len(table.messages)


def test_a_dbc_file_decodes_like_its_name(tmp_path) -> None:
    from opendbc import DBC_PATH

    shutil.copy(f"{DBC_PATH}/ford_lincoln_base_pt.dbc", tmp_path / "my car.dbc")
    mine, theirs = resolve_dbc(tmp_path / "my car.dbc"), resolve_dbc("ford_lincoln_base_pt")
    assert mine.label == "my car" and mine.origin == str(tmp_path / "my car.dbc")
    msg = frame(0x3D3, bytes(range(8)))
    assert mine.decode(msg)[1] == theirs.decode(msg)[1]
    schema = mine.schema("LateralMotionControl")
    assert schema["title"] == "dbc.my car.LateralMotionControl"
    assert schema["required"] == ["bus_time_s"] and schema["additionalProperties"] is False
    assert "[1/meter]" in schema["properties"]["LatCtlCurv_No_Actl"]["description"]


def test_frames_the_dbc_does_not_decode_say_why() -> None:
    tesla = resolve_dbc("tesla_model3_party")
    cases = [(frame(0x7FF, b"\x00" * 8), "unknown_id"),
             (frame(0x257, b"\x00" * 3), "length"),
             (frame(0x257, b"\x00" * 8, is_error_frame=True), "error_frame"),
             (frame(0x257, b"", is_remote_frame=True), "remote_frame"),
             (can.Message(arbitration_id=0x257, data=b"\x00" * 8, is_extended_id=True),
              "unknown_id")]
    for msg, reason in cases:
        with pytest.raises(Undecodable) as caught:
            tesla.decode(msg)
        assert caught.value.reason == reason


@pytest.mark.parametrize("spec,text", [
    ("no_such_dbc", "not a file, not the project's hil_vehicle.dbc, not an opendbc DBC"),
    ("model3", "did you mean tesla_model3_party, tesla_model3_vehicle?"),
    ("./missing.dbc", "--dbc ./missing.dbc: no such file"),
])
def test_a_dbc_that_names_nothing_is_one_clear_line(spec, text) -> None:
    with pytest.raises(DbcError, match=None) as caught:
        resolve_dbc(spec)
    assert text in str(caught.value) and "\n" not in str(caught.value)


def test_an_unreadable_file_is_one_line(tmp_path) -> None:
    (tmp_path / "junk.dbc").write_text("this is no DBC\n")
    with pytest.raises(DbcError, match=r"junk.dbc: neither cantools .* nor opendbc"):
        resolve_dbc(tmp_path / "junk.dbc")


def test_the_channel_group_is_the_logs_stem() -> None:
    from pathlib import Path

    assert bus_topic(Path("runs/x/car_bus.log")) == "car_bus"
    assert bus_topic(Path("my bus.asc")) == "my_bus"
    assert bus_topic(Path("adas_bus.log.gz")) == "adas_bus"


def test_the_live_sampler_decodes_like_the_export_and_bounds_each_message() -> None:
    """BusSampler (the chain's car side on Zenoh): the payload is the export's
    decode; per message the first frame of every 1/rate_hz window of the bus
    clock (on the microsecond: a candump log's 6 decimals give the same windows
    as the float), the rest skipped before decoding; 0 Hz = every frame;
    frames the DBC does not decode counted per reason, never raised."""
    from hil.viewers.dbcdecode import BusSampler

    table = resolve_dbc("tesla_model3_party")
    fast = table.by_name("DI_systemStatus")  # 100 Hz on the car
    slow = table.by_name("DI_state")  # 10 Hz
    frames = []
    for k in range(100):  # 1 s: fast every 10 ms, slow every 100 ms
        frames.append(can.Message(arbitration_id=fast.frame_id, data=bytes([k % 256] * 8),
                                  timestamp=0.01 * k, is_extended_id=False))
        if k % 10 == 0:
            frames.append(can.Message(arbitration_id=slow.frame_id,
                                      data=bytes([k] * slow.length), timestamp=0.01 * k,
                                      is_extended_id=False))
    sampler = BusSampler(table, "car_bus", rate_hz=20.0)
    out = [found for msg in frames if (found := sampler.sample(msg)) is not None]
    kept = [msg for msg in frames if msg.arbitration_id == slow.frame_id
            or round(msg.timestamp * 100) % 5 == 0]  # the first of each 50 ms window
    assert out == [(f"car_bus/{table.decode(m)[0].name}",
                    {"bus_time_s": m.timestamp, **table.decode(m)[1]}) for m in kept]
    assert sampler.stats() == {"published": 30, "skipped": 80, "undecodable_by_reason": {}}
    # the log's rounded timestamps fall in the same windows
    rounded = BusSampler(table, "car_bus", rate_hz=20.0)
    again = [found for msg in frames if (found := rounded.sample(can.Message(
        arbitration_id=msg.arbitration_id, data=msg.data, is_extended_id=False,
        timestamp=float(f"{msg.timestamp:.6f}")))) is not None]
    assert [topic for topic, _ in again] == [topic for topic, _ in out]
    every = BusSampler(table, "car_bus", rate_hz=0.0)
    assert sum(every.sample(msg) is not None for msg in frames) == len(frames)
    bad = BusSampler(table, "car_bus", rate_hz=20.0)
    assert bad.sample(can.Message(arbitration_id=0x7FF, data=b"", timestamp=0.0,
                                  is_extended_id=False)) is None
    assert bad.sample(can.Message(arbitration_id=fast.frame_id, data=b"\x01",
                                  timestamp=0.0, is_extended_id=False)) is None
    assert bad.stats()["undecodable_by_reason"] == {"unknown_id": 1, "length": 1}
    with pytest.raises(ValueError, match="car-bus rate"):
        BusSampler(table, "car_bus", rate_hz=float("nan"))


def test_the_cli_default_car_bus_rate_is_the_samplers() -> None:
    from hil.telemetry.runpart import DEFAULT_CAR_BUS_HZ
    from hil.viewers.dbcdecode import DEFAULT_LIVE_RATE_HZ

    assert DEFAULT_CAR_BUS_HZ == DEFAULT_LIVE_RATE_HZ
