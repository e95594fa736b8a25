"""The CAN matrix itself: loads in cantools (strict) and in canmatrix, and both agree."""
from __future__ import annotations

import logging
import math

import canmatrix.formats
import cantools
import pytest

from hil.common.codec import DEFAULT_DBC_PATH, Codec

DB = cantools.database.load_file(str(DEFAULT_DBC_PATH), strict=True)

# The one place that pins the link's IDs and cycle times: every other test takes
# them from the codec (tests/linkids.py), so a DBC edit that moves one fails
# here, on purpose, and is a change of the link's contract.
EXPECTED_IDS = {"TractionCommand": 0x0C8, "SteeringCommand": 0x0C9,
                "ControllerHeartbeat": 0x0CA, "SecOcChallenge": 0x0CB, "PlantPose": 0x100,
                "PlantMotion": 0x101, "PlantStateAuth": 0x102, "PlantStatus": 0x110,
                "SecOcSync": 0x111}
EXPECTED_CYCLE_MS = {"TractionCommand": None, "SteeringCommand": None,
                     "ControllerHeartbeat": 100, "SecOcChallenge": None, "PlantPose": 10,
                     "PlantMotion": 10, "PlantStateAuth": 10, "PlantStatus": 100,
                     "SecOcSync": None}


@pytest.fixture(scope="module")
def cm_db():
    dbs = canmatrix.formats.loadp(str(DEFAULT_DBC_PATH))
    assert list(dbs) == [""]
    return dbs[""]


def test_canmatrix_parses_without_errors(caplog) -> None:
    with caplog.at_level(logging.WARNING):
        canmatrix.formats.loadp(str(DEFAULT_DBC_PATH))
    assert [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING] == []


def test_messages_ids_and_layout() -> None:
    assert {m.name: m.frame_id for m in DB.messages} == EXPECTED_IDS
    assert set(Codec().message_names) == set(EXPECTED_IDS)
    for message in DB.messages:
        assert not message.is_extended_frame and not message.is_fd
        assert message.frame_id <= 0x7FF
        crc = message.get_signal_by_name("CRC")
        counter = message.get_signal_by_name("AliveCounter")
        assert (crc.start, crc.length, crc.is_signed) == (0, 8, False)
        assert (counter.start, counter.length, counter.is_signed) == (8, 4, False)


def test_send_types_and_cycle_times() -> None:
    for message in DB.messages:
        assert message.cycle_time == EXPECTED_CYCLE_MS[message.name], message.name
        expected = "Event" if EXPECTED_CYCLE_MS[message.name] is None else "Cyclic"
        assert message.send_type == expected, message.name


def test_secured_frames_stay_classic_frames() -> None:
    """Commands and heartbeat carry their 8-bit freshness and 24-bit MAC in the
    frame (DLC 8 and 7); the state frames stay as they are, their authenticator
    is a frame of its own (6 bytes)."""
    for name in ("TractionCommand", "SteeringCommand"):
        assert DB.get_message_by_name(name).length == 8
    assert DB.get_message_by_name("ControllerHeartbeat").length == 7
    assert DB.get_message_by_name("PlantStateAuth").length == 6
    for name in ("TractionCommand", "SteeringCommand", "ControllerHeartbeat", "PlantStateAuth"):
        message = DB.get_message_by_name(name)
        assert message.get_signal_by_name("SecOcFreshness").length == 8
        assert message.get_signal_by_name("SecOcMac").length == 24


def test_signals_fit_and_do_not_overlap() -> None:
    for message in DB.messages:
        used = set()
        for signal in message.signals:
            assert signal.byte_order == "little_endian"
            bits = set(range(signal.start, signal.start + signal.length))
            assert max(bits) < 8 * message.length, signal.name
            assert not used & bits, f"{message.name}.{signal.name} overlaps"
            used |= bits


def test_ranges_are_on_the_grid_and_representable() -> None:
    for message in DB.messages:
        for signal in message.signals:
            for bound in (signal.minimum, signal.maximum):
                raw = (bound - signal.offset) / signal.scale
                assert raw == pytest.approx(round(raw), abs=1e-6), (signal.name, bound)
                lo = -(1 << (signal.length - 1)) if signal.is_signed else 0
                hi = ((1 << (signal.length - 1)) - 1 if signal.is_signed
                      else (1 << signal.length) - 1)
                assert lo <= round(raw) <= hi, (signal.name, bound)


def _sig(message: str, signal: str):
    return DB.get_message_by_name(message).get_signal_by_name(signal)


def test_ranges_cover_the_scenarios() -> None:
    traction = _sig("TractionCommand", "Traction")
    assert traction.minimum <= -20000 and traction.maximum >= 20000 and traction.scale <= 0.1
    steering = _sig("SteeringCommand", "Steering")
    assert steering.minimum <= -0.6 and steering.maximum >= 0.6 and steering.scale <= 1e-5
    for axis in ("PosX", "PosY"):
        sig = _sig("PlantPose", axis)
        assert sig.scale <= 0.00005 and sig.minimum <= -1000 and sig.maximum >= 1000
    heading = _sig("PlantMotion", "Heading")
    assert heading.minimum <= -math.pi and heading.maximum >= math.pi
    assert _sig("PlantMotion", "LongVelocity").maximum >= 40.0
    assert _sig("PlantMotion", "LongVelocity").minimum < 0.0


def test_every_message_and_signal_is_commented() -> None:
    text = DEFAULT_DBC_PATH.read_text()
    network_comment = next(line for line in text.splitlines() if line.startswith('CM_ "'))
    for needle in ("0x1D", "start value 0x00", "final XOR 0x00", "low byte first",
                   "low nibble of byte 1", "Data ID = the frame's CAN ID", "0xCC", "0x91"):
        assert needle in network_comment, needle
    for message in DB.messages:
        assert message.comment and len(message.comment) > 20, message.name
        assert f"0x{message.frame_id:03X}" in message.comment, message.name  # data ID
        assert "CRC byte 0" in message.comment and "low nibble byte 1" in message.comment
        for signal in message.signals:
            assert signal.comment and len(signal.comment) > 10, (message.name, signal.name)


def test_cantools_strict_encode_rejects_out_of_range() -> None:
    message = DB.get_message_by_name("TractionCommand")
    secoc = {"SecOcFreshness": 0, "SecOcMac": 0}
    message.encode({"CRC": 0, "AliveCounter": 0, "Traction": 20000.0, **secoc}, strict=True)
    with pytest.raises(cantools.database.EncodeError):
        message.encode({"CRC": 0, "AliveCounter": 0, "Traction": 20000.5, **secoc}, strict=True)
    motion = DB.get_message_by_name("PlantMotion")
    with pytest.raises(cantools.database.EncodeError):
        motion.encode({"CRC": 0, "AliveCounter": 0, "Heading": 3.2, "LongVelocity": 1.0,
                       "LatVelocity": 0.0, "YawRate": 0.0}, strict=True)


def test_cantools_and_canmatrix_agree(cm_db) -> None:
    cm_frames = {f.name: f for f in cm_db.frames}
    assert set(cm_frames) == {m.name for m in DB.messages}
    for message in DB.messages:
        frame = cm_frames[message.name]
        assert frame.arbitration_id.id == message.frame_id
        assert not frame.arbitration_id.extended
        assert frame.size == message.length
        assert (frame.cycle_time or None) == message.cycle_time
        assert frame.attributes.get("GenMsgSendType") == message.send_type
        cm_signals = {s.name: s for s in frame.signals}
        assert set(cm_signals) == {s.name for s in message.signals}
        for signal in message.signals:
            other = cm_signals[signal.name]
            assert other.start_bit == signal.start
            assert other.size == signal.length
            assert other.is_little_endian == (signal.byte_order == "little_endian")
            assert other.is_signed == signal.is_signed
            assert float(other.factor) == pytest.approx(signal.scale, rel=1e-12)
            assert float(other.offset) == pytest.approx(signal.offset, abs=1e-12)
            assert float(other.min) == pytest.approx(signal.minimum, abs=1e-9)
            assert float(other.max) == pytest.approx(signal.maximum, abs=1e-9)
            assert (other.unit or "") == (signal.unit or "")
            choices = {int(k): str(v) for k, v in (signal.choices or {}).items()}
            assert {int(k): str(v) for k, v in other.values.items()} == choices
            assert other.comment == signal.comment


def test_zero_of_every_physical_signal_is_exactly_on_its_grid() -> None:
    """A vehicle at standstill decodes as 0 m/s, not as the nearest grid point of
    an offset (LongVelocity's old offset of -5 with 0.006 m/s LSB gave
    -0.002 m/s); so does every other signal whose range includes 0."""
    from hil.common.codec import Codec, PlantMotion

    for message in DB.messages:
        for signal in message.signals:
            if signal.minimum is not None and signal.minimum <= 0.0 <= (signal.maximum or 0.0):
                raw = round((0.0 - signal.offset) / signal.scale)
                assert raw * signal.scale + signal.offset == 0.0, (message.name, signal.name)
    codec = Codec()
    frame = codec.decode(codec.encode(PlantMotion(psi_rad=0.5, u_mps=0.0, v_mps=0.0,
                                                  r_radps=0.0, counter=1)))
    assert (frame.u_mps, frame.v_mps, frame.r_radps) == (0.0, 0.0, 0.0)
    from controller_app.law.types import Measurement
    from hil.common import quantise as q
    standstill = Measurement(x_m=1.0, y_m=2.0, psi_rad=0.5, u_mps=0.0, v_mps=0.0, r_radps=0.0)
    decoded = q.quantise_measurement(standstill)
    assert (decoded.u_mps, decoded.v_mps, decoded.r_radps) == (0.0, 0.0, 0.0)
