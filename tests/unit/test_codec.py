"""Strict codec of the CAN matrix (hil.common.codec)."""
from __future__ import annotations

import math

import can
import cantools
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil.common.codec import (
    DEFAULT_DBC_PATH,
    Codec,
    ControllerHeartbeat,
    CounterMonitor,
    FrameError,
    HeadingUnwrapper,
    PlantMotion,
    PlantPose,
    PlantStatus,
    SteeringCommand,
    TractionCommand,
    unwrap_angle,
    wrap_angle,
)
from hil.common.e2e import compute_crc
from tests.linkids import ID_HB, ID_STATUS, ID_T

CODEC = Codec()
DB = cantools.database.load_file(str(DEFAULT_DBC_PATH), strict=True)

EXAMPLES = [
    TractionCommand(traction_n=812.5, counter=3),
    TractionCommand(traction_n=-5789.35, counter=15),
    SteeringCommand(steering_rad=0.067, counter=0),
    SteeringCommand(steering_rad=-0.6, counter=9),
    ControllerHeartbeat(mode="running", armed=True, trigger_mode="event", counter=7),
    ControllerHeartbeat(mode="stopping", armed=False, trigger_mode="periodic", counter=1),
    PlantPose(x_m=15.0, y_m=-4.321, counter=4),
    PlantMotion(psi_rad=0.7854, u_mps=1.26, v_mps=-0.05, r_radps=0.126, counter=4),
    PlantStatus(safe_state=True, supervision="safe", fault="heartbeat_lost", rejected_frames=12,
                overruns=0, counter=2),
]


def _tolerance(frame, field: str) -> float:
    name = type(frame).__name__
    return CODEC.signal_spec(name, field).scale / 2 + 1e-12


@pytest.mark.parametrize("frame", EXAMPLES, ids=lambda f: type(f).__name__)
def test_round_trip_every_message(frame) -> None:
    msg = CODEC.encode(frame)
    assert msg.arbitration_id == CODEC.frame_id(type(frame).__name__)
    assert not msg.is_extended_id and not msg.is_fd and not msg.is_remote_frame
    assert msg.dlc == len(msg.data) == CODEC.length(type(frame).__name__)
    decoded = CODEC.decode(msg)
    assert type(decoded) is type(frame)
    for field, value in frame._asdict().items():
        got = getattr(decoded, field)
        if isinstance(value, float):
            assert got == pytest.approx(value, abs=_tolerance(frame, field))
        else:
            assert got == value


def test_every_matrix_message_has_a_frame_type() -> None:
    assert set(CODEC.message_names) == {m.name for m in DB.messages}


@pytest.mark.parametrize("frame", EXAMPLES, ids=lambda f: type(f).__name__)
def test_fast_path_agrees_with_cantools(frame) -> None:
    msg = CODEC.encode(frame)
    message = DB.get_message_by_frame_id(msg.arbitration_id)
    ref = message.decode(bytes(msg.data), decode_choices=False, scaling=False)
    assert ref["CRC"] == compute_crc(msg.arbitration_id, msg.data)
    assert ref["AliveCounter"] == frame.counter
    # cantools' own strict encode of the same physical values gives the same bytes
    physical = message.decode(bytes(msg.data), decode_choices=False)
    assert message.encode(physical, strict=True) == bytes(msg.data)
    decoded = CODEC.decode(msg)
    for field, sig, _ in CODEC.spec(message.name).fields:
        value = getattr(decoded, field)
        raw = ref[sig.name]
        if isinstance(value, str):
            assert DB.get_message_by_name(message.name).get_signal_by_name(sig.name) \
                .choices[raw] == value
        else:
            assert float(value) == pytest.approx(float(physical[sig.name]), abs=1e-12)


def test_ids_cycle_times_channels() -> None:
    # the codec's IDs and cycle times are cantools' reading of the DBC (whose
    # values tests/unit/test_dbc.py pins)
    for message in DB.messages:
        assert CODEC.frame_id(message.name) == message.frame_id, message.name
        assert CODEC.name_of(message.frame_id) == message.name
        assert CODEC.cycle_time_s(message.name) == (
            message.cycle_time / 1000 if message.cycle_time else None), message.name
    assert CODEC.cycle_time_s("TractionCommand") is None
    assert CODEC.send_type("TractionCommand") == "Event"
    assert CODEC.send_type("PlantPose") == "Cyclic"
    classes = {name: CODEC.message_class(CODEC.frame_id(name)) for name in CODEC.message_names}
    assert classes == {"TractionCommand": "traction", "SteeringCommand": "steering",
                        "ControllerHeartbeat": "heartbeat", "PlantPose": "state",
                        "PlantMotion": "state", "PlantStatus": "status",
                        "SecOcChallenge": "sync", "PlantStateAuth": "authenticator",
                        "SecOcSync": "sync"}
    assert CODEC.message_class(0x7FF) == "other"
    assert CODEC.message_classes == ("traction", "steering", "heartbeat", "state", "status",
                                     "authenticator", "sync", "other")
    assert CODEC.name_of(0x7FF) is None
    with pytest.raises(KeyError):
        CODEC.frame_id("NoSuchFrame")


def _good(name: str = "TractionCommand") -> can.Message:
    return CODEC.encode(next(f for f in EXAMPLES if type(f).__name__ == name))


def _reason(msg: can.Message) -> str:
    with pytest.raises(FrameError) as info:
        CODEC.decode(msg)
    assert isinstance(info.value, ValueError)
    return info.value.reason


def _with_crc(arbitration_id: int, data: bytearray) -> bytearray:
    data[0] = compute_crc(arbitration_id, data)
    return data


def test_decode_rejects_unknown_id() -> None:
    msg = _good()
    msg.arbitration_id = 0x123
    assert _reason(msg) == "unknown_id"


def test_decode_rejects_remote_error_fd_extended() -> None:
    assert _reason(can.Message(arbitration_id=ID_T, is_remote_frame=True, dlc=4,
                               is_extended_id=False)) == "remote"
    assert _reason(can.Message(arbitration_id=0, is_error_frame=True,
                               is_extended_id=False)) == "error_frame"
    fd = _good()
    fd.is_fd = True
    assert _reason(fd) == "fd"
    ext = _good()
    ext.is_extended_id = True
    assert _reason(ext) == "extended"


@pytest.mark.parametrize("length", [0, 3, 5, 8])
def test_decode_rejects_wrong_dlc(length: int) -> None:
    good = _good()
    data = bytearray(good.data[:length]) + bytearray(max(0, length - 4))
    msg = can.Message(arbitration_id=ID_T, data=data, is_extended_id=False)
    assert _reason(msg) == "dlc"


def test_decode_rejects_bad_crc_and_wrong_data_id() -> None:
    msg = _good()
    msg.data[2] ^= 0x01
    assert _reason(msg) == "crc"
    # a valid SteeringCommand payload replayed on the TractionCommand ID
    steer = _good("SteeringCommand")
    steer.arbitration_id = ID_T
    assert _reason(steer) == "crc"


def test_decode_rejects_out_of_range_raw_values() -> None:
    # Traction raw = +500000 (25 kN) fits the 20 bits but exceeds the DBC max of 20 kN
    word = (3 << 8) | (500000 << 12)
    data = _with_crc(ID_T, bytearray(word.to_bytes(8, "little")))
    assert _reason(can.Message(arbitration_id=ID_T, data=data, is_extended_id=False)) == "range"
    # Heartbeat Mode raw 9: no such mode
    data = _with_crc(ID_HB, bytearray(((9 << 12) | (1 << 8)).to_bytes(7, "little")))
    assert _reason(can.Message(arbitration_id=ID_HB, data=data, is_extended_id=False)) == "range"
    # Status Fault raw 15: undefined fault code
    data = _with_crc(ID_STATUS, bytearray(((15 << 12)).to_bytes(7, "little")))
    assert _reason(can.Message(arbitration_id=ID_STATUS, data=data,
                               is_extended_id=False)) == "range"


@pytest.mark.parametrize("frame", [
    TractionCommand(20000.1, 0), TractionCommand(-1e6, 0), SteeringCommand(1.01, 0),
    PlantMotion(0.0, 50.0, 0.0, 0.0, 0), PlantMotion(0.0, -6.0, 0.0, 0.0, 0),
    PlantMotion(0.0, 1.0, 0.0, 5.0, 0), PlantPose(9000.0, 0.0, 0),
    ControllerHeartbeat("flying", True, "event", 0), ControllerHeartbeat("idle", True, "x", 0),
    PlantStatus(safe_state=False, supervision="active", fault="no_such_fault", rejected_frames=0,
                overruns=0),
    PlantStatus(safe_state=False, supervision="active", fault="none", rejected_frames=-1,
                overruns=0),
    TractionCommand(1.0, 16), TractionCommand(1.0, -1), TractionCommand("1.0", 0),
])
def test_encode_rejects_out_of_range(frame) -> None:
    with pytest.raises(FrameError) as info:
        CODEC.encode(frame)
    assert info.value.reason == "range"


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_encode_rejects_nan_and_inf(value: float) -> None:
    for frame in (TractionCommand(value, 0), SteeringCommand(value, 0),
                  PlantPose(value, 0.0, 0), PlantMotion(0.0, 1.0, value, 0.0, 0),
                  PlantMotion(value, 1.0, 0.0, 0.0, 0)):
        with pytest.raises(FrameError) as info:
            CODEC.encode(frame)
        assert info.value.reason == "nan"


def test_encode_rejects_foreign_types() -> None:
    with pytest.raises(TypeError):
        CODEC.encode((1.0, 2))


def test_status_counts_saturate() -> None:
    frame = CODEC.decode(CODEC.encode(PlantStatus(safe_state=False, supervision="active",
                                                  fault="none",
                                                  rejected_frames=70000, overruns=1 << 20)))
    assert frame.rejected_frames == 65535 and frame.overruns == 65535


def test_frame_error_rejects_unknown_reason() -> None:
    with pytest.raises(ValueError):
        FrameError("whatever", "x")


def test_missing_dbc_is_a_clear_error(tmp_path) -> None:
    with pytest.raises(FileNotFoundError):
        Codec(tmp_path / "missing.dbc")


def test_heading_is_wrapped_on_encode_and_unwrapped_by_receiver() -> None:
    unwrapper = HeadingUnwrapper()
    psi_true = [0.05 * k for k in range(400)]  # 0 .. 20 rad, several turns
    received = []
    for k, psi in enumerate(psi_true):
        frame = CODEC.decode(CODEC.encode(PlantMotion(psi, 1.0, 0.0, 0.5, k % 16)))
        assert -3.1416 <= frame.psi_rad <= 3.1416
        received.append(unwrapper.update(frame.psi_rad))
    step = CODEC.signal_spec("PlantMotion", "psi_rad").scale
    assert max(abs(a - b) for a, b in zip(received, psi_true)) <= step / 2 + 1e-9
    unwrapper.reset()
    assert unwrapper.update(-3.0) == -3.0


@given(st.floats(-1e4, 1e4))
def test_wrap_and_unwrap(angle: float) -> None:
    wrapped = wrap_angle(angle)
    assert -math.pi <= wrapped < math.pi
    assert math.isclose(math.cos(wrapped), math.cos(angle), abs_tol=1e-9)
    assert unwrap_angle(angle + 0.3, wrapped) == pytest.approx(angle, abs=1e-8)


def _in_range(name: str, field: str):
    lo, hi = CODEC.limits(name, field)
    return st.floats(lo, hi, allow_nan=False)


COUNTERS = st.integers(0, 15)


@given(st.one_of(
    st.builds(TractionCommand, _in_range("TractionCommand", "traction_n"), COUNTERS),
    st.builds(SteeringCommand, _in_range("SteeringCommand", "steering_rad"), COUNTERS),
    st.builds(ControllerHeartbeat, st.sampled_from(["idle", "running", "stopping", "fault"]),
              st.booleans(), st.sampled_from(["event", "periodic"]), COUNTERS),
    st.builds(PlantPose, _in_range("PlantPose", "x_m"), _in_range("PlantPose", "y_m"), COUNTERS),
    st.builds(PlantMotion, st.floats(-100.0, 100.0), _in_range("PlantMotion", "u_mps"),
              _in_range("PlantMotion", "v_mps"), _in_range("PlantMotion", "r_radps"), COUNTERS),
    st.builds(PlantStatus, safe_state=st.booleans(),
              supervision=st.sampled_from(["waiting", "arming", "active", "safe"]),
              fault=st.sampled_from(["none", "heartbeat_lost", "never_armed", "overrun"]),
              rejected_frames=st.integers(0, 65535), overruns=st.integers(0, 65535),
              counter=COUNTERS),
))
def test_property_round_trip(frame) -> None:
    decoded = CODEC.decode(CODEC.encode(frame))
    # a second trip is exact: decode(encode(x)) is a fixed point
    assert CODEC.decode(CODEC.encode(decoded)) == decoded
    for field, value in frame._asdict().items():
        got = getattr(decoded, field)
        if field == "psi_rad":
            assert abs(wrap_angle(got - value)) <= _tolerance(frame, field) + 1e-9
        elif isinstance(value, float):
            assert got == pytest.approx(value, abs=_tolerance(frame, field))
        else:
            assert got == value


@given(st.integers(0, 0x7FF), st.binary(max_size=8))
def test_property_random_frames_decode_or_raise_frame_error(arbitration_id: int,
                                                             data: bytes) -> None:
    msg = can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)
    try:
        frame = CODEC.decode(msg)
    except FrameError as exc:
        assert exc.reason in {"unknown_id", "dlc", "crc", "range"}
    else:
        # an accepted frame re-encodes to the same values (reserved bits are not kept)
        again = CODEC.decode(CODEC.encode(frame))
        for field, value in frame._asdict().items():
            if field == "psi_rad":  # raw +15708 (+3.1416) re-encodes wrapped as -3.1416
                assert abs(wrap_angle(getattr(again, field) - value)) < 1e-3
            else:
                assert getattr(again, field) == value


def test_counter_monitor_is_exported() -> None:
    monitor = CounterMonitor()
    pose = CODEC.decode(CODEC.encode(PlantPose(1.0, 2.0, 5)))
    assert monitor.check(CODEC.frame_id("PlantPose"), pose.counter) == "first"


def test_saturate_clamps_physical_fields_into_the_dbc_range() -> None:
    _lo_u, hi_u = CODEC.limits("PlantMotion", "u_mps")
    lo_r, _hi_r = CODEC.limits("PlantMotion", "r_radps")
    frame = PlantMotion(psi_rad=20.0, u_mps=hi_u + 10.0, v_mps=0.5, r_radps=lo_r - 1.0, counter=3)
    saturated = CODEC.saturate(frame)
    assert saturated == PlantMotion(20.0, hi_u, 0.5, lo_r, 3)  # ψ is wrapped by encode instead
    decoded = CODEC.decode(CODEC.encode(saturated))
    assert decoded.u_mps == pytest.approx(hi_u) and decoded.r_radps == pytest.approx(lo_r)
    # in-range frames are unchanged; NaN is not hidden (encode still refuses it)
    assert CODEC.saturate(EXAMPLES[0]) == EXAMPLES[0]
    with pytest.raises(FrameError) as info:
        CODEC.encode(CODEC.saturate(TractionCommand(math.nan, 0)))
    assert info.value.reason == "nan"
