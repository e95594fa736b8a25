"""A late gateway cycle sends the sample of its nominal instant (the processes
chain without SCHED_FIFO faulted with ``state_invalid``: samples refused as
position jumps).

The chain (car emulator, gateway, controller) runs on time, stepped every
10 ms on one simulated clock, and every frame the car emulator and the
controller send is recorded with its stamp. Then a fresh gateway runs in its
real-time loop (:func:`hil.vehicle.gateway.run_realtime`, the one deadline
loop) on a simulated clock that replays those frames at their stamps while
the gateway sleeps, and whose sleeps come back late at chosen cycles (2.5-31
ms, as the plant's test, tests/integration/test_plant_wakeup_jitter.py).
Compared exactly: the state sample of every instant, and what the
controller's own sample checks (:class:`hil.link.controller_end.StateAssembler`)
make of the frames. The cycle at the clock's reading (the gateway before this
rule, reproduced from the same node) is refused with the same late wake-ups.
"""
from __future__ import annotations

import itertools
import random
from collections import deque

import can
import pytest

pytest.importorskip("opendbc", reason="opendbc (the 'car' extra) is not installed")

from hil.common.clock import SimulatedClock
from hil.common.codec import Codec
from hil.common.nodeloop import run_periodic
from hil.common.rttuning import LoopTuning
from hil.common.validity import ValidityConfig
from hil.link.controller_end import StateAssembler
from hil.link.safety import Plausibility
from hil.vehicle.car_emulator import CarEmulator, CarEmulatorNode
from hil.vehicle.cars import get_profile
from hil.vehicle.gateway import GatewayConfig, GatewayNode, open_car_side, run_realtime

CAR = "TESLA_MODEL_3"
SCENARIO = "round-smooth"
PERIOD_S = 0.01
DURATION_S = 3.0  # CarState is valid after ~1 s: two seconds of samples of a moving car
DELAYS_S = (0.0025, 0.0043, 0.0072, 0.0125, 0.031)  # 0.0125 and 0.031: > one period
# the controller answers the sample of t_n after it was sent; on one simulated
# clock no time passes in between and its frames carry t_n itself: the replay
# gives them this transport time, so that they arrive after the sample they answer
CONTROLLER_TRANSPORT_S = 1e-6
NO_TUNING = LoopTuning(gc="auto", freeze=False, prepare_s=0.0)
_TAG = itertools.count()


class Sending:
    """A bus whose sends are recorded (stamp, bus key, a copy of the frame)."""

    def __init__(self, bus: can.BusABC, key: object, log: list) -> None:
        self._bus, self._key, self._log = bus, key, log

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._bus.send(msg, timeout)
        self._log.append((msg.timestamp, self._key, can.Message(
            arbitration_id=msg.arbitration_id, data=bytes(msg.data),
            is_extended_id=msg.is_extended_id, timestamp=msg.timestamp)))

    def __getattr__(self, name: str):
        return getattr(self._bus, name)


def virtual(channel: str) -> can.BusABC:
    return can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)


def recorded_sample(gateway: GatewayNode, samples: list) -> None:
    """``samples`` gets (instant, counter, state) of every state sample sent."""
    send_state = gateway.link.send_state

    def recorded(now_s: float, state: tuple[float, ...]) -> None:
        samples.append((now_s, gateway.link.sample_counter.peek, tuple(state)))
        send_state(now_s, state)

    gateway.link.send_state = recorded


def record_the_chain() -> tuple[list, list]:
    """The chain on time: every frame the car emulator and the controller sent
    (stamp, "link" or an opendbc bus number, frame) and the gateway's samples."""
    from controller_app.loop import ControllerNode
    from hil.runner.chain import car_knowledge
    from hil.runner.setup import get_scenario, make_law

    tag = next(_TAG)
    codec = Codec()
    scenario = get_scenario(SCENARIO)
    profile = get_profile(CAR)
    frames: list = []
    link = [virtual(f"late-link-{tag}") for _ in range(3)]  # controller, gateway, observer
    numbers = sorted({profile.car_bus, profile.adas_bus})
    emulator_ends = {n: virtual(f"late-car{n}-{tag}") for n in numbers}
    side_ends = {n: virtual(f"late-car{n}-{tag}") for n in numbers}
    emulator = CarEmulator(CAR, scenario.initial_state)
    node = CarEmulatorNode(emulator, {n: Sending(b, n, frames) for n, b in emulator_ends.items()})
    side = open_car_side(CAR, side_ends, scenario.initial_state)
    gateway = GatewayNode(link[1], codec, side, GatewayConfig.from_codec(codec))
    samples: list = []
    recorded_sample(gateway, samples)
    law, _ = make_law("et-acc", None, car_knowledge(side.port.params))
    controller = ControllerNode(link[0], codec, law, scenario.reference,
                                initial_psi_rad=scenario.initial_state[2])
    on_link: list = []
    try:
        for k in range(round(DURATION_S / PERIOD_S)):
            t = k * PERIOD_S
            node.step(t)
            gateway.step(t)
            controller.step(t)
            while (msg := link[2].recv(timeout=0.0)) is not None:
                on_link.append(msg)
        sent_ids = {int(key, 16) for key in controller.summary()["frames_sent"]}
        frames += [(msg.timestamp, "link", msg) for msg in on_link
                   if msg.arbitration_id in sent_ids]
    finally:
        for bus in [*link, *emulator_ends.values(), *side_ends.values()]:
            bus.shutdown()
    return frames, samples


@pytest.fixture(scope="module")
def recording():
    frames, samples = record_the_chain()
    assert len(samples) > 150  # the car's state was valid for most of the run
    return frames, samples


class ReplayClock(SimulatedClock):
    """Sends the recorded frames at their stamps while the gateway sleeps; a
    sleep comes back ``late(deadline)`` after its deadline."""

    def __init__(self, events: list, injectors: dict, late=lambda deadline: 0.0) -> None:
        super().__init__(0.0)
        self._events = deque(sorted(events, key=lambda e: e[0]))
        self._injectors = injectors
        self._late = late

    def _run_until(self, t: float) -> None:
        while self._events and self._events[0][0] <= t:
            at, key, msg = self._events.popleft()
            self.set(max(at, self.now()))
            msg.timestamp = at
            self._injectors[key].send(msg)
        self.set(max(t, self.now()))

    def sleep_until(self, deadline_s: float) -> None:
        if deadline_s <= self.now():  # behind: no sleep, no delay; what is stamped
            self._run_until(self.now())  # up to now has arrived
            return
        self._run_until(deadline_s + self._late(deadline_s))


def random_lateness(seed: int):
    draws = random.Random(seed)
    return lambda deadline: draws.choice(DELAYS_S) if draws.random() < 0.2 else 0.0


class Replay:
    """A fresh gateway fed the recorded frames on a :class:`ReplayClock`; the
    controller's sample checks on what it sends."""

    def __init__(self, recording, late=lambda deadline: 0.0, at_instant: bool = True,
                 drop=lambda at, key: False) -> None:
        from hil.runner.setup import get_scenario

        frames, _ = recording
        tag = next(_TAG)
        self.codec = codec = Codec()
        scenario = get_scenario(SCENARIO)
        profile = get_profile(CAR)
        numbers = sorted({profile.car_bus, profile.adas_bus})
        link = [virtual(f"replay-link-{tag}") for _ in range(3)]
        side_ends = {n: virtual(f"replay-car{n}-{tag}") for n in numbers}
        injectors = {n: virtual(f"replay-car{n}-{tag}") for n in numbers}
        injectors["link"] = link[0]
        self.buses = [*link, *side_ends.values(), *injectors.values()]
        self.observer = link[2]
        events = [(at + (CONTROLLER_TRANSPORT_S if key == "link" else 0.0), key, msg)
                  for at, key, msg in frames if not drop(at, key)]
        self.clock = ReplayClock(events, injectors, late)
        self.side = open_car_side(CAR, side_ends, scenario.initial_state)
        self.gateway = GatewayNode(link[1], codec, self.side, GatewayConfig.from_codec(codec))
        self.samples: list = []
        self.send_delays: list[float] = []
        recorded_sample(self.gateway, self.samples)
        send_state = self.gateway.link.send_state

        def timed(now_s: float, state) -> None:
            self.send_delays.append(self.clock.now() - now_s)
            send_state(now_s, state)

        self.gateway.link.send_state = timed
        self.assembler = StateAssembler(codec, Plausibility(), timeout_s=0.1,
                                        initial_psi_rad=scenario.initial_state[2])
        self.at_instant = at_instant

    def run(self, duration_s: float = DURATION_S - 0.5 * PERIOD_S) -> dict:
        gateway = self.gateway
        try:
            if self.at_instant:
                report = run_realtime(gateway, self.clock, lambda: False,
                                      duration_s=duration_s, tuning=NO_TUNING)
            else:  # the gateway before: each cycle at the clock's reading
                report = run_periodic(lambda now: gateway.step(now, now), self.clock, PERIOD_S,
                                      lambda: False, duration_s=duration_s, tuning=NO_TUNING)
            self.delivered = self._check_samples()
        finally:
            for bus in self.buses:
                bus.shutdown()
        return report

    def _check_samples(self) -> int:
        """The controller's sample checks on every state frame the gateway sent."""
        names = {self.codec.frame_id(n): n for n in self.codec.messages_of_class("state")}
        self.delivered_at: list[float] = []  # the instants (frame stamps) of those delivered
        while (msg := self.observer.recv(timeout=0.0)) is not None:
            if msg.arbitration_id in names:
                frame = self.codec.decode(msg)
                sample = self.assembler.on_frame(msg.timestamp, names[msg.arbitration_id],
                                                 frame, 0.0, msg)
                if sample is not None:
                    self.delivered_at.append(msg.timestamp)
        return len(self.delivered_at)


def test_a_replayed_gateway_on_time_sends_the_chain_s_samples(recording):
    """The harness: the gateway in its real-time loop, fed the recorded frames,
    sends exactly the samples of the chain it was recorded from."""
    replay = Replay(recording)
    report = replay.run()
    assert replay.samples == recording[1]
    assert report["overruns"] == 0 and max(replay.send_delays) == 0.0
    assert replay.assembler.rejected == {}
    assert replay.delivered == len(replay.samples)


def test_late_gateway_cycles_send_the_samples_of_their_nominal_instants(recording):
    on_time = Replay(recording)
    on_time.run()
    late = Replay(recording, random_lateness(20))
    report = late.run()
    # the wake-ups were late, some by more than a period: the catch-up did the rest
    assert max(late.send_delays) > PERIOD_S and report["overruns"] > 0
    assert report["resyncs"] == 0
    # frames that arrived while a cycle was late waited for their own cycle
    assert late.side.summary()["frames_held_back"] > 0
    assert late.gateway.summary()["link_frames_held_back"] > 0
    # every sample is the one of its instant, bit for bit, with its counter
    assert late.samples == on_time.samples
    assert [s[0] for s in late.samples] == pytest.approx(
        [round(s[0] / PERIOD_S) * PERIOD_S for s in late.samples], abs=1e-12)
    # and the controller's one-period plausibility checks refuse none of them
    assert late.assembler.rejected == {}
    assert late.delivered == len(late.samples)


def test_the_cycle_at_the_clock_s_reading_is_refused_with_the_same_late_wake_ups(recording):
    """The gateway before this rule (each cycle at the clock's time, every frame
    received by then): the same late wake-ups give samples the controller
    refuses as position jumps."""
    old = Replay(recording, random_lateness(20), at_instant=False)
    old.run()
    assert old.assembler.rejected.get("position_jump", 0) > 0, old.assembler.rejected
    assert old.delivered < len(old.samples)


@pytest.mark.parametrize("stall_s", [0.1553, 0.1653, 0.5053])
def test_a_gateway_far_behind_skips_the_counters_of_the_instants_it_never_ran(recording,
                                                                             stall_s):
    """A stall of 15 or 16 periods (a 4-bit counter that just skipped them would
    say "the next one" or "repeated"), or of half a second: the loop
    restarts its deadlines at now (a resync); the instants in between have no
    sample and the next sample's counter says samples were lost, so the
    controller takes it as the start of a new stretch (a reference), never as
    a sample one period after the last one (no position jump, no strike
    towards ``state_invalid``); every later sample reaches the law."""
    replay = Replay(recording, lambda deadline: stall_s if abs(deadline - 2.0) < 1e-9
                    else 0.0)
    report = replay.run()
    assert report["resyncs"] == 1
    skipped = replay.gateway.skipped_instants
    instants = [s[0] for s in replay.samples]
    gap = next(b - a for a, b in itertools.pairwise(instants) if b - a > 1.5 * PERIOD_S)
    assert skipped == round(gap / PERIOD_S) - 1 >= 15
    after = next(i for i, (a, b) in enumerate(itertools.pairwise(instants))
                 if b - a > 1.5 * PERIOD_S) + 1  # the first sample after the gap
    counters = [s[1] for s in replay.samples]
    # more than a 4-bit counter can say: a step of half its range, past the E2E window
    assert (counters[after] - counters[after - 1]) % 16 == 8
    rejected = replay.assembler.rejected
    assert set(rejected) == {"sample_after_gap", "sample_wrongsequence", "counter_wrongsequence"}
    assert replay.assembler.summary()["stream"]["counts"].get("implausible", 0) == 0
    # what is not delivered is the start of the new stretch: the frames with which
    # the E2E window adopts the new sequence, then the reference; every other
    # sample reaches the law
    missing = sorted(set(instants) - set(replay.delivered_at))
    assert missing == instants[after:after + ValidityConfig().resync_frames + 1], missing
    assert replay.assembler.valid


def test_instants_without_a_valid_estimate_are_lost_samples_to_the_controller(recording):
    """The car's frames stop for 0.2 s: CarState times out, the gateway withholds
    the samples of those instants; when the car is back, the next sample's
    counter says how many were lost, and the controller starts a new stretch
    from it instead of refusing it as a jump."""
    replay = Replay(recording, drop=lambda at, key: key != "link" and 2.0 <= at < 2.2)
    replay.run()
    instants = [s[0] for s in replay.samples]
    after = next(i for i, (a, b) in enumerate(itertools.pairwise(instants))
                 if b - a > 1.5 * PERIOD_S) + 1
    lost = round((instants[after] - instants[after - 1]) / PERIOD_S) - 1
    withheld = replay.gateway.withheld_samples
    assert lost > 0 and replay.gateway.skipped_instants == 0
    counters = [s[1] for s in replay.samples]
    assert (counters[after] - counters[after - 1]) % 16 == min(lost, 7) + 1
    assert replay.assembler.summary()["stream"]["counts"].get("implausible", 0) == 0
    assert "position_jump" not in replay.assembler.rejected
    # (10 lost: past the E2E window of 2, so its resync first, then the reference)
    window = ValidityConfig()
    assert lost + 1 > window.max_delta_counter
    missing = sorted(set(instants) - set(replay.delivered_at))
    assert missing == instants[after:after + window.resync_frames + 1], missing
    assert withheld >= lost
