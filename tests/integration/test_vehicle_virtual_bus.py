"""The car side and the car emulator on two ends of python-can's virtual bus
(one channel per opendbc bus number), simulated time, 10 ms cycles.

Frame for frame the car side sends what the car port's apply() makes for
the same CarControl sequence; every frame on the car buses passes opendbc's
parser; the cadence holds on simulated time; corrupted, skipped and missing
command frames fault the emulated EPS/ACC and the car side disengages.
"""
from __future__ import annotations

import itertools
import math
from collections import defaultdict

import can
import numpy as np
import pytest

pytest.importorskip("opendbc", reason="opendbc (the 'car' extra, Python >= 3.11, < 3.13) "
                    "is not installed")

from opendbc.can import CANParser

from hil.vehicle.car_emulator import CarEmulator, CarEmulatorNode
from hil.vehicle.carport import CanFrame, CarPort
from hil.vehicle.cars import get_profile
from hil.vehicle.carside import CarSide
from hil.vehicle.closed_loop import run_closed_loop, virtual_buses
from hil.vehicle.dbcview import FrameView
from hil.vehicle.interface import CarSideInterface

DT = 0.01
CARS = ("TESLA_MODEL_3", "FORD_ESCAPE_MK4")
_PREFIX = itertools.count()


class Bench:
    """Emulator node + car side + a recording end per bus, stepped in order."""

    def __init__(self, car, state=(0.0, 0.0, 0.0, 0.0, 0.0, 0.0), proxy=None):
        self.car = car
        self.profile = get_profile(car)
        numbers = tuple(sorted({self.profile.car_bus, self.profile.adas_bus}))
        self.ends = virtual_buses(numbers, f"test-vehicle-{next(_PREFIX)}")
        self.emulator = CarEmulator(car, state)
        self.node = CarEmulatorNode(self.emulator, self.ends["emulator"])
        side_buses = dict(self.ends["car_side"])
        if proxy is not None:
            side_buses[self.profile.car_bus] = proxy(side_buses[self.profile.car_bus])
        self.side = CarSide(car, side_buses)
        self.k = 0
        self.log: list[tuple[float, int, can.Message]] = []  # (t, bus number, message)
        self.sent_by_side: dict[int, list[can.Message]] = {}
        self.active: dict[int, bool] = {}

    def cycle(self, traction=0.0, steering=0.0, engaged=True, step_side=True):
        t = self.k * DT
        self.node.step(t)
        if step_side:
            self.sent_by_side[self.k] = self.side.step(t, traction, steering, engaged)
            self.active[self.k] = self.side.status().engaged
        for number, bus in self.ends["recorder"].items():
            while (msg := bus.recv(timeout=0.0)) is not None:
                self.log.append((msg.timestamp, number, msg))
        self.k += 1

    def run(self, seconds, **kwargs):
        for _ in range(round(seconds / DT)):
            self.cycle(**kwargs)

    def close(self):
        for group in self.ends.values():
            for bus in group.values():
                bus.shutdown()


def _command(k):
    """A varying command sequence within and beyond the cars' limits."""
    kick = 0.3 if 150 < k < 160 else 0.0  # a 0.3 rad step: beyond the rate limits
    return 2500.0 * math.sin(0.02 * k) + 800.0, 0.08 * math.sin(0.013 * k) + kick


@pytest.mark.parametrize("car", CARS)
def test_car_side_frames_equal_the_ports_apply(car):
    bench = Bench(car)
    try:
        for k in range(400):
            bench.cycle(*_command(k))
        assert any(bench.active.values())
        reference = CarPort(car)
        commands = {s.address for s in bench.profile.commands}
        by_time = defaultdict(list)
        for t, number, msg in bench.log:
            by_time[round(t / DT)].append((number, msg))
        checked = 0
        for k in range(400):
            # what the car side received at cycle k: the emulator's frames of cycle k
            received = [CanFrame(m.arbitration_id, bytes(m.data), n) for n, m in by_time[k]
                        if not (m.arbitration_id in commands and n == bench.profile.car_bus)]
            reference.update(k * 10_000_000, received)
            traction, steering = _command(k)
            expected = reference.apply(k * 10_000_000, reference.make_car_control(
                traction, steering, bench.active[k]))
            sent = [(m.arbitration_id, bytes(m.data)) for m in bench.sent_by_side[k]]
            assert sent == [(f.address, f.data) for f in expected], f"cycle {k}"
            checked += len(sent)
        assert checked > 300
    finally:
        bench.close()


@pytest.mark.parametrize("car", CARS)
def test_every_frame_passes_opendbcs_parser_and_cadence_holds(car):
    bench = Bench(car)
    try:
        bench.run(4.0, traction=1200.0, steering=0.02)
        assert bench.side.status().engaged
        addresses: dict[int, set[int]] = defaultdict(set)
        for _, number, msg in bench.log:
            addresses[number].add(msg.arbitration_id)
        profile = bench.profile
        parsers = {n: CANParser(profile.dbc, [(a, 0) for a in sorted(addrs)], n)
                   for n, addrs in addresses.items()}
        stamps: dict[tuple[int, int], list[float]] = defaultdict(list)
        for t, number, msg in bench.log:
            updated = parsers[number].update([(int(round(t * 1e9)), [
                (msg.arbitration_id, bytes(msg.data), number)])])
            assert updated == {msg.arbitration_id}, f"0x{msg.arbitration_id:X} at {t}"
            stamps[(number, msg.arbitration_id)].append(t)
        for parser in parsers.values():
            assert all(s.counter_fail == 0 for s in parser.message_states.values())
        # the car side's command messages at their cadence, counted on simulated time
        for spec in profile.commands:
            if not spec.monitored:
                continue
            times = np.array(stamps[(spec.bus, spec.address)])
            assert np.allclose(np.diff(times), spec.period_s, atol=1e-9, rtol=0)
            per_second = np.histogram(times, bins=np.arange(0.0, 4.0 + 1e-9, 1.0))[0]
            rate = 1.0 / spec.period_s
            assert np.all(np.abs(per_second - rate) <= 0.02 * rate + 1), spec.name
        if car == "TESLA_MODEL_3":
            assert len(stamps[(0, 0x488)]) == 200  # 50 Hz over 4 s
    finally:
        bench.close()


class DoctoringBus:
    """A car-side bus end that corrupts or drops selected frames on send."""

    def __init__(self, bus, address, action, after):
        self.bus, self.address, self.action, self.after = bus, address, action, after
        self.seen = 0
        self.done = False
        self.channel_id = getattr(bus, "channel_id", None)

    def recv(self, timeout=None):
        return self.bus.recv(timeout=timeout)

    def send(self, msg, timeout=None):
        if msg.arbitration_id == self.address and not self.done:
            self.seen += 1
            if self.seen > self.after:
                self.done = True
                if self.action == "drop":
                    return None
                data = bytearray(msg.data)
                data[3] ^= 0x5A  # DAS_steeringControl's checksum byte
                msg = can.Message(arbitration_id=msg.arbitration_id, data=bytes(data),
                                  is_extended_id=False, timestamp=msg.timestamp)
        return self.bus.send(msg, timeout=timeout)

    def shutdown(self):
        self.bus.shutdown()


@pytest.mark.parametrize("action,reason", [("corrupt", "DAS_steeringControl checksum"),
                                           ("drop", "DAS_steeringControl counter")])
def test_corrupted_or_skipped_frame_faults_the_eps_and_the_car_side_disengages(action, reason):
    bench = Bench("TESLA_MODEL_3", proxy=lambda bus: DoctoringBus(bus, 0x488, action, after=75))
    try:
        bench.run(2.0, traction=1000.0, steering=0.02)
        eps = bench.emulator.status()["eps"]
        assert (eps["faults"], eps["last_fault"]) == (1, reason)
        assert eps["fault"] is None  # released by the port's NONE requests after 0.1 s
        assert not bench.side.status().engaged
        assert bench.side.status().disengage_reason == "steer_fault"
        bench.run(1.0, traction=1000.0, steering=0.02)
        assert not bench.side.status().engaged  # latched until the link re-arms
        bench.run(0.05, traction=1000.0, steering=0.02, engaged=False)
        bench.run(0.05, traction=1000.0, steering=0.02)
        assert bench.side.status().engaged  # re-armed by a rising edge
    finally:
        bench.close()


def test_100ms_gap_faults_eps_and_acc_and_the_car_side_disengages():
    bench = Bench("TESLA_MODEL_3")
    try:
        bench.run(1.5, traction=1000.0, steering=0.02)
        assert bench.side.status().engaged
        bench.run(0.1, step_side=False)  # the car side stalls for 100 ms
        bench.run(0.1, traction=1000.0, steering=0.02)
        status = bench.emulator.status()
        assert status["eps"]["last_fault"] == "DAS_steeringControl timeout"
        assert status["acc"]["fault"] == "DAS_control timeout"
        side = bench.side.status()
        assert side.disengage_reason == "steer_fault" and not side.engaged
        assert {"steer_fault", "acc_fault"} <= set(side.blockers)
    finally:
        bench.close()


@pytest.mark.parametrize("car", CARS)
def test_link_disengage_reaches_the_car_within_one_command_period(car):
    """engaged -> False at t_d: the next lateral frame is inactive and the
    next acceleration frame asks for the bounded braking (never positive);
    a rising edge re-engages."""
    bench = Bench(car)
    try:
        bench.run(2.0, traction=3000.0, steering=0.02)
        assert bench.side.status().engaged
        k_off = bench.k
        bench.run(0.2, traction=3000.0, steering=0.02, engaged=False)
        assert bench.side.status().disengage_reason == "link_disengaged"
        profile = bench.profile
        steer_spec, accel_spec = profile.commands[0], profile.command(
            "DAS_control" if car == "TESLA_MODEL_3" else "ACCDATA")
        view_steer = FrameView.of(profile.dbc, steer_spec.address)
        view_accel = FrameView.of(profile.dbc, accel_spec.address)
        after = [(k, m) for k in range(k_off, bench.k) for m in bench.sent_by_side[k]]
        first_steer = next((k, m) for k, m in after if m.arbitration_id == steer_spec.address)
        first_accel = next((k, m) for k, m in after if m.arbitration_id == accel_spec.address)
        assert (first_steer[0] - k_off) * DT < steer_spec.period_s + 1e-9
        assert (first_accel[0] - k_off) * DT < accel_spec.period_s + 1e-9
        steer = view_steer.decode(first_steer[1].data)
        accel = view_accel.decode(first_accel[1].data)
        if car == "TESLA_MODEL_3":
            assert steer["DAS_steeringControlType"] == 0
            assert accel["DAS_accelMin"] == pytest.approx(-1.0) and accel["DAS_accelMax"] == 0.0
        else:
            assert steer["LatCtl_D_Rq"] == 0
            assert accel["Cmbb_B_Enbl"] == 0 and accel["AccBrkDecel_B_Rq"] == 0
        for _, m in after:  # no acceleration above 0 requested once disengaged
            if m.arbitration_id == accel_spec.address:
                values = view_accel.decode(m.data)
                positive = (values["DAS_accelMax"] > 0 if car == "TESLA_MODEL_3"
                            else values["Cmbb_B_Enbl"] == 1)
                assert not positive
        bench.run(0.1, traction=3000.0, steering=0.02, engaged=True)
        assert bench.side.status().engaged and bench.side.status().engagements == 2
    finally:
        bench.close()


def test_bad_input_on_the_car_bus_and_from_the_link():
    bench = Bench("TESLA_MODEL_3")
    car_channel = bench.ends["recorder"][bench.profile.car_bus].channel_id
    intruder = can.Bus(interface="virtual", channel=car_channel, preserve_timestamps=True)
    try:
        bench.run(1.5, traction=1000.0, steering=0.02)
        intruder.send(can.Message(arbitration_id=0x257, data=b"\x01\x02", is_extended_id=False))
        intruder.send(can.Message(arbitration_id=0x18DAF110, data=b"\x00" * 8, is_extended_id=True))
        intruder.send(can.Message(arbitration_id=0x0, is_error_frame=True))
        bench.run(0.05, traction=1000.0, steering=0.02)
        summary = bench.side.summary()
        assert summary["frames_dropped"] == {"dlc": 1, "extended_id": 1, "error": 1}
        assert bench.side.status().engaged and bench.side.status().car_state_valid
        bench.run(0.05, traction=float("nan"), steering=0.02)
        status = bench.side.status()
        assert not status.engaged and status.disengage_reason == "non_finite_command"
        counts_before = dict(bench.side.sent)
        bench.run(1.0, traction=float("nan"), steering=float("inf"))
        assert bench.side.sent[0x488] - counts_before[0x488] == 50  # still periodic
    finally:
        intruder.shutdown()
        bench.close()


def test_car_side_implements_the_interface_and_needs_both_buses():
    bench = Bench("FORD_ESCAPE_MK4")
    try:
        assert isinstance(bench.side, CarSideInterface)
        with pytest.raises(ValueError, match="no python-can bus"):
            CarSide("FORD_ESCAPE_MK4", {0: bench.ends["car_side"][0]})
    finally:
        bench.close()


# ------------------------------------------------- closed loop (validation)
def _a_priori_heading_bound(result, car):
    """|ψ̂ − ψ| <= (yaw-rate resolution)·t + hold error: the estimator runs at
    100 Hz on sensor frames that come every T_s (Tesla wheel speeds 20 ms,
    Ford yaw rate 10 ms): each sample is up to T_s old, |Δψ| <= T_s·Σ|Δr|."""
    t = result.t_s
    r = result.truth[:, 5]
    if car == "TESLA_MODEL_3":
        resolution, hold = 0.04 / 3.6 / get_profile(car).track_width_m, 0.02
    else:
        resolution, hold = 0.5 * 0.0002, 0.01
    variation = np.concatenate(([0.0], np.cumsum(np.abs(np.diff(r)))))
    return resolution * t + hold * (variation + np.max(np.abs(r))) + 1e-9


@pytest.mark.slow
@pytest.mark.parametrize("car,scenario", [("TESLA_MODEL_3", "round-smooth"),
                                          ("FORD_ESCAPE_MK4", "round-r60")])
def test_closed_loop_chain_runs_and_the_estimator_stays_in_its_bound(car, scenario):
    result = run_closed_loop(car, scenario, duration_s=10.0)
    assert result.stopped_early is None
    assert result.engaged.all()
    emulator = result.emulator
    assert emulator["eps"]["faults"] == 0 and emulator["acc"]["faults"] == 0
    assert emulator["rejected"] == {}
    heading_error = np.abs(result.estimate[:, 2] - result.truth[:, 2])
    assert np.all(heading_error <= _a_priori_heading_bound(result, car))
    metrics = result.metrics()
    assert metrics["engaged_fraction"] == 1.0
