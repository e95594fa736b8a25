"""Bad frames injected into a running HIL loop (virtual bus, simulated clock):
each is rejected and counted by the plant with its reason, and the run goes on."""
from __future__ import annotations

import can
import pytest
from hil_virtual_util import Rig

from hil.common.codec import SteeringCommand, TractionCommand
from hil.common.e2e import compute_crc
from tests.linkids import HEX_HB, ID_D, ID_HB, ID_POSE, ID_STATUS, ID_T


def _traction_raw(rig: Rig, raw: int, counter: int) -> can.Message:
    """A TractionCommand with a raw Traction value (bits 12..31), valid CRC."""
    word = (counter & 0xF) << 8 | (raw & 0xFFFFF) << 12
    data = bytearray(word.to_bytes(rig.codec.length("TractionCommand"), "little"))
    data[0] = compute_crc(ID_T, data)
    return can.Message(arbitration_id=ID_T, is_extended_id=False, data=bytes(data))


def _rejected(rig: Rig) -> dict[str, int]:
    return rig.plant.port.rejections.by_reason


def _quantised(rig: Rig, message: str, field: str, value: float) -> float:
    """What a frame carries for ``value`` (the DBC's grid)."""
    return rig.codec.signal_spec(message, field).quantise(value)


def _bad_frames(rig: Rig) -> dict[str, can.Message]:
    codec = rig.codec
    last_t = (rig.next_counter("traction") - 1) % 16
    good = codec.encode(TractionCommand(traction_n=100.0, counter=rig.next_counter("traction")))
    frames = {
        "dlc": can.Message(arbitration_id=ID_T, is_extended_id=False, data=good.data[:3]),
        "crc": can.Message(arbitration_id=ID_T, is_extended_id=False,
                           data=bytes([good.data[0] ^ 0x5A]) + bytes(good.data[1:])),
        "counter_repeated": codec.encode(TractionCommand(traction_n=100.0, counter=last_t)),
        "range": _traction_raw(rig, 500000, rig.next_counter("traction")),  # 25 kN > 20 kN
        "unknown_id": can.Message(arbitration_id=0x321, is_extended_id=False, data=b"\x00" * 8),
        "error_frame": can.Message(is_error_frame=True, arbitration_id=0x0, data=b""),
        "remote": can.Message(arbitration_id=ID_T, is_extended_id=False, is_remote_frame=True,
                              dlc=4),
        "extended": can.Message(arbitration_id=ID_T, is_extended_id=True, data=good.data),
    }
    return frames


@pytest.mark.parametrize("reason", ["dlc", "crc", "counter_repeated", "range", "unknown_id",
                                    "remote", "extended"])
def test_bad_frame_is_rejected_counted_and_the_run_goes_on(reason: str) -> None:
    rig = Rig(duration_s=8.0)
    try:
        rig.run_until(6.0)
        assert rig.plant.supervisor.state == "active"
        rig.injector.send(_bad_frames(rig)[reason])
        rig.step()
        assert _rejected(rig) == {reason: 1}
        assert rig.plant.port.rejections.total == 1
        # the bad frame changed nothing: the plant holds what the controller sent
        assert rig.plant.held_traction_n == _quantised(
            rig, "TractionCommand", "traction_n", rig.controller.held["traction"])
        assert rig.plant.held_steering_rad == _quantised(
            rig, "SteeringCommand", "steering_rad", rig.controller.held["steering"])
        rig.run_until(8.5)
        assert rig.controller.finished and rig.controller.fault_reason is None
        assert rig.controller.summary()["samples"] == 800
        # the PlantStatus frames report the rejection (saturating count on the wire)
        statuses = [rig.codec.decode(m) for m in rig.drain_injector()
                    if m.arbitration_id == ID_STATUS]
        assert statuses[-1].rejected_frames == 1
    finally:
        rig.close()


def test_an_error_frame_is_the_buss_news_not_a_rejected_frame() -> None:
    rig = Rig(duration_s=8.0)
    try:
        rig.run_until(6.0)
        rig.injector.send(_bad_frames(rig)["error_frame"])
        rig.step()
        assert _rejected(rig) == {} and rig.plant.port.error_frames == 1
        assert rig.plant.supervisor.state == "active"  # an unclassified error: no fault
        rig.run_until(8.5)
        assert rig.controller.finished and rig.controller.fault_reason is None
    finally:
        rig.close()


def test_out_of_sequence_counter_is_rejected_and_costs_no_genuine_frame() -> None:
    """E2E receiver check: a command frame whose counter steps 8..15 (a frame
    from before: replayed or reordered) is WRONGSEQUENCE (rejected, not
    applied); the reference stays, so the next genuine frame is OK: exactly
    one rejection, every genuine command applied (the old CounterMonitor also
    rejected the genuine frame after a skip)."""
    rig = Rig(duration_s=8.0)
    try:
        rig.run_until(6.0)
        skipped = (rig.next_counter("steering") + 9) % 16
        rig.injector.send(rig.codec.encode(SteeringCommand(steering_rad=0.3, counter=skipped)))
        rig.plant.link.receive(rig.now)
        assert _rejected(rig) == {"counter_wrongsequence": 1}
        assert rig.plant.held_steering_rad != 0.3
        rig.run_until(8.5)
        assert _rejected(rig) == {"counter_wrongsequence": 1}
        accepted = rig.plant.summary()["applied_commands"]["steering"]
        assert accepted == rig.controller.summary()["triggers"]["steering"]
        assert rig.controller.fault_reason is None
    finally:
        rig.close()


def test_what_the_counter_cannot_tell_a_stray_frame_within_the_loss_window() -> None:
    """A stray frame whose counter steps 2..7 looks like frames lost on the way
    (the command streams accept up to 6 lost frames: event-triggered, the
    newest value is what counts): it is applied (OKSOMELOST), and the sender's
    next two genuine frames are then out of sequence until the stream
    resynchronises. E2E detects faults, not forgeries: range, rate and
    plausibility checks (and SecOC on a real vehicle) are the defence."""
    rig = Rig(duration_s=8.0)
    try:
        rig.run_until(6.0)
        stray = (rig.next_counter("steering") + 4) % 16
        rig.injector.send(rig.codec.encode(SteeringCommand(steering_rad=0.3, counter=stray)))
        rig.plant.link.receive(rig.now)
        assert rig.plant.held_steering_rad == 0.3 and _rejected(rig) == {}
        rig.run_until(8.5)
        assert _rejected(rig) == {"counter_wrongsequence": 1}  # then adopted (resync)
        assert rig.plant.link.validity[ID_D].resyncs == 1
        assert rig.controller.fault_reason is None
    finally:
        rig.close()


def test_one_lost_command_frame_is_oksomelost_and_the_next_is_applied() -> None:
    """A command frame lost on the bus (its counter never arrives): the next one
    is OKSOMELOST, applied, and the loss is counted."""
    rig = Rig(duration_s=8.0)
    try:
        rig.run_until(6.0)
        rig.take_counter("steering")  # as if the controller's frame was lost
        rig.run_until(8.5)
        assert _rejected(rig) == {}
        validity = rig.plant.link.validity[ID_D]
        assert validity.lost_frames == 1 and validity.counts["oksomelost"] == 1
        accepted = rig.plant.summary()["applied_commands"]["steering"]
        assert accepted == rig.controller.summary()["triggers"]["steering"]
    finally:
        rig.close()


def test_plant_rejects_out_of_actuator_range_commands_it_decodes() -> None:
    """Values the DBC can carry but the plant's actuator limits refuse: rejected
    as "range", counted as an error of the command stream, not applied."""
    rig = Rig(duration_s=8.0, plant_overrides={"steering_limit_rad": 0.5})
    try:
        rig.run_until(6.0)
        rig.plant.link.receive(rig.now)  # what the controller sent so far
        # (the law's start transient asks more than 0.5 rad: those were refused too)
        before = _rejected(rig).get("range", 0)
        implausible = rig.plant.link.validity[ID_D].counts["implausible"]
        assert before == implausible
        held = rig.plant.held_steering_rad
        counter = rig.take_counter("steering")
        rig.injector.send(rig.codec.encode(SteeringCommand(steering_rad=0.9, counter=counter)))
        rig.plant.link.receive(rig.now)
        assert _rejected(rig) == {"range": before + 1}
        assert rig.plant.held_steering_rad == held
        assert rig.plant.link.validity[ID_D].counts["implausible"] == implausible + 1
    finally:
        rig.close()


def test_a_burst_of_corrupt_commands_is_a_safe_state() -> None:
    """More corrupt frames of a command stream than its E2E window tolerates
    (3 in 10): the command stream is invalid, the plant latches its safe state
    (fault command_invalid): it will not follow a controller whose frames it
    cannot trust."""
    rig = Rig(duration_s=8.0)
    try:
        rig.run_until(6.0)
        good = rig.codec.encode(TractionCommand(traction_n=100.0, counter=0))
        corrupt = can.Message(arbitration_id=ID_T, is_extended_id=False,
                              data=bytes([good.data[0] ^ 0x5A]) + bytes(good.data[1:]))
        for _ in range(2):
            rig.injector.send(corrupt)
        rig.step()
        assert rig.plant.supervisor.state == "active"
        rig.injector.send(corrupt)
        rig.step()
        sup = rig.plant.supervisor
        assert (sup.state, sup.fault) == ("safe", "command_invalid")
        assert rig.plant.applied_traction_n <= 0.0
    finally:
        rig.close()


def test_controller_counts_bad_state_frames_and_keeps_going() -> None:
    rig = Rig(duration_s=4.0)
    try:
        rig.run_until(2.0)
        rig.injector.send(can.Message(arbitration_id=ID_POSE, is_extended_id=False,
                                      data=b"\x00" * 5))
        rig.injector.send(can.Message(arbitration_id=ID_T, is_extended_id=False, data=b"\x00" * 4))
        rig.step()
        assert rig.controller.port.rejections.by_reason == {"dlc": 1}
        assert rig.controller.ignored_frames == 1  # a command frame: not the controller's input
        rig.run_until(4.5)
        assert rig.controller.finished and rig.controller.fault_reason is None
    finally:
        rig.close()


def test_a_flood_of_foreign_ids_keeps_the_nodes_summaries_bounded() -> None:
    """20,000 extended IDs during a run: every node counts its matrix exactly,
    the foreign IDs in one bucket; the run goes on."""
    import json

    from hil.common.idcounts import DEFAULT_SPARE

    rig = Rig(duration_s=8.0)
    try:
        rig.run_until(2.0)
        for k in range(20_000):
            rig.injector.send(can.Message(arbitration_id=0x100000 + k, is_extended_id=True,
                                          data=b""))
        rig.run_until(3.0)
        assert rig.plant.supervisor.state == "active" and rig.controller.mode == "running"
        plant = rig.plant.summary()
        assert plant["frames_received_other"]["frames"] == 20_000 - DEFAULT_SPARE
        assert len(plant["frames_received"]) <= DEFAULT_SPARE + len(rig.codec.message_names)
        assert plant["frames_received"][HEX_HB] == rig.controller.port.sent[ID_HB]
        assert len(json.dumps(plant)) < 20_000
        assert len(json.dumps(rig.controller.summary())) < 20_000
    finally:
        rig.close()
