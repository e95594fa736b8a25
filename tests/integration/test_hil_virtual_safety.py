"""Safe state, controller faults, stop sequence and arming on the virtual bus
(simulated clock, so every deadline is exact)."""
from __future__ import annotations

import itertools
import math

import can
import pytest
from hil_virtual_util import STEP_S, Rig

from hil.common.codec import ControllerHeartbeat, SteeringCommand, TractionCommand
from hil.link.safety import ArmingRefused
from tests.linkids import HEARTBEAT_PERIOD_S, ID_D, ID_HB, ID_STATUS, ID_T

HEARTBEAT_TIMEOUT_S = HEARTBEAT_PERIOD_S * 3  # 3 missed periods of the DBC's heartbeat


def test_heartbeat_loss_latches_the_safe_state_within_the_deadline() -> None:
    rig = Rig(duration_s=20.0)
    try:
        rig.run_until(5.0)
        last_heartbeat = rig.plant.supervisor.last_heartbeat_s
        assert rig.plant.supervisor.state == "active"
        speed_before = rig.plant.state[3]
        steering_held = rig.plant.held_steering_rad
        assert speed_before > 1.0
        # the controller dies (no more frames at all)
        rig.run_until(last_heartbeat + HEARTBEAT_TIMEOUT_S, controller_alive=False)
        assert rig.plant.supervisor.state == "active"  # not yet: 3 periods not exceeded
        rig.run_until(last_heartbeat + HEARTBEAT_TIMEOUT_S + 2 * STEP_S, controller_alive=False)
        sup = rig.plant.supervisor
        assert (sup.state, sup.fault) == ("safe", "heartbeat_lost")
        entered = sup.transitions[-1][0]
        assert entered - last_heartbeat <= HEARTBEAT_TIMEOUT_S + STEP_S + 1e-9
        assert entered - last_heartbeat > HEARTBEAT_TIMEOUT_S
        # braking ramp, bounded; steering held; vehicle comes to a stop
        brake = rig.plant.config.safe.brake_force_n
        rig.run_until(20.0, controller_alive=False)
        assert rig.plant.state[3] == 0.0
        assert rig.plant.applied_traction_n == 0.0  # stopped: no more braking force
        assert rig.plant.applied_steering_rad == steering_held
        assert brake > 0
    finally:
        rig.close()


def test_safe_state_braking_is_bounded_and_ramped() -> None:
    rig = Rig(with_controller=False, initial_state=(0.0, 0.0, 0.0, 10.0, 0.0, 0.0))
    try:
        forces = []
        rig.run_until(0.301)
        assert rig.plant.supervisor.state == "waiting"
        for _ in range(8000):  # 10 m/s at <= 3 kN (+ rolling resistance): ~5 s
            rig.step()
            forces.append(rig.plant.applied_traction_n)
        assert rig.plant.supervisor.fault == "never_armed"
        brake = rig.plant.config.safe.brake_force_n
        ramp = rig.plant.config.safe.brake_rate_nps * STEP_S
        assert min(forces) >= -brake - 1e-9
        # ramped while braking (the last step, to 0 N at standstill, excepted)
        moving = [(a, b) for a, b in itertools.pairwise(forces) if b != 0.0]
        assert moving and max(abs(b - a) for a, b in moving) <= ramp + 1e-9
        assert -brake in forces  # reached the bounded braking force
        assert forces[-1] == 0.0 and rig.plant.state[3] == 0.0  # stopped
    finally:
        rig.close()


def test_never_started_controller_leads_to_the_safe_state() -> None:
    rig = Rig(with_controller=False, initial_state=(0.0, 0.0, 0.0, 8.0, 0.0, 0.0))
    try:
        rig.run_until(HEARTBEAT_TIMEOUT_S)
        assert rig.plant.supervisor.state == "waiting"
        rig.run_until(HEARTBEAT_TIMEOUT_S + 2 * STEP_S)
        sup = rig.plant.supervisor
        assert (sup.state, sup.fault) == ("safe", "never_armed")
        assert sup.transitions[-1][0] <= HEARTBEAT_TIMEOUT_S + STEP_S + 1e-9
        # commands without a heartbeat are ignored and counted
        rig.run_until(10.0)
        assert rig.plant.state[3] == 0.0
        statuses = [rig.codec.decode(m) for m in rig.drain_injector()
                    if m.arbitration_id == ID_STATUS]
        assert statuses[-1].safe_state and statuses[-1].fault == "never_armed"
    finally:
        rig.close()


def _heartbeat(rig: Rig, mode: str, armed: bool, counter: int) -> can.Message:
    return rig.codec.encode(ControllerHeartbeat(mode=mode, armed=armed, trigger_mode="event",
                                                counter=counter))


def test_safe_state_is_latched_until_the_controller_re_arms() -> None:
    rig = Rig(with_controller=False)
    try:
        counter = 0
        rig.injector.send(_heartbeat(rig, "running", True, counter))
        rig.step()
        assert rig.plant.supervisor.state == "arming"
        rig.injector.send(rig.codec.encode(TractionCommand(traction_n=0.0, counter=0)))
        rig.injector.send(rig.codec.encode(SteeringCommand(steering_rad=0.0, counter=0)))
        rig.step()
        assert rig.plant.supervisor.state == "active"
        rig.run_until(0.5)  # heartbeat lost
        assert rig.plant.supervisor.fault == "heartbeat_lost"
        # heartbeats come back, still "running": no silent resume
        for _ in range(5):
            counter = (counter + 1) % 16
            rig.injector.send(_heartbeat(rig, "running", True, counter))
            rig.run_until(rig.now + 0.1)
        assert rig.plant.supervisor.state == "safe"
        # re-arm: idle, then running, then a fresh command per channel
        counter = (counter + 1) % 16
        rig.injector.send(_heartbeat(rig, "idle", False, counter))
        rig.step()
        assert rig.plant.supervisor.state == "safe"
        counter = (counter + 1) % 16
        rig.injector.send(_heartbeat(rig, "running", True, counter))
        rig.step()
        assert (rig.plant.supervisor.state, rig.plant.supervisor.fault) == ("arming", "none")
        rig.injector.send(rig.codec.encode(TractionCommand(traction_n=100.0, counter=0)))
        rig.injector.send(rig.codec.encode(SteeringCommand(steering_rad=0.01, counter=0)))
        rig.step()
        assert (rig.plant.supervisor.state, rig.plant.supervisor.fault) == ("active", "none")
        assert (rig.plant.applied_traction_n, rig.plant.applied_steering_rad) == (100.0, 0.01)
    finally:
        rig.close()


def test_controller_state_timeout_stops_commanding_and_does_not_resume() -> None:
    rig = Rig(duration_s=20.0)
    try:
        rig.run_until(3.0)
        sent_before = dict(rig.controller.port.sent)
        last_sample = rig.controller.last_sample_now_s
        rig.run_until(last_sample + 0.05, plant_alive=False)
        assert rig.controller.mode == "running"
        rig.run_until(last_sample + 0.05 + 2 * STEP_S, plant_alive=False)
        assert (rig.controller.mode, rig.controller.fault_reason) == ("fault", "state_timeout")
        neutral = rig.triggers("neutral")
        assert len(neutral) == 1 and neutral[0][2] == 0.0
        commands_at_fault = (rig.controller.port.sent.get(ID_T, 0),
                             rig.controller.port.sent.get(ID_D, 0))
        assert commands_at_fault[0] <= sent_before.get(ID_T, 0) + 1
        # the plant comes back: the controller stays in fault, sends no command
        rig.run_until(6.0)
        assert rig.controller.mode == "fault"
        assert (rig.controller.port.sent.get(ID_T, 0), rig.controller.port.sent.get(ID_D, 0)) == \
            commands_at_fault
        # the plant saw the fault heartbeat: safe state, not a silent resume
        assert (rig.plant.supervisor.state, rig.plant.supervisor.fault) == \
            ("safe", "controller_fault")
        hb = [rig.codec.decode(m) for m in rig.drain_injector() if m.arbitration_id == ID_HB]
        assert hb[-1].mode == "fault" and not hb[-1].armed
    finally:
        rig.close()


def _next_sample(rig: Rig) -> tuple[int, dict[str, float]]:
    """The counter and values of the sample the plant sends next (its true state)."""
    x, y, psi, u, v, r = rig.plant.state
    return rig.plant.link.sample_counter.peek, {"x_m": x, "y_m": y, "psi_rad": psi, "u_mps": u,
                                                    "v_mps": v, "r_radps": r}


def _forge(rig: Rig, counter: int, values: dict[str, float]) -> None:
    for msg in rig.state_frames(counter, **values):
        rig.injector.send(msg)


@pytest.mark.parametrize("case, reason, count", [
    ("next_counter_plus_0p9m", "position_jump", 1),  # issue 9, item 3
    # counter +15: refused per message (pose and motion) before any pairing
    ("counter_plus_15_plus_10m", "counter_wrongsequence", 2),  # issue 9, item 3
    ("heading", "heading_jump", 1), ("yaw_rate", "heading_jump", 1),
    ("speed", "position_jump", 1)])
def test_one_forged_state_sample_never_reaches_the_law(case: str, reason: str,
                                                        count: int) -> None:
    """A forged sample with a valid CRC, just before the plant's own: skipped
    and counted, the law is not stepped with it, nothing is commanded from it;
    the run goes on (one bad sample is not a fault) and the plant's genuine
    samples are delivered again at once."""
    rig = Rig(duration_s=20.0)
    try:
        rig.run_until(2.0)
        ctrl = rig.controller
        counter, values = _next_sample(rig)
        if case == "next_counter_plus_0p9m":
            values["x_m"] += 0.9
        elif case == "counter_plus_15_plus_10m":
            counter = (counter + 14) % 16  # +15 from the last sample the controller saw
            values["x_m"] += 10.0
        elif case == "heading":
            values["psi_rad"] += 0.05
        elif case == "yaw_rate":
            values["r_radps"] += 1.0  # the heading it integrates to does not follow
        elif case == "speed":
            values["u_mps"] += 2.0
        samples_before = ctrl.samples_recorded
        triggers_before = len(rig.triggers())
        rejected_before = ctrl.assembler.rejected.get(reason, 0)
        _forge(rig, counter, values)
        rig.step()  # the controller sees the forged sample, then the plant's own
        assert ctrl.assembler.rejected.get(reason, 0) == rejected_before + count
        assert ctrl.mode == "running" and ctrl.fault_reason is None
        # the law stepped at most once (the genuine sample, when it could be delivered)
        assert ctrl.samples_recorded - samples_before <= 1
        for row in rig.record.samples[samples_before:]:
            assert abs(row[2] - rig.plant.state[0]) < 0.05  # x: genuine, not forged
        assert all(e[0] <= rig.record.samples[-1][0] for e in rig.triggers()[triggers_before:])
        rig.run_until(3.0)
        assert ctrl.mode == "running"
        assert ctrl.samples_recorded - samples_before >= 95  # delivered again
    finally:
        rig.close()


def test_a_stream_of_implausible_samples_is_a_latched_fault() -> None:
    """A forged sample costs two errors in the state stream's E2E window (it,
    and the plant's next sample judged against it); the window (10 samples)
    tolerates 2: the second forged sample within it makes the stream invalid,
    the controller faults, sends its one neutral command and nothing more."""
    rig = Rig(duration_s=20.0)
    try:
        rig.run_until(2.0)
        ctrl = rig.controller
        window = ctrl.assembler.samples
        for forged in range(2):
            counter, values = _next_sample(rig)
            values["x_m"] += 0.5
            _forge(rig, counter, values)
            rig.run_until(rig.now + 0.02)  # the forged sample and two genuine ones
            if forged == 0:
                assert ctrl.mode == "running"
                assert window.counts["implausible"] == 2
        assert (ctrl.mode, ctrl.fault_reason) == ("fault", "state_invalid")
        assert window.counts["implausible"] == 4  # each forged sample and the one after it
        sent_at_fault = dict(ctrl.port.sent)
        assert rig.triggers("neutral")[-1][2] == 0.0
        rig.run_until(4.0)
        assert ctrl.mode == "fault"
        assert ctrl.port.sent.get(ID_T) == sent_at_fault.get(ID_T)
        assert ctrl.port.sent.get(ID_D) == sent_at_fault.get(ID_D)
    finally:
        rig.close()


def test_a_repeated_state_sample_is_not_new_data() -> None:
    """A replayed sample (same counter): REPEATED, dropped without a fault; a
    stuck plant (no new counter at all) ends in the state timeout."""
    rig = Rig(duration_s=20.0)
    try:
        rig.run_until(2.0)
        ctrl = rig.controller
        last = ctrl.assembler.samples.reference_counter
        x, y, psi, u, v, r = rig.record.samples[-1][2:8]
        _forge(rig, last, {"x_m": x, "y_m": y, "psi_rad": psi, "u_mps": u, "v_mps": v,
                           "r_radps": r})
        rig.step()
        assert ctrl.assembler.rejected.get("counter_repeated", 0) == 2  # pose and motion
        assert ctrl.mode == "running"
    finally:
        rig.close()


def test_plant_safe_state_seen_in_status_faults_the_controller() -> None:
    rig = Rig(duration_s=20.0)
    try:
        rig.run_until(2.0)
        # the plant latches (e.g. it missed heartbeats on its side)
        rig.plant.supervisor._enter(rig.now, "safe", "heartbeat_lost")
        rig.run_until(2.3)
        assert rig.controller.fault_reason == "plant_safe_state:heartbeat_lost"
    finally:
        rig.close()


def test_stop_sequence_neutral_command_then_stopping_heartbeats() -> None:
    rig = Rig(duration_s=20.0)
    try:
        rig.run_until(3.0)
        rig.drain_injector()
        rig.controller.stop(rig.now, "test")
        frames = rig.drain_injector()
        assert [m.arbitration_id for m in frames][:2] == [ID_T, ID_HB]
        assert rig.codec.decode(frames[0]).traction_n == 0.0
        assert rig.codec.decode(frames[1]).mode == "stopping"
        rig.run_until(3.5)
        assert rig.controller.finished
        assert (rig.plant.supervisor.state, rig.plant.supervisor.fault) == \
            ("safe", "controller_stopping")
        assert rig.plant.held_traction_n is None  # cleared: nothing is held for a re-arm
        assert rig.plant.applied_traction_n <= 0.0
    finally:
        rig.close()


class _FakeBus:
    """Looks like a socketcan bus on can0 to the arming rule; never sends."""

    channel = "can0"

    def __init__(self) -> None:
        self.sent = []

    def send(self, msg, timeout=None):  # pragma: no cover - must never be reached
        self.sent.append(msg)


def test_arming_refused_on_a_non_test_bus_without_arm() -> None:
    from controller_app.law import make_controller
    from controller_app.law.reference import get_scenario
    from controller_app.loop import ControllerNode
    from hil.common.codec import Codec

    scenario = get_scenario("round")
    bus = _FakeBus()
    with pytest.raises(ArmingRefused, match="--arm"):
        ControllerNode(bus, Codec(), make_controller("et-acc"), scenario.reference,
                       bus_interface="socketcan", bus_channel="can0")
    assert bus.sent == []
    for interface, channel in (("socketcan", "vcan0"), ("virtual", "anything")):
        ControllerNode(bus, Codec(), make_controller("et-acc"), scenario.reference,
                       bus_interface=interface, bus_channel=channel)
    # armed on a bus that may reach a vehicle: only with a SecOC key
    with pytest.raises(ArmingRefused, match="SecOC key"):
        ControllerNode(bus, Codec(), make_controller("et-acc"), scenario.reference,
                       bus_interface="pcan", bus_channel="PCAN_USBBUS1", arm=True)
    from controller_app.loop import ControllerConfig
    from hil.common.secoc import SecOcKey

    ControllerNode(bus, Codec(), make_controller("et-acc"), scenario.reference,
                   config=ControllerConfig(secoc_key=SecOcKey.generate()),
                   bus_interface="pcan", bus_channel="PCAN_USBBUS1", arm=True)
    assert bus.sent == []


def test_cli_refuses_to_arm_on_a_non_test_bus(tmp_path, capsys) -> None:
    from hil.cli import main

    assert main(["run", "--interface", "socketcan", "--channel", "can0",
                 "--out", str(tmp_path / "run")]) == 3
    assert "--arm" in capsys.readouterr().err
    assert main(["controller", "--interface", "socketcan", "--channel", "can0",
                 "--out", str(tmp_path / "c")]) == 3
    assert not (tmp_path / "run").exists()


def test_heartbeat_through_send_periodic_cycles_counters_and_follows_mode() -> None:
    """--heartbeat-bcm: 16 frames (counter 0..15) handed to bus.send_periodic
    (the kernel's BCM on socketcan; python-can's thread on the virtual bus)."""
    import time as _time
    import uuid

    from controller_app.law import make_controller
    from controller_app.law.reference import get_scenario
    from controller_app.loop import ControllerConfig, ControllerNode
    from hil.common.codec import Codec

    codec = Codec()
    channel = f"bcm-{uuid.uuid4().hex[:8]}"
    bus = can.Bus(interface="virtual", channel=channel)
    listener = can.Bus(interface="virtual", channel=channel)
    scenario = get_scenario("round")
    node = ControllerNode(bus, codec, make_controller("et-acc"), scenario.reference,
                          config=ControllerConfig.from_codec(codec, heartbeat_period_s=0.02),
                          heartbeat_bcm=True)
    try:
        node.tick(0.0)
        deadline = _time.monotonic() + 5.0
        frames = []
        while len(frames) < 4 and _time.monotonic() < deadline:
            msg = listener.recv(timeout=0.1)
            if msg is not None:
                frames.append(codec.decode(msg))
        assert len(frames) >= 4
        assert all(f.mode == "idle" and not f.armed for f in frames)
        counters = [f.counter for f in frames]
        assert all((b - a) % 16 == 1 for a, b in itertools.pairwise(counters))
        node.stop(0.05, "test")  # mode change: modify_data
        seen_stopping = False
        deadline = _time.monotonic() + 5.0
        while not seen_stopping and _time.monotonic() < deadline:
            msg = listener.recv(timeout=0.1)
            seen_stopping = msg is not None and codec.decode(msg).mode == "stopping"
        assert seen_stopping
        assert node.summary()["heartbeat_sender"].startswith("bcm")
    finally:
        node.stop_bcm()
        bus.shutdown()
        listener.shutdown()


# ------------------------------------------------ safe state: no energy added
def _hold_20kn_then_silence(rig: Rig, t_inject_s: float = 1.99, t_silence_s: float = 2.0) -> None:
    """Issue 9, item 1: a valid 20 kN traction command (the controller's next
    counter) is held when the controller goes silent at t_silence_s."""
    rig.run_until(t_inject_s)
    counter = rig.take_counter("traction")
    rig.injector.send(rig.codec.encode(TractionCommand(traction_n=20000.0, counter=counter)))
    rig.run_until(t_silence_s)
    assert rig.plant.held_traction_n == 20000.0


def _offline_safe_stop(state, traction_n: float, steering_rad: float, safe, dt_s: float,
                       n_steps: int):
    """The safe state integrated without the bus: model (5) under
    safe_traction_n / safe_steering_rad, from a state and the T, δ applied in
    the step that led to it. Returns the n_steps states that follow."""
    from plant_emulator.loop import standstill
    from plant_emulator.model import VehicleParams, rk4_advance
    from plant_emulator.safety import safe_steering_rad, safe_traction_n

    params = VehicleParams()
    traction, steering = traction_n, steering_rad
    states = []
    for _ in range(n_steps):
        traction = safe_traction_n(traction, state[3], dt_s, safe)
        steering = safe_steering_rad(steering, dt_s, safe)
        new_state = rk4_advance(state, traction, steering, dt_s, 1, params)
        state = standstill(state) if new_state[3] < 0.0 else new_state
        states.append(state)
    return states


def test_safe_state_removes_propulsion_at_once_after_a_held_20kn() -> None:
    """Controller silent at t = 2 s while T = 20 kN is held: from the safe-state
    entry on T <= 0 at every step, the stop is exactly the offline safe stop
    from the state at entry, and it is no longer than the bounded brake allows
    from the entry speed. (Figure: 1.50 m travelled after t = 2 s, all of it
    under the held 20 kN before the heartbeat timeout, the start transient
    sliding the vehicle; standstill at the entry, 2.202 s. Before the safe
    state removed propulsion: 120.6 m and 12.1 s.)"""
    rig = Rig(duration_s=30.0)
    try:
        _hold_20kn_then_silence(rig)
        x_silence, y_silence = rig.plant.state[0], rig.plant.state[1]
        last_heartbeat = rig.plant.supervisor.last_heartbeat_s
        # until the heartbeat timeout the held 20 kN still acts (no fault yet)
        while rig.plant.supervisor.state != "safe":
            rig.step(controller_alive=False)
            assert rig.now <= last_heartbeat + HEARTBEAT_TIMEOUT_S + 2 * STEP_S
        assert rig.plant.supervisor.fault == "heartbeat_lost"
        # the step that entered the safe state already applied T <= 0
        assert rig.plant.applied_traction_n <= 0.0
        entry = (rig.plant.state, rig.plant.applied_traction_n, rig.plant.applied_steering_rad)
        path, tractions = [rig.plant.state], [rig.plant.applied_traction_n]
        while rig.plant.state[3] > 0.0:
            rig.step(controller_alive=False)
            path.append(rig.plant.state)
            tractions.append(rig.plant.applied_traction_n)
            assert rig.now < 10.0
        assert max(tractions) <= 0.0  # no positive propulsion once entered
        assert min(tractions) >= -rig.plant.config.safe.brake_force_n
        # the bus run equals the offline safe stop, step for step
        assert path[1:] == _offline_safe_stop(*entry, rig.plant.config.safe, STEP_S,
                                              len(path) - 1)
        # the brake: F = brake_force_n after a ramp of F / brake_rate_nps, at most;
        # from the entry speed V (u and v: the tyres take the lateral part down far
        # faster than the brake takes u) it stops within ramp + V·m/F, after at most
        # V·ramp + V²·m/(2F)
        safe, mass = rig.plant.config.safe, rig.plant.params.mass_kg
        entry_s = rig.now - (len(path) - 1) * STEP_S
        speed = math.hypot(entry[0][3], entry[0][4])
        ramp_s = safe.brake_force_n / safe.brake_rate_nps
        stop_travel = math.dist(entry[0][:2], path[-1][:2])
        assert stop_travel <= speed * ramp_s + speed**2 * mass / (2 * safe.brake_force_n), \
            (stop_travel, speed)
        assert rig.now - entry_s <= ramp_s + speed * mass / safe.brake_force_n + STEP_S
        # the figure (docs/reliability.md): from the silence to the standstill
        travel = math.dist((x_silence, y_silence), path[-1][:2])
        assert travel < 2.0 and rig.now < 3.0, (travel, rig.now)  # before the rule: 120.6 m
    finally:
        rig.close()


def test_safe_state_stop_does_not_depend_on_the_held_traction() -> None:
    """The worst held command: any T >= 0 held at the fault (+20 kN, the DBC
    maximum, with δ at its ±1 rad limit) gives exactly the same stop as T = 0:
    the held value cannot push the vehicle once the safe state is entered."""
    from hil.link.supervision import SAFE

    paths = []
    for held_traction in (0.0, 948.0, 20000.0):
        rig = Rig(with_controller=False, initial_state=(0.0, 0.0, 0.0, 20.0, 0.0, 0.0))
        try:
            plant = rig.plant
            plant.supervisor._enter(0.0, SAFE, "heartbeat_lost")
            plant.applied_traction_n, plant.applied_steering_rad = held_traction, 1.0
            path = []
            while plant.state[3] > 0.0 and rig.now < 30.0:
                rig.step()
                assert plant.applied_traction_n <= 0.0
                path.append(plant.state)
            paths.append(path)
        finally:
            rig.close()
    assert paths[0] == paths[1] == paths[2]


def test_rearm_applies_nothing_from_before_the_fault() -> None:
    """Issue 9, item 2: after the 20 kN fault and the stop, an idle -> running
    heartbeat edge with no new command applies nothing (the 20 kN is gone); the
    first fresh command on each channel -- counter 0, as a restarted controller
    sends it -- is accepted and applied."""
    rig = Rig(duration_s=30.0)
    try:
        _hold_20kn_then_silence(rig)
        rig.run_until(5.0, controller_alive=False)
        assert rig.plant.state[3] == 0.0 and rig.plant.held_traction_n is None
        x_stop = rig.plant.state[:2]
        # the heartbeat timed out: its counter is forgotten, any counter is INITIAL
        assert rig.plant.link.validity[ID_HB].reference_counter is None
        counter = 0
        rig.injector.send(_heartbeat(rig, "idle", False, counter))
        rig.step(controller_alive=False)
        rig.injector.send(_heartbeat(rig, "running", True, (counter + 1) % 16))
        rig.run_until(5.2, controller_alive=False)
        assert rig.plant.supervisor.state == "arming"
        assert rig.plant.applied_traction_n <= 0.0 and rig.plant.state[3] == 0.0
        assert rig.plant.state[:2] == x_stop  # nothing moved it
        rejected_before = rig.plant.port.rejections.total
        rig.injector.send(rig.codec.encode(TractionCommand(traction_n=500.0, counter=0)))
        rig.step(controller_alive=False)
        assert rig.plant.supervisor.state == "arming"  # steering not fresh yet
        assert rig.plant.applied_traction_n <= 0.0
        rig.injector.send(rig.codec.encode(SteeringCommand(steering_rad=0.0, counter=0)))
        rig.step(controller_alive=False)
        assert rig.plant.supervisor.state == "active"
        assert rig.plant.applied_traction_n == 500.0
        assert rig.plant.port.rejections.total == rejected_before  # counter 0 accepted
    finally:
        rig.close()


def test_restarted_controller_re_arms_and_commands_again() -> None:
    """A controller process dies and a new one starts on the same bus: the
    plant latches its safe state, the new controller's idle -> running
    heartbeats and its counter-0 commands re-arm it without a rejection, and
    the vehicle is commanded by the new controller's values only."""
    from controller_app.law import make_controller
    from controller_app.loop import ControllerConfig, ControllerNode

    rig = Rig(duration_s=30.0)
    try:
        rig.run_until(3.0)
        rig.run_until(4.0, controller_alive=False)
        assert (rig.plant.supervisor.state, rig.plant.supervisor.fault) == \
            ("safe", "heartbeat_lost")
        rig.controller = ControllerNode(
            rig._bus(), rig.codec, make_controller("et-acc"), rig.scenario.reference,
            config=ControllerConfig.from_codec(rig.codec, duration_s=10.0), sink=rig.sink,
            initial_psi_rad=rig.plant.state[2])
        rejected_before = dict(rig.plant.port.rejections.by_reason)
        rig.run_until(6.0)
        assert rig.plant.supervisor.state == "active"
        assert rig.plant.port.rejections.by_reason == rejected_before
        new_traction = [c[2] for c in rig.applied if c[0] >= 4.0 and c[1] == "traction"]
        sent = [rig.codec.signal_spec("TractionCommand", "traction_n").quantise(e[2])
                for e in rig.controller.record.triggers if e[1] == "traction"]
        assert new_traction == sent
    finally:
        rig.close()
