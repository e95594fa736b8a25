"""The DBC is the single source of the frames: a copy with one more signal, or
with its E2E bytes moved, works everywhere without editing anything else."""
from __future__ import annotations

import uuid
from pathlib import Path

import can
import cantools
import pytest

from controller_app.law import make_controller
from controller_app.law.reference import get_scenario
from controller_app.loop import ControllerConfig, ControllerNode
from hil.common.codec import DEFAULT_DBC_PATH, Codec
from hil.common.runfolder import MemoryControllerRecord
from plant_emulator.loop import PlantConfig, PlantNode


def _copy_with(tmp_path: Path, name: str, edit) -> Path:
    path = tmp_path / name
    path.write_text(edit(DEFAULT_DBC_PATH.read_text()))
    return path


def _with_temperature(text: str) -> str:
    """PlantStatus gets a 5-bit Temperature signal in its free bits 19..23, with
    a field name, a unit and a start value (GenSigStartValue: raw 15 = 20 °C)."""
    text = text.replace(
        ' SG_ RejectedFrames : 24|16@1+ (1,0) [0|65535] "" Controller\n',
        ' SG_ Temperature : 19|5@1+ (4,-40) [-40|84] "degC" Controller\n'
        ' SG_ RejectedFrames : 24|16@1+ (1,0) [0|65535] "" Controller\n')
    text = text.replace('BA_DEF_ SG_  "HilField" STRING ;',
                        'BA_DEF_ SG_  "HilField" STRING ;\n'
                        'BA_DEF_ SG_  "GenSigStartValue" INT 0 1000000;')
    return text.replace('BA_ "HilField" SG_ 272 SafeState "safe_state";',
                        'BA_ "HilField" SG_ 272 SafeState "safe_state";\n'
                        'BA_ "HilField" SG_ 272 Temperature "temperature_degc";\n'
                        'BA_ "GenSigStartValue" SG_ 272 Temperature 15;')


def test_a_new_signal_needs_no_other_edit(tmp_path: Path) -> None:
    path = _copy_with(tmp_path, "more.dbc", _with_temperature)
    codec = Codec(path)
    status_cls = codec.frames.PlantStatus
    assert "temperature_degc" in status_cls._fields
    # the codec encodes and decodes it, the default comes from the DBC
    frame = status_cls(safe_state=False, supervision="active", fault="none", rejected_frames=3,
                       overruns=0)
    assert frame.temperature_degc == 20.0
    decoded = codec.decode(codec.encode(frame._replace(temperature_degc=24.0, counter=4)))
    assert decoded.temperature_degc == 24.0 and decoded.rejected_frames == 3
    # cantools (an independent decoder) reads the same value from the same bytes
    db = cantools.database.load_file(str(path))
    status_id = codec.frame_id("PlantStatus")
    assert db.decode_message(status_id, codec.encode(frame).data)["Temperature"] == 20.0
    # the nodes run unchanged on the new matrix: the plant's status carries the new
    # signal at its default, and the controller still arms and commands
    channel = f"dbc-{uuid.uuid4().hex[:8]}"
    buses = [can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
             for _ in range(3)]
    try:
        scenario = get_scenario("round")
        plant = PlantNode(buses[0], codec, scenario.initial_state,
                          config=PlantConfig.from_codec(codec))
        record = MemoryControllerRecord()
        controller = ControllerNode(buses[1], codec, make_controller("et-acc"),
                                    scenario.reference, record=record,
                                    config=ControllerConfig.from_codec(codec, duration_s=1.0),
                                    initial_psi_rad=scenario.initial_state[2])
        for k in range(1000):
            now = k * 0.001
            plant.begin_step(now)
            controller.step(now)
            plant.end_step(now, receive=True)
        statuses = [codec.decode(m) for m in iter(lambda: buses[2].recv(0.0), None)
                    if m.arbitration_id == status_id]
        assert len(statuses) == 10 and all(s.temperature_degc == 20.0 for s in statuses)
        assert controller.mode == "running" and len(record.samples) == 100  # t = 0 .. 0.99 s
        assert plant.supervisor.state == "active"
    finally:
        for bus in buses:
            bus.shutdown()


def test_e2e_positions_come_from_the_dbc(tmp_path: Path) -> None:
    """TractionCommand with its CRC in the last byte and the counter in byte 0:
    the codec finds both from the CRC / AliveCounter signals."""
    def move(text: str) -> str:
        return text.replace(
            ' SG_ CRC : 0|8@1+ (1,0) [0|255] "" Plant\n SG_ AliveCounter : 8|4@1+ (1,0) [0|15] '
            '"" Plant\n SG_ Traction : 12|20@1- (0.05,0) [-20000|20000] "N" Plant\n',
            ' SG_ AliveCounter : 0|4@1+ (1,0) [0|15] "" Plant\n SG_ Traction : 4|20@1- '
            '(0.05,0) [-20000|20000] "N" Plant\n SG_ CRC : 24|8@1+ (1,0) [0|255] "" Plant\n', 1)
    codec = Codec(_copy_with(tmp_path, "moved.dbc", move))
    spec = codec.spec("TractionCommand")
    assert (spec.e2e.crc_byte, spec.e2e.counter_shift) == (3, 0)
    msg = codec.encode(codec.frames.TractionCommand(traction_n=812.5, counter=9))
    from hil.common.e2e import compute_crc
    assert msg.data[3] == compute_crc(codec.frame_id("TractionCommand"), msg.data, crc_byte=3)
    assert msg.data[0] & 0x0F == 9
    assert codec.decode(msg) == codec.frames.TractionCommand(traction_n=812.5, counter=9)
    broken = bytearray(msg.data)
    broken[1] ^= 0x01
    with pytest.raises(Exception, match="crc"):
        codec.decode(can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False,
                                 data=broken))


def test_a_dbc_without_the_attributes_is_refused_clearly(tmp_path: Path) -> None:
    path = _copy_with(tmp_path, "bare.dbc",
                      lambda t: t.replace('BA_ "HilField" SG_ 200 Traction "traction_n";\n', ''))
    with pytest.raises(ValueError, match=r"TractionCommand.Traction: needs a HilField"):
        Codec(path)
