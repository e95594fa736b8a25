"""The plant's physics does not depend on when its loop wakes (issue 15).

A scripted controller puts heartbeats and commands on a ``virtual`` bus at
times of its own (off the 1 ms grid), stamped with them; the plant's
real-time loop (:func:`plant_emulator.loop.run_realtime`) runs on a
simulated clock whose sleeps come back late at chosen wake-ups (2.5 to 31
ms). Compared exactly: the state at every state instant, the applied
commands, the supervision transitions. The loop before issue 15 (one RK4
sub-step per 1 ms wake-up, the frames taken whenever the loop got to them) is
reproduced here from the node's parts: on time it gives the same trajectory,
with the same late wake-ups it does not.
"""
from __future__ import annotations

import math
import random
import uuid
from collections import deque

import can
import pytest

from hil.common.clock import SimulatedClock
from hil.common.codec import Codec, ControllerHeartbeat, SteeringCommand, TractionCommand
from plant_emulator.loop import PlantConfig, PlantNode, run_realtime, standstill
from plant_emulator.model import rk4_advance
from tests.linkids import COMMAND_IDS

STEP_S = 0.001
DURATION_S = 2.0
LAST_HEARTBEAT_S = 1.2002  # then the controller goes silent
INITIAL_STATE = (0.0, 0.0, 0.785, 10.0, 0.0, 0.0)  # x, y, ψ, u = 10 m/s, v, r
DELAYS_S = (0.0025, 0.0043, 0.0072, 0.0125, 0.031)  # 0.0125 and 0.031: > one state period


def scripted_frames(codec: Codec) -> list[tuple[float, can.Message]]:
    """Heartbeats every 100 ms until LAST_HEARTBEAT_S, T and δ at times off the grid."""
    events = []
    for i in range(round((LAST_HEARTBEAT_S - 0.0002) / 0.1) + 1):
        events.append((0.1 * i + 0.0002, codec.encode(ControllerHeartbeat(
            mode="running", armed=True, trigger_mode="event", counter=i % 16))))
    for i in range(60):
        t = 0.0004 + 0.0317 * i
        events.append((t, codec.encode(TractionCommand(
            traction_n=round(800.0 * math.sin(1.7 * t) + 300.0, 1), counter=i % 16))))
        events.append((t + 0.0001, codec.encode(SteeringCommand(
            steering_rad=round(0.05 * math.cos(2.3 * t), 4), counter=i % 16))))
    return sorted(events, key=lambda event: event[0])


class ScriptedClock(SimulatedClock):
    """A simulated clock on which the scripted frames go out at their own times
    while a loop sleeps, and sleeps come back late by ``late(deadline)``."""

    def __init__(self, bus: can.BusABC, events: list[tuple[float, can.Message]],
                 late=lambda deadline: 0.0) -> None:
        super().__init__(0.0)
        self._bus = bus
        self._events = deque(events)
        self._late = late

    def _run_until(self, t: float) -> None:
        while self._events and self._events[0][0] <= t:
            at, msg = self._events.popleft()
            self.set(max(at, self.now()))
            msg.timestamp = at
            self._bus.send(msg)
        self.set(max(t, self.now()))

    def sleep_until(self, deadline_s: float) -> None:
        if deadline_s <= self.now():
            return  # behind: no sleep, no delay
        self._run_until(deadline_s + self._late(deadline_s))


def random_lateness(seed: int):
    draws = random.Random(seed)
    return lambda deadline: draws.choice(DELAYS_S) if draws.random() < 0.2 else 0.0


class Bench:
    """A plant on its own virtual channel with the scripted controller; the
    state at each state instant recorded as it is sent (exact, before the DBC)."""

    def __init__(self, late=lambda deadline: 0.0) -> None:
        self.codec = Codec()
        channel = f"jitter-{uuid.uuid4().hex[:10]}"
        self.buses = [can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
                      for _ in range(2)]
        self.applied: list[tuple[float, str, float]] = []
        self.plant = PlantNode(self.buses[0], self.codec, INITIAL_STATE,
                               config=PlantConfig.from_codec(self.codec),
                               on_applied=lambda *row: self.applied.append(row))
        self.clock = ScriptedClock(self.buses[1], scripted_frames(self.codec), late)
        self.samples: list[tuple[float, tuple[float, ...]]] = []  # (instant, x(instant))
        self.send_delays: list[float] = []  # send time - instant
        send_state = self.plant.link.send_state

        def recorded(now_s: float, state: tuple[float, ...]) -> None:
            self.samples.append((now_s, state))
            self.send_delays.append(self.clock.now() - now_s)
            send_state(now_s, state)

        self.plant.link.send_state = recorded

    def transitions(self) -> list[tuple]:
        return [tuple(row) for row in self.plant.supervisor.transitions]

    def close(self) -> None:
        for bus in self.buses:
            bus.shutdown()


def run_new(late=lambda deadline: 0.0) -> tuple[Bench, dict]:
    bench = Bench(late)
    try:
        report = run_realtime(bench.plant, bench.clock, lambda: False, duration_s=DURATION_S)
    finally:
        bench.close()
    return bench, report


def run_legacy(late=lambda deadline: 0.0) -> Bench:
    """The plant loop before issue 15, from the node's parts: a deadline every
    1 ms (absolute, late ones caught up without sleeping); per wake-up every
    frame received so far is handled at the wake-up's time, supervision, the
    frames due by *step count*, one RK4 sub-step. (The deadlines are k * 1 ms
    rather than a running sum, so that on time they are the new loop's instants
    to the bit.)"""
    bench = Bench(late)
    plant, clock = bench.plant, bench.clock
    step = plant.config.step_s
    try:
        for k in range(round(DURATION_S / step)):
            deadline = plant.start_s + k * step
            clock.sleep_until(deadline)
            now = clock.now()
            plant.link.receive(now)
            plant.link.supervise(now)
            if k % 10 == 0:
                plant.link.send_state(now, plant.state)
            if k % 100 == 0:
                plant.link.send_status(now, 0)
            traction, steering = plant._inputs()
            plant.applied_traction_n, plant.applied_steering_rad = traction, steering
            new_state = rk4_advance(plant.state, traction, steering, step, 1, plant.params)
            if new_state[3] < 0.0 and not plant.link.commands_applied:
                new_state = standstill(plant.state)
            plant.state = new_state
    finally:
        bench.close()
    # the legacy loop stamped a state with the time it was sent at; its instant is
    # the step count's
    bench.samples = [(plant.start_s + 10 * i * step, state)
                     for i, (_, state) in enumerate(bench.samples)]
    return bench


@pytest.fixture(scope="module")
def on_time():
    return run_new()


@pytest.fixture(scope="module")
def late():
    return run_new(random_lateness(15))


def test_late_wake_ups_delay_the_frames_and_leave_the_trajectory_unchanged(on_time, late):
    (ref, ref_report), (jit, jit_report) = on_time, late
    assert len(ref.samples) == len(jit.samples) == round(DURATION_S / 0.01)
    assert jit.samples == ref.samples  # every state at every instant, bit for bit
    assert jit.applied == ref.applied  # the same commands at the same instants
    assert jit.transitions() == ref.transitions()
    # ... and the scenario did something: armed, commanded, then the safe state
    assert [row[1] for row in ref.transitions()] == ["arming", "active", "safe"]
    assert ref.transitions()[2][2] == "heartbeat_lost"
    # the last heartbeat, 1.2002 s, is taken at the instant 1.201 s; lost at the
    # first instant more than 0.3 s after that
    assert ref.transitions()[2][0] == pytest.approx(1.502, abs=1e-12)
    assert len(ref.applied) == 2 * 48  # T and δ sent before 1.502 s (i = 0..47)
    # on time: every frame at its instant; late: some later than one state period
    assert max(ref.send_delays) == 0.0 and ref_report["overruns"] == 0
    assert max(jit.send_delays) > 0.01 and jit_report["overruns"] > 0
    # the report counts what the recording saw, exactly (simulated clock)
    assert jit_report["frames"] == len(jit.send_delays)
    assert jit_report["max_lateness_ms"] == max(jit.send_delays) * 1e3
    assert jit_report["overruns"] == sum(d > 0.01 for d in jit.send_delays)
    stalls = jit_report["stalls"]
    assert ref_report["stalls"] == {">2ms": 0, ">10ms": 0}
    assert 0 < stalls[">10ms"] <= stalls[">2ms"] <= sum(d > 0.002 for d in jit.send_delays)


def test_commands_are_applied_at_the_first_instant_after_their_receive_time(on_time, late):
    expected = []
    for t, msg in scripted_frames(Codec()):
        if msg.arbitration_id in COMMAND_IDS and t < 1.502:
            expected.append(math.ceil(t / STEP_S) * STEP_S - t)
    for bench, _ in (on_time, late):
        errors = bench.plant.application_error.values()
        assert errors.tolist() == pytest.approx(expected, abs=1e-12)  # float k * h
        assert max(errors) < STEP_S and bench.plant.commands_late == 0


def test_the_old_loop_gives_the_same_trajectory_on_time_and_another_one_late(on_time):
    ref, _ = on_time
    legacy = run_legacy()
    assert legacy.samples == ref.samples  # same semantics when nothing is late
    assert legacy.applied == ref.applied
    legacy_late = run_legacy(random_lateness(15))
    assert len(legacy_late.samples) == len(ref.samples)
    moved = max(math.hypot(a[1][0] - b[1][0], a[1][1] - b[1][1])
                for a, b in zip(legacy_late.samples, ref.samples))
    assert moved > 1e-3, moved  # the late wake-ups changed the physics (by mm to cm)
    # and the supervision's deadline: the safe state when the loop got to it
    assert legacy_late.transitions()[2][0] > ref.transitions()[2][0]
    # the commands were taken at the wake-up, not at their receive times
    assert [row[0] for row in legacy_late.applied] != [row[0] for row in ref.applied]
