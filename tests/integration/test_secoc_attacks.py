"""The attacks of issue 20 on the authenticated link, on the virtual bus with
the simulated clock: each is refused with its own counter, costs no genuine
frame, and nothing is applied or re-engaged (docs/reliability.md,
"Authenticated link")."""
from __future__ import annotations

import os

import can
import pytest
from hil_virtual_util import STEP_S, Rig

from hil.common.secoc import SecOcKey
from tests.linkids import ID_AUTH, ID_CHALLENGE, ID_D, ID_HB, ID_MOTION, ID_POSE, ID_SYNC, ID_T


def secured_rig(key: SecOcKey | None = None, **kwargs) -> Rig:
    key = key or SecOcKey.generate()
    return Rig(plant_overrides={"secoc_key": key, **kwargs.pop("plant_overrides", {})},
               controller_overrides={"secoc_key": key,
                                     **kwargs.pop("controller_overrides", {})}, **kwargs)


def _copy(msg: can.Message) -> can.Message:
    return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False,
                       data=bytes(msg.data), dlc=msg.dlc)


def _capture(rig: Rig, until_s: float) -> list[can.Message]:
    """Run until ``until_s`` and return every frame the link carried meanwhile."""
    frames: list[can.Message] = []
    while rig.now < until_s - 1e-12:
        rig.step()
        frames += rig.drain_injector()
    return frames


def _refused(end) -> dict[str, int]:
    return {cause: n for cause, n in end.security.refused.items() if n}


def _assert_all_genuine_commands_applied(rig: Rig) -> None:
    """Costs no genuine frame: every command the controller sent was applied."""
    sent = rig.controller.port.sent
    assert rig.plant.link.applied_counts == {"traction": sent.get(ID_T, 0),
                                             "steering": sent.get(ID_D, 0)}
    for frame_id in (ID_T, ID_D):
        counts = rig.plant.link.validity[frame_id].summary()["counts"]
        assert counts.get("repeated", 0) == counts.get("wrongsequence", 0) == 0, counts


def test_replayed_single_frames_and_pairs_into_an_active_plant_are_refused() -> None:
    """Issue 20: two consecutive captured command frames, replayed every second,
    were adopted as a new sequence (the second applied 23 of 24 times) and then
    cost 35 genuine frames (command_invalid). Now each replayed frame is
    refused as ``replay`` before the E2E checks see it."""
    rig = secured_rig(duration_s=12.0)
    try:
        captured = [m for m in _capture(rig, 2.0) if m.arbitration_id in (ID_T, ID_D)]
        pair = [*[m for m in captured if m.arbitration_id == ID_T][-3:-1],
                next(m for m in reversed(captured) if m.arbitration_id == ID_D)]
        single = captured[5]
        applied = []
        replays = 0
        while rig.now < 10.0 - 1e-12:
            if rig.k % 500 == 0:  # every 0.5 s: the pair and the single frame again
                for msg in [*pair, single]:
                    rig.injector.send(_copy(msg))
                    replays += 1
            rig.step()
            applied.append(rig.plant.applied_traction_n)
        plant = rig.plant.link
        refused = _refused(plant)
        print("replayed pairs:", refused)
        # refused as replays within 2.56 s of their sample, as unverifiable ("mac")
        # beyond that horizon: never applied either way
        assert refused.get("replay", 0) + refused.get("mac", 0) == replays and replays == 64
        assert refused["replay"] >= 3
        assert set(refused) <= {"replay", "mac"}
        assert plant.supervisor.state == "active" and plant.supervisor.fault == "none"
        _assert_all_genuine_commands_applied(rig)
        assert rig.controller.fault_reason is None
    finally:
        rig.close()


def test_a_forged_state_stream_with_the_next_counter_never_reaches_the_law() -> None:
    """Issue 20: samples with the next counter, 5 mm off, just before the plant's
    own: all 500 reached the law, the genuine ones were dropped as repeats.
    Now they stay candidates no authenticator verifies; a forged authenticator
    is refused (``mac``); every genuine sample is delivered."""
    rig = secured_rig(duration_s=8.0)
    try:
        rig.run_until(1.0)
        ctrl = rig.controller
        delivered_before = ctrl.assembler.delivered
        samples_before = len(rig.record.samples)
        forged = 0
        truth: dict[int, float] = {}  # instant (ms) -> the x the plant sends

        def forge(rig: Rig) -> None:
            nonlocal forged
            if rig.k % 10:  # the plant sends a sample at every 10th instant
                return
            x, y, psi, u, v, r = rig.plant.state
            truth[rig.k] = x
            counter = rig.plant.link.sample_counter.peek
            for msg in rig.state_frames(counter, x + 0.005, y, psi, u, v, r):
                rig.injector.send(msg)
            auth = rig.codec.encode(rig.codec.frames.PlantStateAuth(counter=counter))
            fv = rig.plant.link.security.current.sample_fv
            rig.injector.send(rig.codec.seal(auth, fv, int.from_bytes(os.urandom(3), "big")))
            forged += 1

        rig.run_until(6.0, before_step=forge)
        assert forged == 500
        assert _refused(ctrl) == {"mac": 500}
        assert ctrl.assembler.delivered - delivered_before == 500  # every genuine sample
        assert ctrl.mode == "running" and ctrl.fault_reason is None
        # the law saw the plant's positions, not the forged ones: to half an LSB (the
        # controller's t = 0 is the first sample, at instant 0)
        half_lsb = rig.codec.signal_spec("PlantPose", "x_m").scale / 2
        rows = rig.record.samples[samples_before:]
        assert len(rows) == 500
        for row in rows:
            assert abs(row[2] - truth[round(row[0] / STEP_S)]) <= half_lsb + 1e-12
        assert ctrl.assembler.rejected == {}
    finally:
        rig.close()


def test_forged_re_arm_with_replayed_commands_never_leaves_the_safe_state() -> None:
    """Issue 20: controller dead, vehicle end safe; forged idle -> running
    heartbeats plus a replayed captured T/δ pair re-engaged the car. Now the
    forged heartbeats fail the MAC, the captured genuine heartbeats and
    commands are replays: the vehicle end stays safe and comes to a stop."""
    rig = secured_rig(duration_s=30.0)
    try:
        captured = _capture(rig, 3.0)
        heartbeats = [m for m in captured if m.arbitration_id == ID_HB]
        commands = [m for m in captured if m.arbitration_id in (ID_T, ID_D)][-2:]
        idle = rig.codec.decode(heartbeats[0])
        assert idle.mode == "idle"  # the controller's first heartbeat: the re-arm edge
        rig.run_until(3.5, controller_alive=False)  # the controller dies
        sup = rig.plant.supervisor
        assert (sup.state, sup.fault) == ("safe", "heartbeat_lost")
        transitions = len(sup.transitions)
        counter = 0
        injected = {"forged": 0, "replayed": 0}
        for step in range(40):  # 4 s of attempts, every 100 ms
            frames = []
            mode = "idle" if step % 2 == 0 else "running"
            forged = rig.codec.encode(rig.codec.frames.ControllerHeartbeat(
                mode=mode, armed=mode == "running", trigger_mode="event", counter=counter % 16))
            counter += 1
            frames.append(rig.codec.seal(forged, counter, int.from_bytes(os.urandom(3), "big")))
            injected["forged"] += 1
            frames += [_copy(heartbeats[0]), _copy(heartbeats[-1])] + [_copy(m) for m in commands]
            injected["replayed"] += 4
            for msg in frames:
                rig.injector.send(msg)
            rig.run_until(rig.now + 0.1, controller_alive=False)
        refused = _refused(rig.plant.link)
        print("forged re-arm, plant:", refused)
        # the forged heartbeats fail the MAC; the captured heartbeats and commands are
        # replays while their samples are recent, unverifiable ("mac") beyond 2.56 s
        assert sum(refused.values()) == injected["forged"] + injected["replayed"] == 200
        assert set(refused) == {"mac", "replay"} and refused["replay"] >= 40
        assert len(sup.transitions) == transitions and sup.state == "safe"  # never re-armed
        assert rig.plant.state[3] == 0.0  # stopped, never propelled again
        assert not any(row[0] > 3.0 for row in rig.applied)  # nothing applied after the fault
    finally:
        rig.close()


@pytest.mark.parametrize("same_key", [True, False], ids=["same-key-tomorrow", "previous-key"])
def test_a_capture_from_another_run_is_refused(same_key: bool) -> None:
    """Today's capture replayed into tomorrow's run with the same key file (its
    session differs: each end's fresh value is in the key), or a frame of the
    key before a rotation: neither verifies (``mac``), nothing is applied, the
    run is untouched."""
    key = SecOcKey.generate()
    yesterday = secured_rig(key, duration_s=10.0)
    try:
        capture = _capture(yesterday, 4.0)
    finally:
        yesterday.close()
    today = secured_rig(key if same_key else SecOcKey.generate(), duration_s=10.0)
    try:
        today.run_until(1.0)
        into_plant = [m for m in capture if m.arbitration_id in (ID_T, ID_D, ID_HB)]
        into_controller = [m for m in capture if m.arbitration_id in (ID_POSE, ID_MOTION,
                                                                      ID_AUTH)]
        # the newest captured frames first: their freshness is what today's counters expect
        for msg in into_plant[-60:] + into_controller[-90:]:
            today.injector.send(_copy(msg))
            today.step()
        today.run_until(3.0)
        assert _refused(today.plant.link) == {"mac": 60}
        assert _refused(today.controller) == {"mac": 30}  # one authenticator per sample
        _assert_all_genuine_commands_applied(today)
        assert today.controller.fault_reason is None
        assert today.plant.supervisor.state == "active"
    finally:
        today.close()


def _restart_plant(rig: Rig) -> None:
    """The plant process restarts: a new vehicle end (no session) on the bus."""
    from plant_emulator.loop import PlantNode

    old = rig.plant
    rig.buses.remove(old.port.bus)
    old.port.bus.shutdown()
    rig.plant = PlantNode(rig._bus(), rig.codec, old.state, config=old.config,
                          start_s=rig.now, on_applied=lambda *row: rig.applied.append(row))


def _restart_controller(rig: Rig) -> None:
    """The controller process restarts: a new controller end (a new challenge)."""
    from controller_app.law import make_controller
    from controller_app.loop import ControllerNode

    old = rig.controller
    rig.buses.remove(old.port.bus)
    old.port.bus.shutdown()
    rig.controller = ControllerNode(rig._bus(), rig.codec, make_controller("et-acc"),
                                    rig.scenario.reference, config=old.config,
                                    record=rig.record, initial_psi_rad=old.initial_psi_rad)
    rig.controller.start(rig.now)


def test_re_synchronisation_after_a_plant_restart() -> None:
    """A restarted vehicle end has no session and says so; the controller, whose
    session died with the old plant, challenges again; after the operator
    re-arms, the run goes on in the new session. The old session's state frames
    replayed are ``previous_session``, its handshake answer ``stale_sync``: no
    session goes back, no freshness rolls back."""
    rig = secured_rig(duration_s=20.0)
    try:
        old = _capture(rig, 2.0)
        _restart_plant(rig)
        rig.run_until(2.5)
        ctrl, plant = rig.controller, rig.plant.link
        assert ctrl.fault_reason == "state_timeout"
        assert (plant.security.sessions, ctrl.security.sessions) == (1, 2)
        assert ctrl.security.hellos >= 1
        ctrl.rearm(rig.now)
        new = _capture(rig, 4.0)
        assert plant.supervisor.state == "active" and ctrl.mode == "running"
        before = dict(_refused(ctrl))
        old_state = [m for m in old if m.arbitration_id in (ID_POSE, ID_MOTION, ID_AUTH)][-15:]
        for msg in old_state:  # 5 samples: pose, motion, authenticator
            rig.injector.send(_copy(msg))
        rig.step()
        refused = _refused(ctrl)
        assert refused.get("previous_session", 0) - before.get("previous_session", 0) == 5
        rig.injector.send(_copy(next(m for m in old if m.arbitration_id == ID_SYNC)))
        rig.step()
        assert _refused(ctrl).get("stale_sync", 0) - before.get("stale_sync", 0) == 1
        assert ctrl.security.sessions == 2
        replayed = [m for m in new if m.arbitration_id == ID_AUTH][-3]
        parts = [m for m in new if m.arbitration_id in (ID_POSE, ID_MOTION)][-6:-4]
        for msg in [*parts, replayed]:
            rig.injector.send(_copy(msg))
        rig.step()
        assert _refused(ctrl).get("replay", 0) - before.get("replay", 0) == 1
        rig.run_until(5.0)
        assert ctrl.mode == "running" and ctrl.fault_reason is None
    finally:
        rig.close()


def test_re_synchronisation_after_a_controller_restart() -> None:
    """A restarted controller challenges at once; the vehicle end refuses while
    the old session is alive (``sync_refused``), accepts once it is dead, and
    the new controller arms through the re-arm handshake. The old controller's
    commands and heartbeats replayed are ``previous_session``; its challenge
    replayed meets a live session (``sync_refused``)."""
    rig = secured_rig(duration_s=20.0)
    try:
        old = _capture(rig, 2.0)
        _restart_controller(rig)
        new = _capture(rig, 3.5)
        ctrl, plant = rig.controller, rig.plant.link
        assert plant.security.refused["sync_refused"] >= 1  # while the old session lived
        assert (plant.security.sessions, ctrl.security.sessions) == (2, 1)
        assert plant.supervisor.state == "active" and ctrl.mode == "running"
        before = dict(_refused(plant))
        old_frames = [m for m in old if m.arbitration_id in (ID_T, ID_D, ID_HB)][-10:]
        for msg in old_frames:
            rig.injector.send(_copy(msg))
        rig.step()
        refused = _refused(plant)
        assert refused["previous_session"] - before.get("previous_session", 0) == 10
        rig.injector.send(_copy(next(m for m in old if m.arbitration_id == ID_CHALLENGE)))
        rig.step()
        assert _refused(plant)["sync_refused"] - before["sync_refused"] == 1
        assert plant.security.sessions == 2
        replayed = [m for m in new if m.arbitration_id == ID_HB][-2]
        rig.injector.send(_copy(replayed))
        rig.step()
        assert _refused(plant)["replay"] - before.get("replay", 0) == 1
        rig.run_until(5.0)
        assert plant.supervisor.state == "active" and ctrl.fault_reason is None
    finally:
        rig.close()


def test_forged_re_arm_never_re_engages_the_car() -> None:
    """The chain (controller, gateway, Tesla emulator), authenticated: the
    controller dies, the gateway disengages the car; forged idle -> running
    heartbeats and the replayed captured T/δ pair and heartbeats are refused
    and the car never engages again (issue 20: 0.11 -> 6.37 m/s in 4.5 s)."""
    pytest.importorskip("opendbc", reason="opendbc (the 'car' extra) is not installed")
    from controller_app.loop import ControllerConfig, ControllerNode
    from hil.common.codec import Codec
    from hil.runner.chain import car_knowledge
    from hil.runner.setup import get_scenario, make_law
    from hil.vehicle.car_emulator import CarEmulator, CarEmulatorNode
    from hil.vehicle.gateway import GatewayConfig, GatewayNode, open_car_side

    car = "TESLA_MODEL_3"
    key = SecOcKey.generate()
    codec = Codec()
    scenario = get_scenario("round-smooth")
    tag = os.urandom(4).hex()
    link = [can.Bus(interface="virtual", channel=f"secoc-link-{tag}", preserve_timestamps=True)
            for _ in range(3)]
    emulator = CarEmulator(car, scenario.initial_state)
    numbers = sorted({emulator.profile.car_bus, emulator.profile.adas_bus})
    ends = {role: {n: can.Bus(interface="virtual", channel=f"secoc-car{n}-{tag}",
                              preserve_timestamps=True) for n in numbers}
            for role in ("emulator", "side")}
    buses = link + [b for group in ends.values() for b in group.values()]
    try:
        node = CarEmulatorNode(emulator, ends["emulator"])
        side = open_car_side(car, ends["side"], scenario.initial_state)
        gateway = GatewayNode(link[1], codec, side,
                              GatewayConfig.from_codec(codec, secoc_key=key))
        law, _ = make_law("et-acc", None, car_knowledge(side.port.params))
        controller = ControllerNode(link[0], codec, law, scenario.reference,
                                    config=ControllerConfig.from_codec(codec, secoc_key=key),
                                    initial_psi_rad=scenario.initial_state[2])
        controller.start(0.0)
        captured: list[can.Message] = []
        k = 0

        def cycle(controller_alive: bool = True) -> None:
            nonlocal k
            t = k * 0.01
            node.step(t)
            gateway.step(t)
            if controller_alive:
                controller.step(t)
            while (msg := link[2].recv(timeout=0.0)) is not None:
                captured.append(msg)
            k += 1

        while k < 500:  # 5 s: the car engages and drives
            cycle()
        assert side.status().engaged and gateway.supervisor.state == "active"
        heartbeats = [m for m in captured if m.arbitration_id == ID_HB]
        pair = [m for m in captured if m.arbitration_id in (ID_T, ID_D)][-2:]
        for _ in range(50):  # the controller dies: heartbeat lost, the car disengages
            cycle(controller_alive=False)
        assert not side.status().engaged and gateway.supervisor.fault == "heartbeat_lost"
        engagements = side.engagements
        before = dict(gateway.link.security.refused)
        speed = []
        for step in range(450):  # 4.5 s of forged re-arms and replays, every 100 ms
            if step % 10 == 0:
                mode = "idle" if step % 20 == 0 else "running"
                forged = codec.encode(codec.frames.ControllerHeartbeat(
                    mode=mode, armed=mode == "running", trigger_mode="event",
                    counter=(step // 10) % 16))
                link[2].send(codec.seal(forged, step, int.from_bytes(os.urandom(3), "big")))
                for msg in [heartbeats[0], heartbeats[-1], *pair]:
                    link[2].send(_copy(msg))
            cycle(controller_alive=False)
            speed.append(emulator.truth.u_mps)
        refused = {c: n - before[c] for c, n in gateway.link.security.refused.items()
                   if n - before[c]}
        print("forged re-arm, Tesla chain:", refused)
        assert sum(refused.values()) == 45 * 5 and set(refused) <= {"mac", "replay"}
        assert refused["mac"] >= 45
        assert side.engagements == engagements and not side.status().engaged
        assert gateway.supervisor.state == "safe" and not emulator.car.eps_active
        assert max(speed) <= speed[0] + 1e-9  # never accelerated again
    finally:
        for bus in buses:
            bus.shutdown()


def test_every_state_sample_after_the_handshake_has_its_authenticator() -> None:
    """The plant's summary counts the samples it sealed and those it sent before
    any session (no authenticator): together they are its state samples, the
    link carried exactly as many authenticators as it sealed, and the
    controller verified each (the hil tier checks the same against candump)."""
    rig = secured_rig(duration_s=3.0)
    try:
        frames = _capture(rig, 2.0)
        secoc = rig.plant.link.security.summary()
        on_link = {i: sum(m.arbitration_id == i for m in frames) for i in (ID_POSE, ID_AUTH)}
        assert on_link == {ID_POSE: 200, ID_AUTH: 200}
        assert (secoc["samples_sealed"], secoc["samples_without_session"]) == (200, 0)
        assert rig.controller.security.summary()["verified"] == 200
    finally:
        rig.close()
    alone = secured_rig(with_controller=False)  # no challenge ever: no session
    try:
        frames = _capture(alone, 0.5)
        secoc = alone.plant.link.security.summary()
        assert sum(m.arbitration_id == ID_AUTH for m in frames) == secoc["samples_sealed"] == 0
        assert sum(m.arbitration_id == ID_POSE for m in frames) == 50
        assert secoc["samples_without_session"] == 50
    finally:
        alone.close()
