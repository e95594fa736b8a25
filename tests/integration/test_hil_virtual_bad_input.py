"""Bad frames injected into a running HIL loop (virtual bus, simulated clock):
each is rejected and counted by the plant with its reason, and the run goes on."""
from __future__ import annotations

import can
import pytest

from hil_common.codec import SteeringCommand, TractionCommand
from hil_common.e2e import compute_crc
from hil_virtual_util import Rig

ID_T, ID_D = 0x0C8, 0x0C9


def _traction_raw(rig: Rig, raw: int, counter: int) -> can.Message:
    """A TractionCommand with a raw Traction value (bits 12..31), valid CRC."""
    word = (counter & 0xF) << 8 | (raw & 0xFFFFF) << 12
    data = bytearray(word.to_bytes(4, "little"))
    data[0] = compute_crc(ID_T, data)
    return can.Message(arbitration_id=ID_T, is_extended_id=False, data=bytes(data))


def _next_counter(rig: Rig, channel: str) -> int:
    return rig.controller.counters[channel]  # the counter the controller uses next


def _bad_frames(rig: Rig) -> dict[str, can.Message]:
    codec = rig.codec
    last_t = (_next_counter(rig, "traction") - 1) % 16
    good = codec.encode(TractionCommand(traction_n=100.0, counter=_next_counter(rig, "traction")))
    frames = {
        "dlc": can.Message(arbitration_id=ID_T, is_extended_id=False, data=good.data[:3]),
        "crc": can.Message(arbitration_id=ID_T, is_extended_id=False,
                           data=bytes([good.data[0] ^ 0x5A]) + bytes(good.data[1:])),
        "counter_repeated": codec.encode(TractionCommand(traction_n=100.0, counter=last_t)),
        "range": _traction_raw(rig, 500000, _next_counter(rig, "traction")),  # 25 kN > 20 kN
        "unknown_id": can.Message(arbitration_id=0x321, is_extended_id=False, data=b"\x00" * 8),
        "error_frame": can.Message(is_error_frame=True, arbitration_id=0x0, data=b""),
        "remote": can.Message(arbitration_id=ID_T, is_extended_id=False, is_remote_frame=True,
                              dlc=4),
        "extended": can.Message(arbitration_id=ID_T, is_extended_id=True, data=good.data),
    }
    return frames


@pytest.mark.parametrize("reason", ["dlc", "crc", "counter_repeated", "range", "unknown_id",
                                    "error_frame", "remote", "extended"])
def test_bad_frame_is_rejected_counted_and_the_run_goes_on(reason: str) -> None:
    rig = Rig(duration_s=8.0)
    try:
        rig.run_until(6.0)
        assert rig.plant.supervisor.state == "active"
        rig.injector.send(_bad_frames(rig)[reason])
        rig.step()
        assert rig.plant.rejected.get(reason) == 1, rig.plant.rejected
        assert rig.plant.rejected_total == 1
        # the bad frame changed nothing: the plant holds what the controller sent
        assert rig.plant.held_traction_n == pytest.approx(rig.controller.held["traction"],
                                                          abs=0.03)
        assert rig.plant.held_steering_rad == pytest.approx(rig.controller.held["steering"],
                                                            abs=2e-6)
        rig.run_until(8.5)
        assert rig.controller.finished and rig.controller.fault_reason is None
        assert rig.controller.summary()["samples"] == 800
        # the PlantStatus frames report the rejection (saturating count on the wire)
        statuses = [rig.codec.decode(m) for m in rig.drain_injector() if m.arbitration_id == 0x110]
        assert statuses[-1].rejected_frames == 1
    finally:
        rig.close()


def test_skipped_counter_is_rejected_and_the_sequence_resynchronises() -> None:
    rig = Rig(duration_s=8.0)
    try:
        rig.run_until(6.0)
        skipped = (_next_counter(rig, "steering") + 5) % 16
        rig.injector.send(rig.codec.encode(SteeringCommand(steering_rad=0.3, counter=skipped)))
        rig.plant.poll(rig.now)
        assert rig.plant.rejected == {"counter_skipped": 1}
        assert rig.plant.held_steering_rad != 0.3
        rig.run_until(8.5)
        # E2E: the next genuine frame is also out of sequence (rejected once), then ok
        assert rig.plant.rejected["counter_skipped"] in (1, 2)
        accepted = rig.plant.summary()["applied_commands"]["steering"]
        sent = rig.controller.summary()["triggers"]["steering"]
        assert accepted >= sent - 1
        assert rig.controller.fault_reason is None
    finally:
        rig.close()


def test_plant_rejects_out_of_actuator_range_and_nan_commands_it_decodes() -> None:
    """Values the DBC can carry but the plant's actuator limits refuse, and a
    non-finite value reaching the plant's check (defence in depth)."""
    from plant_emulator.loop import PlantConfig

    rig = Rig(duration_s=8.0, plant_overrides={"steering_limit_rad": 0.5})
    try:
        rig.run_until(6.0)
        counter = _next_counter(rig, "steering")
        before = rig.plant.rejected.get("range", 0)
        rig.plant.poll(rig.now)  # what the controller sent so far
        before = rig.plant.rejected.get("range", 0)
        rig.injector.send(rig.codec.encode(SteeringCommand(steering_rad=0.9, counter=counter)))
        rig.plant.poll(rig.now)
        assert rig.plant.rejected.get("range") == before + 1
        assert isinstance(rig.plant.config, PlantConfig)
        # NaN cannot be encoded (codec refuses), so hand the check a decoded NaN
        msg = rig.codec.encode(TractionCommand(traction_n=1.0, counter=0))
        rig.plant._handle_command(TractionCommand(traction_n=float("nan"), counter=(
            rig.plant.counters.last(ID_T) + 1) % 16), msg, rig.now)
        assert rig.plant.rejected.get("nan") == 1
    finally:
        rig.close()


def test_controller_counts_bad_state_frames_and_keeps_going() -> None:
    rig = Rig(duration_s=4.0)
    try:
        rig.run_until(2.0)
        rig.injector.send(can.Message(arbitration_id=0x100, is_extended_id=False, data=b"\x00" * 5))
        rig.injector.send(can.Message(arbitration_id=0x0C8, is_extended_id=False, data=b"\x00" * 4))
        rig.step()
        assert rig.controller.rejected == {"dlc": 1}
        assert rig.controller.ignored_frames == 1  # a command frame: not the controller's input
        rig.run_until(4.5)
        assert rig.controller.finished and rig.controller.fault_reason is None
    finally:
        rig.close()
