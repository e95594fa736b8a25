"""Safe state, controller faults, stop sequence and arming on the virtual bus
(simulated clock, so every deadline is exact)."""
from __future__ import annotations

import math

import can
import pytest

from controller_app.safety import ArmingRefused
from hil_common.codec import ControllerHeartbeat
from hil_virtual_util import STEP_S, Rig

HEARTBEAT_TIMEOUT_S = 0.3  # 3 missed periods of the DBC's 100 ms heartbeat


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
        ramp = rig.plant.config.safe.ramp_rate_nps * STEP_S
        assert min(forces) >= -brake - 1e-9
        # ramped while braking (the last step, to 0 N at standstill, excepted)
        moving = [(a, b) for a, b in zip(forces, forces[1:]) if b != 0.0]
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
        statuses = [rig.codec.decode(m) for m in rig.drain_injector() if m.arbitration_id == 0x110]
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
        assert rig.plant.supervisor.state == "active"
        rig.run_until(0.5)  # heartbeat lost
        assert rig.plant.supervisor.fault == "heartbeat_lost"
        # heartbeats come back, still "running": no silent resume
        for _ in range(5):
            counter = (counter + 1) % 16
            rig.injector.send(_heartbeat(rig, "running", True, counter))
            rig.run_until(rig.now + 0.1)
        assert rig.plant.supervisor.state == "safe"
        # re-arm: idle, then running
        counter = (counter + 1) % 16
        rig.injector.send(_heartbeat(rig, "idle", False, counter))
        rig.step()
        assert rig.plant.supervisor.state == "safe"
        counter = (counter + 1) % 16
        rig.injector.send(_heartbeat(rig, "running", True, counter))
        rig.step()
        assert (rig.plant.supervisor.state, rig.plant.supervisor.fault) == ("active", "none")
    finally:
        rig.close()


def test_controller_state_timeout_stops_commanding_and_does_not_resume() -> None:
    rig = Rig(duration_s=20.0)
    try:
        rig.run_until(3.0)
        sent_before = dict(rig.controller.sent)
        last_sample = rig.controller.last_sample_now_s
        rig.run_until(last_sample + 0.05, plant_alive=False)
        assert rig.controller.mode == "running"
        rig.run_until(last_sample + 0.05 + 2 * STEP_S, plant_alive=False)
        assert (rig.controller.mode, rig.controller.fault_reason) == ("fault", "state_timeout")
        neutral = [e for e in rig.controller.triggers if e[6] == "neutral"]
        assert len(neutral) == 1 and neutral[0][2] == 0.0
        commands_at_fault = (rig.controller.sent.get(0x0C8, 0), rig.controller.sent.get(0x0C9, 0))
        assert commands_at_fault[0] <= sent_before.get(0x0C8, 0) + 1
        # the plant comes back: the controller stays in fault, sends no command
        rig.run_until(6.0)
        assert rig.controller.mode == "fault"
        assert (rig.controller.sent.get(0x0C8, 0), rig.controller.sent.get(0x0C9, 0)) == \
            commands_at_fault
        # the plant saw the fault heartbeat: safe state, not a silent resume
        assert (rig.plant.supervisor.state, rig.plant.supervisor.fault) == \
            ("safe", "controller_fault")
        hb = [rig.codec.decode(m) for m in rig.drain_injector() if m.arbitration_id == 0x0CA]
        assert hb[-1].mode == "fault" and not hb[-1].armed
    finally:
        rig.close()


@pytest.mark.parametrize("case, reason", [
    ("nan", "nan_state"), ("stale", "stale_state"), ("jump", "position_jump"),
    ("heading", "heading_jump"), ("speed", "speed_out_of_range")])
def test_implausible_state_is_a_latched_fault(case: str, reason: str) -> None:
    rig = Rig(duration_s=20.0)
    try:
        rig.run_until(2.0)
        ctrl = rig.controller
        last = ctrl._last_measurement
        counter = (ctrl._last_sample_counter + 1) % 16
        values = dict(x_m=last.x_m, y_m=last.y_m, psi=math.remainder(last.psi_rad, 2 * math.pi),
                      u=last.u_mps, v=last.v_mps, r=last.r_radps)
        if case == "nan":
            values["x_m"] = float("nan")
        elif case == "stale":
            counter = ctrl._last_sample_counter
        elif case == "jump":
            values["x_m"] += 5.0
        elif case == "heading":
            values["psi"] += 1.0
        elif case == "speed":
            values["u"] = 80.0
        sent = dict(ctrl.sent)
        ctrl.on_state_sample(rig.now, counter, values["x_m"], values["y_m"], values["psi"],
                             values["u"], values["v"], values["r"])
        assert (ctrl.mode, ctrl.fault_reason) == ("fault", reason)
        rig.run_until(4.0)
        assert ctrl.mode == "fault"
        # only the one neutral T command after the fault
        assert ctrl.sent.get(0x0C8, 0) == sent.get(0x0C8, 0) + 1
        assert ctrl.sent.get(0x0C9, 0) == sent.get(0x0C9, 0)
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
        assert [m.arbitration_id for m in frames][:2] == [0x0C8, 0x0CA]
        assert rig.codec.decode(frames[0]).traction_n == 0.0
        assert rig.codec.decode(frames[1]).mode == "stopping"
        rig.run_until(3.5)
        assert rig.controller.finished
        assert (rig.plant.supervisor.state, rig.plant.supervisor.fault) == \
            ("safe", "controller_stopping")
        assert rig.plant.held_traction_n == 0.0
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
    from hil_common.codec import Codec

    scenario = get_scenario("round")
    bus = _FakeBus()
    with pytest.raises(ArmingRefused, match="--arm"):
        ControllerNode(bus, Codec(), make_controller("et-acc"), scenario.reference,
                       bus_interface="socketcan", bus_channel="can0")
    assert bus.sent == []
    for interface, channel in (("socketcan", "vcan0"), ("virtual", "anything")):
        ControllerNode(bus, Codec(), make_controller("et-acc"), scenario.reference,
                       bus_interface=interface, bus_channel=channel)
    ControllerNode(bus, Codec(), make_controller("et-acc"), scenario.reference,
                   bus_interface="pcan", bus_channel="PCAN_USBBUS1", arm=True)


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
    from hil_common.codec import Codec

    codec = Codec()
    channel = f"bcm-{uuid.uuid4().hex[:8]}"
    bus = can.Bus(interface="virtual", channel=channel)
    listener = can.Bus(interface="virtual", channel=channel)
    scenario = get_scenario("round")
    node = ControllerNode(bus, codec, make_controller("et-acc"), scenario.reference,
                          config=ControllerConfig.from_codec(codec, heartbeat_period_s=0.02),
                          heartbeat_bcm=True)
    try:
        node.poll(0.0)
        deadline = _time.monotonic() + 5.0
        frames = []
        while len(frames) < 4 and _time.monotonic() < deadline:
            msg = listener.recv(timeout=0.1)
            if msg is not None:
                frames.append(codec.decode(msg))
        assert len(frames) >= 4
        assert all(f.mode == "idle" and not f.armed for f in frames)
        counters = [f.counter for f in frames]
        assert all((b - a) % 16 == 1 for a, b in zip(counters, counters[1:]))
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
