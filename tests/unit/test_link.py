"""The command-frame link model (hil/simulation/link.py): which command arrives
when, exactly, and its effect inside the offline closed loop."""
from __future__ import annotations

import math

import numpy as np
import pytest
from sim_fakes import ProportionalLaw

from controller_app.law.reference import get_scenario
from controller_app.law.types import ControlOutput
from hil.simulation.link import (
    CommandLink,
    LinkFrame,
    LinkParams,
    MeasuredLinkParams,
    ReplayedLinkParams,
    parse_duration_s,
)
from hil.simulation.simulator import simulate

ROUND = get_scenario("round")
S = 10  # plant sub-steps per 0.01 s sample at dt 0.001 s


def link(**kwargs) -> CommandLink:
    return CommandLink(LinkParams(**kwargs), 0.001, S)


def test_no_delay_applies_the_command_for_the_whole_sample():
    c = link()
    assert c.sample(0, 100.0, 0.1, True, True) == [(S, 100.0, 0.1)]
    assert c.sample(1, 120.0, 0.1, True, False) == [(S, 120.0, 0.1)]
    assert c.frames == [LinkFrame(0, 0, 100.0, 0), LinkFrame(1, 0, 0.1, 0),
                        LinkFrame(0, 1, 120.0, 10)]


def test_delay_in_plant_substeps():
    c = link(delay_s=0.0025)  # ceil(2.5) = 3 sub-steps
    assert c.sample(0, 100.0, 0.1, True, True) == [(3, 0.0, 0.0), (7, 100.0, 0.1)]
    assert c.sample(1, 150.0, 0.1, False, False) == [(S, 100.0, 0.1)]  # nothing sent: held
    assert c.sample(2, 150.0, 0.2, True, True) == [(3, 100.0, 0.1), (7, 150.0, 0.2)]
    assert [f.arrival_substep for f in c.frames] == [3, 3, 23, 23]


def test_a_delay_of_whole_substeps_is_exact():
    c = link(delay_s=0.002)  # 0.002/0.001 is 2 within rounding: 2 sub-steps, not 3
    assert c.sample(0, 1.0, 0.0, True, False) == [(2, 0.0, 0.0), (8, 1.0, 0.0)]
    assert c.arrival_offset_substeps(0.003) == 3 and c.arrival_offset_substeps(0.0030001) == 4


def test_delay_longer_than_a_sample_keeps_frames_in_flight():
    c = link(delay_s=0.025)  # 25 sub-steps: arrives in the sample after next, at sub-step 5
    assert c.sample(0, 1.0, 0.5, True, True) == [(S, 0.0, 0.0)]
    assert c.sample(1, 2.0, 0.5, True, False) == [(S, 0.0, 0.0)]
    assert c.sample(2, 3.0, 0.5, False, False) == [(5, 0.0, 0.0), (5, 1.0, 0.5)]
    assert c.sample(3, 3.0, 0.5, False, False) == [(5, 1.0, 0.5), (5, 2.0, 0.5)]
    assert c.sample(4, 3.0, 0.5, False, False) == [(S, 2.0, 0.5)]


def test_a_delay_of_one_sample_applies_the_previous_command():
    c = link(delay_s=0.01)
    assert c.sample(0, 1.0, 0.1, True, True) == [(S, 0.0, 0.0)]
    assert c.sample(1, 2.0, 0.2, True, True) == [(S, 1.0, 0.1)]


def expected_draws(seed: int, command: int, n: int) -> np.ndarray:
    return np.random.default_rng([seed, command]).random((n, 2))


def test_drops_follow_the_documented_stream_and_hold_the_last_delivery():
    n = 600
    c = link(drop_rate=0.3, seed=7)
    held_t = []
    for k in range(n):
        segments = c.sample(k, float(k), 0.0, True, False)
        assert len(segments) == 1 and segments[0][0] == S
        held_t.append(segments[0][1])
    lost = expected_draws(7, 0, n)[:, 0] < 0.3
    assert [f.dropped for f in c.frames] == lost.tolist()
    assert 150 < lost.sum() < 210  # 30 % of 600 (binomial sd 11)
    last = 0.0
    for k in range(n):
        if not lost[k]:
            last = float(k)
        assert held_t[k] == last
    assert c.counts() == {"traction_frames_sent": n, "traction_frames_dropped": int(lost.sum()),
                          "steering_frames_sent": 0, "steering_frames_dropped": 0}


def test_jitter_arrivals_and_no_overtaking():
    n = 300
    c = link(delay_s=0.001, jitter_s=0.03, seed=3)
    for k in range(n):
        c.sample(k, float(k), 0.0, True, False)
    u = expected_draws(3, 0, n)[:, 1]
    expected, last = [], -1
    for k in range(n):
        g = k * S + math.ceil((0.001 + 0.03 * u[k]) / 0.001 - 1e-9)
        last = max(g, last)
        expected.append(last)
    arrivals = [f.arrival_substep for f in c.frames]
    assert arrivals == expected
    assert all(a <= k * S + 31 for k, a in enumerate(arrivals))  # ≤ delay + jitter
    assert len(set(arrivals)) < n  # some frames caught up with a later one (FIFO merge)


def test_measured_delays_are_drawn_by_the_documented_bootstrap():
    measured = (0.0012, 0.002, 0.0061, 0.0095)
    n = 200
    c = CommandLink(MeasuredLinkParams(delay_s=0.0005, delay_samples_s=measured, seed=5),
                    0.001, S)
    for k in range(n):
        c.sample(k, float(k), 0.0, True, False)
    u = expected_draws(5, 0, n)[:, 1]
    expected, last = [], -1
    for k in range(n):
        g = k * S + math.ceil((0.0005 + measured[int(u[k] * 4)]) / 0.001 - 1e-9)
        last = max(g, last)
        expected.append(last)
    assert [f.arrival_substep for f in c.frames] == expected
    # every measured value is drawn (200 draws of 4)
    offsets = {f.arrival_substep - k * S for k, f in enumerate(c.frames)}
    assert {2, 3, 7, 10} <= offsets


def test_frames_arriving_together_the_later_value_wins():
    c = link(delay_s=0.001, jitter_s=0.03, seed=3)
    applied = []
    for k in range(300):
        applied.extend(held for n_steps, held, _ in c.sample(k, float(k), 0.0, True, False)
                       for _ in range(n_steps))
    by_arrival: dict[int, float] = {}
    for f in c.frames:
        by_arrival[f.arrival_substep] = f.value  # send order: the last one wins
    current = 0.0
    for g, value in enumerate(applied):
        current = by_arrival.get(g, current)
        assert value == current


def test_one_command_does_not_change_the_others_losses():
    quiet, busy = link(drop_rate=0.5, seed=1), link(drop_rate=0.5, seed=1)
    for k in range(200):
        quiet.sample(k, 0.0, 0.01 * k, False, k % 3 == 0)
        busy.sample(k, 5.0 * k, 0.01 * k, True, k % 3 == 0)
    steer = lambda c: [f for f in c.frames if f.command == 1]  # noqa: E731
    assert steer(quiet) == steer(busy)


@pytest.mark.parametrize("kwargs", [{"delay_s": -0.001}, {"delay_s": math.nan},
                                    {"jitter_s": math.inf}, {"drop_rate": 1.0},
                                    {"drop_rate": -0.1}, {"seed": -1}, {"seed": True},
                                    {"delay_s": "2ms"}])
def test_bad_params_are_rejected(kwargs):
    with pytest.raises(ValueError, match="LinkParams"):
        LinkParams(**kwargs)


@pytest.mark.parametrize("kwargs", [{"delay_samples_s": [0.001]}, {"delay_samples_s": ()},
                                    {"delay_samples_s": (0.001, math.nan)},
                                    {"delay_samples_s": (-0.001,)},
                                    {"delay_samples_s": (0.001,), "jitter_s": 0.001}])
def test_bad_measured_delays_are_rejected(kwargs):
    with pytest.raises(ValueError, match="MeasuredLinkParams"):
        MeasuredLinkParams(**kwargs)


def test_parse_duration():
    assert parse_duration_s("2ms") == pytest.approx(0.002)
    assert parse_duration_s("500us") == pytest.approx(0.0005)
    assert parse_duration_s("0.01 s") == 0.01 and parse_duration_s("0.003") == 0.003
    for bad in ("", "-2ms", "2 min", "fast"):
        with pytest.raises(ValueError, match="not a duration"):
            parse_duration_s(bad)


# ------------------------------------------------------------- in the closed loop
def test_ideal_link_is_the_loop_without_a_link():
    a = simulate(ProportionalLaw(50.0, 0.01), ROUND, duration_s=6.0)
    b = simulate(ProportionalLaw(50.0, 0.01), ROUND, duration_s=6.0, link=LinkParams())
    for name in ("state", "traction_n", "steering_rad", "traction_sent", "steering_sent"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert a.link_frames is None
    assert len(b.link_frames) == a.traction_sent.sum() + a.steering_sent.sum()


class OneSampleLate:
    """The inner law's output, applied one sample late (0 at the first)."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.previous = ControlOutput(0.0, 0.0, False, False, {})

    def step(self, t_s, m, ref):
        out = self.inner.step(t_s, m, ref)
        late, self.previous = self.previous, out
        return late


def test_a_delay_of_one_sample_is_the_law_one_sample_late():
    delayed = simulate(ProportionalLaw(), ROUND, duration_s=6.0, link=LinkParams(delay_s=0.01))
    late = simulate(OneSampleLate(ProportionalLaw()), ROUND, duration_s=6.0)
    np.testing.assert_array_equal(delayed.state, late.state)
    np.testing.assert_array_equal(delayed.traction_n, late.traction_n)


def test_lost_frames_in_the_loop():
    res = simulate(ProportionalLaw(50.0, 0.01), ROUND, duration_s=6.0,
                   link=LinkParams(drop_rate=0.2, seed=2))
    frames = res.link_frames
    traction = [f for f in frames if f.command == 0]
    assert len(traction) == res.traction_sent.sum()
    lost = expected_draws(2, 0, len(traction))[:, 0] < 0.2
    assert [f.dropped for f in traction] == lost.tolist()
    # the applied T is always the value of the last delivered traction frame
    applied = 0.0
    by_k = {f.sent_k: f for f in traction}
    for k in range(res.t_s.size):
        f = by_k.get(k)
        if f is not None and not f.dropped:
            applied = f.value
        assert res.traction_n[k] == applied


def test_measured_delays_replayed_in_time():
    """delay_times_s: the delay measured at the latest time <= the frame's
    sample time (the first measured one before it)."""
    params = MeasuredLinkParams(delay_samples_s=(0.005, 0.0012, 0.009),
                                delay_times_s=(0.02, 0.05, 0.05), seed=1)
    c = CommandLink(params, 0.001, S)
    for k in range(8):
        c.sample(k, float(k), 0.0, True, False)
    offsets = [f.arrival_substep - k * S for k, f in enumerate(c.frames)]
    # t = 0, 0.01: before the first time, its delay; 0.02-0.04: 5 ms; from 0.05: the
    # last of the two measured at 0.05, 9 ms
    assert offsets == [5, 5, 5, 5, 5, 9, 9, 9]


@pytest.mark.parametrize("times", [(0.1,), (0.2, 0.1, 0.3), (0.0, math.nan, 1.0)])
def test_measured_delay_times_must_match_and_not_decrease(times):
    with pytest.raises(ValueError, match="delay_times_s must be a non-decreasing tuple"):
        MeasuredLinkParams(delay_samples_s=(0.001, 0.002, 0.003), delay_times_s=times)


def test_plant_arming_applies_nothing_until_both_commands_arrived():
    """plant_arming: as the plant emulator, nothing is applied (and the vehicle
    does not roll back) before both commands have arrived once."""
    c = CommandLink(MeasuredLinkParams(delay_samples_s=(0.0,), plant_arming=True), 0.001, S)
    assert c.sample(0, 100.0, 0.0, True, False) == [(S, 0.0, 0.0)]  # T alone: not armed
    assert c.armed_substep is None
    assert c.sample(1, 120.0, 0.1, False, True) == [(S, 100.0, 0.1)]  # δ arrives: armed
    assert c.armed_substep == S

    class LateSteering(ProportionalLaw):
        def step(self, t, meas, ref):
            out = super().step(t, meas, ref)
            return out._replace(steering_sent=t >= 0.1 - 1e-9 and out.steering_sent)

    armed = simulate(LateSteering(50.0, 0.01), ROUND, duration_s=0.3, link=MeasuredLinkParams(
        delay_samples_s=(0.0,), plant_arming=True))
    free = simulate(LateSteering(50.0, 0.01), ROUND, duration_s=0.3, link=MeasuredLinkParams(
        delay_samples_s=(0.0,)))
    first = int(np.argmax(armed.steering_sent))
    assert first >= 10
    assert np.array_equal(armed.state[:first + 1], np.repeat(armed.state[:1], first + 1, axis=0))
    assert not np.array_equal(free.state[:first + 1], free.state[:1].repeat(first + 1, axis=0))


def test_a_replay_of_the_arrivals_is_the_run_that_had_them():
    """ReplayedLinkParams: the arrivals a jittered, lossy, armed link produced,
    replayed as (t, command, value), give the same trajectory bit for bit,
    whatever the law in the replay sends."""
    params = MeasuredLinkParams(delay_samples_s=(0.0013, 0.004, 0.0267), drop_rate=0.1,
                                plant_arming=True, seed=5)
    run = simulate(ProportionalLaw(50.0, 0.01), ROUND, duration_s=4.0, link=params)
    # in time order, the send order kept among frames arriving together (the later wins)
    arrivals = tuple(sorted(((f.arrival_substep * 0.001, f.command, f.value)
                             for f in run.link_frames if not f.dropped), key=lambda a: a[0]))

    class Silent(ProportionalLaw):  # sends nothing: the replay alone drives the plant
        def step(self, t, meas, ref):
            return super().step(t, meas, ref)._replace(traction_sent=False, steering_sent=False)

    for law in (ProportionalLaw(50.0, 0.01), Silent(50.0, 0.01)):
        replay = simulate(law, ROUND, duration_s=4.0, link=ReplayedLinkParams(applied=arrivals))
        np.testing.assert_array_equal(replay.state, run.state)
        np.testing.assert_array_equal(replay.traction_n, run.traction_n)
        assert replay.link_frames == []


@pytest.mark.parametrize("kwargs, message", [
    ({}, "non-empty tuple"),
    ({"applied": ((0.0, 2, 1.0),)}, "command 0|1"),
    ({"applied": ((0.02, 0, 1.0), (0.01, 1, 0.0))}, "in time order"),
    ({"applied": ((-0.01, 0, 1.0),)}, "t >= 0"),
    ({"applied": ((0.0, 0, math.nan),)}, "finite value"),
    ({"applied": ((0.0, 0, 1.0),), "delay_s": 0.01}, "no delay, jitter or loss"),
])
def test_bad_replays_are_rejected(kwargs, message):
    with pytest.raises(ValueError, match=message):
        ReplayedLinkParams(**kwargs)
