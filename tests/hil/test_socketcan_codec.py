"""The DBC codec through the kernel: CAN_RAW sockets on vcan0 with filters.

Every frame of the CAN matrix is encoded, sent by one socket, received by
others whose kernel-side CAN_RAW filters select by ID (standard vs
extended too), and decoded: the bytes arrive unchanged and decode to the
same NamedTuple as in-process. A frame with a broken CRC passes the kernel
(it checks no E2E) and is refused by the codec.
"""
from __future__ import annotations

import itertools
import statistics

import can
import pytest

from hil.common.codec import (
    Codec,
    ControllerHeartbeat,
    CounterMonitor,
    FrameError,
    PlantMotion,
    PlantPose,
    PlantStatus,
    SteeringCommand,
    TractionCommand,
)

pytestmark = pytest.mark.hil

RECV_TIMEOUT_S = 2.0  # generous: the VM is slow; nothing here measures time
QUIET_S = 0.3  # how long "nothing more arrives" is watched


@pytest.fixture(scope="module")
def codec() -> Codec:
    return Codec()


def sample_frames():
    return [
        TractionCommand(traction_n=812.5, counter=3),
        TractionCommand(traction_n=-1500.0, counter=4),
        SteeringCommand(steering_rad=-0.0421, counter=9),
        ControllerHeartbeat(mode="running", armed=True, trigger_mode="event", counter=15),
        PlantPose(x_m=12.34, y_m=-5.6, counter=7),
        PlantMotion(psi_rad=3.0, u_mps=9.87, v_mps=-0.12, r_radps=0.25, counter=7),
        PlantStatus(safe_state=False, supervision="active", fault="none", rejected_frames=2,
                    overruns=1, counter=0),
    ]


def drain(bus: can.BusABC) -> list[can.Message]:
    got = []
    while (msg := bus.recv(timeout=QUIET_S)) is not None:
        got.append(msg)
    return got


def std_filter(frame_id: int) -> dict:
    return {"can_id": frame_id, "can_mask": 0x7FF, "extended": False}


def test_codec_round_trip_through_kernel_with_raw_filters(socketcan_bus_factory, codec):
    command_ids = [codec.frame_id("TractionCommand"), codec.frame_id("SteeringCommand")]
    state_ids = [codec.frame_id("PlantPose"), codec.frame_id("PlantMotion")]
    everything = socketcan_bus_factory()  # no filter: sees all
    commands_only = socketcan_bus_factory(can_filters=[std_filter(i) for i in command_ids])
    state_only = socketcan_bus_factory(can_filters=[std_filter(i) for i in state_ids])
    sender = socketcan_bus_factory()

    frames = sample_frames()
    sent = [codec.encode(frame) for frame in frames]
    foreign = can.Message(arbitration_id=0x123, data=b"\x01\x02", is_extended_id=False)
    # an extended-ID frame whose low bits equal TractionCommand's ID: the
    # filter's "extended": False (CAN_EFF_FLAG in the mask) keeps it out
    extended_alias = can.Message(arbitration_id=command_ids[0], data=bytes(8),
                                 is_extended_id=True)
    for msg in [*sent, foreign, extended_alias]:
        sender.send(msg, timeout=RECV_TIMEOUT_S)

    all_received = drain(everything)
    assert [m.arbitration_id for m in all_received] == (
        [m.arbitration_id for m in sent] + [0x123, command_ids[0]])
    for tx, rx, frame in zip(sent, all_received, frames):
        assert bytes(rx.data) == bytes(tx.data) and rx.dlc == tx.dlc
        assert not rx.is_extended_id
        assert codec.decode(rx) == codec.decode(tx)
        # the wire value is the DBC-quantised value of what was encoded
        assert type(codec.decode(rx)) is type(frame)
        assert codec.decode(rx).counter == frame.counter
    with pytest.raises(FrameError) as unknown:
        codec.decode(all_received[-2])
    assert unknown.value.reason == "unknown_id"
    with pytest.raises(FrameError) as extended:
        codec.decode(all_received[-1])
    assert extended.value.reason == "extended"

    got_commands = drain(commands_only)
    assert [m.arbitration_id for m in got_commands] == [
        m.arbitration_id for m in sent if m.arbitration_id in command_ids]
    assert [codec.decode(m) for m in got_commands] == [
        codec.decode(m) for m in sent if m.arbitration_id in command_ids]
    assert all(not m.is_extended_id for m in got_commands)

    got_state = drain(state_only)
    pose, motion = (codec.decode(m) for m in got_state)
    assert isinstance(pose, PlantPose) and isinstance(motion, PlantMotion)
    assert pose.counter == motion.counter  # the pair of one sample
    assert pose.x_m == pytest.approx(12.34, abs=codec.signal_spec("PlantPose", "x_m").scale)
    assert motion.psi_rad == pytest.approx(
        3.0, abs=codec.signal_spec("PlantMotion", "psi_rad").scale)


def test_corrupted_crc_passes_the_kernel_and_is_refused_by_the_codec(socketcan_bus_factory, codec):
    traction_id = codec.frame_id("TractionCommand")
    receiver = socketcan_bus_factory(can_filters=[std_filter(traction_id)])
    sender = socketcan_bus_factory()
    good = codec.encode(TractionCommand(traction_n=100.0, counter=1))
    bad = bytearray(good.data)
    bad[0] ^= 0xFF
    sender.send(can.Message(arbitration_id=traction_id, data=bytes(bad), is_extended_id=False))
    short = can.Message(arbitration_id=traction_id, data=bytes(good.data[:-1]),
                        is_extended_id=False)
    sender.send(short)
    received = drain(receiver)
    assert len(received) == 2
    reasons = []
    for msg in received:
        with pytest.raises(FrameError) as err:
            codec.decode(msg)
        reasons.append(err.value.reason)
    assert reasons == ["crc", "dlc"]


def test_kernel_loopback_of_own_frames_only_when_asked(socketcan_bus_factory, codec):
    quiet = socketcan_bus_factory(receive_own_messages=False)
    echoing = socketcan_bus_factory(receive_own_messages=True)
    msg = codec.encode(SteeringCommand(steering_rad=0.01, counter=2))
    quiet.send(msg)
    echoing.send(msg)
    assert [bytes(m.data) for m in drain(echoing)] == [bytes(msg.data)] * 2
    # quiet sees echoing's frame, but not its own
    assert [bytes(m.data) for m in drain(quiet)] == [bytes(msg.data)]


def test_broadcast_manager_cycles_e2e_counters(socketcan_bus_factory, codec):
    """The kernel's broadcast manager (python-can send_periodic on socketcan)
    sends a cyclic frame with a stepping alive counter: a sequence of 16
    frames (counters 0..15) that the BCM sends in turn, so receivers'
    E2E counter checks see "ok" and not "repeated"."""
    heartbeat_id = codec.frame_id("ControllerHeartbeat")
    receiver = socketcan_bus_factory(can_filters=[std_filter(heartbeat_id)])
    sender = socketcan_bus_factory()
    period_s = codec.cycle_time_s("ControllerHeartbeat") / 10  # 100 Hz, quicker test
    frames = [codec.encode(ControllerHeartbeat(mode="idle", armed=False,
                                               trigger_mode="periodic", counter=c))
              for c in range(16)]
    task = sender.send_periodic(frames, period_s)
    try:
        assert type(task).__module__.startswith("can.interfaces.socketcan"), type(task)
        received = [receiver.recv(timeout=RECV_TIMEOUT_S) for _ in range(40)]
    finally:
        task.stop()
    assert all(m is not None for m in received)
    monitor = CounterMonitor()
    verdicts = [monitor.check(m.arbitration_id, codec.decode(m).counter) for m in received]
    assert verdicts[0] == "first"
    assert set(verdicts[1:]) == {"ok"}, verdicts
    gaps_ms = [1000 * (b.timestamp - a.timestamp) for a, b in itertools.pairwise(received)]
    print(f"BCM period {1000 * period_s:.1f} ms: median receive gap "
          f"{statistics.median(gaps_ms):.2f} ms (max {max(gaps_ms):.2f} ms) "
          f"over {len(gaps_ms)} gaps")
    drain(receiver)  # whatever was in flight when stop() ran
    assert receiver.recv(timeout=QUIET_S) is None  # stopped in the kernel
