"""hil.vehicle.car_emulator with hil.vehicle.tesla / hil.vehicle.ford, against opendbc's
car port and parser (no python-can: frames passed by hand, simulated time).

A corrupted checksum, a skipped counter and a 100 ms gap of the port's
command frames each fault the emulated EPS/ACC, which reports it in the
frames the port's CarState reads.
"""
from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest

pytest.importorskip("opendbc", reason="opendbc (the 'car' extra, Python >= 3.11, < 3.13) "
                    "is not installed")

import itertools

from opendbc.can import CANParser
from opendbc.can.dbc import DBC

from hil.vehicle import ford, tesla
from hil.vehicle.car_emulator import CarEmulator, DriverInputs
from hil.vehicle.carport import CanFrame, CarPort
from hil.vehicle.cars import get_profile
from hil.vehicle.dbcview import FrameView

DT = 0.01
CARS = ("TESLA_MODEL_3", "FORD_ESCAPE_MK4")
FRAMES = {"TESLA_MODEL_3": tesla.FRAMES, "FORD_ESCAPE_MK4": ford.FRAMES}


class Harness:
    """Emulator and car port, stepped in the closed-loop order; ``deliver``
    decides which of the port's frames reach the car (None: all)."""

    def __init__(self, car, state=(0.0, 0.0, 0.0, 0.0, 0.0, 0.0), driver=None):
        self.car = car
        self.emulator = CarEmulator(car, state, driver=driver)
        self.port = CarPort(car)
        self.k = 0
        self.pending: list[CanFrame] = []
        self.car_frames: list[CanFrame] = []

    def cycle(self, traction=0.0, steering=0.0, active=False, deliver=None):
        t = self.k * DT
        for frame in self.pending:
            if deliver is None or deliver(frame):
                self.emulator.receive(t, frame)
        self.car_frames = self.emulator.step(t)
        self.port.update(self.k * 10_000_000, self.car_frames)
        self.pending = self.port.actuate(self.k * 10_000_000, traction, steering, active)
        self.k += 1
        return self.port.car_state

    def run(self, seconds, **kwargs):
        cs = None
        for _ in range(round(seconds / DT)):
            cs = self.cycle(**kwargs)
        return cs

    def engaged_for(self, seconds, traction=1000.0, steering=0.02):
        self.run(1.2)
        assert self.port.blockers() == ()
        return self.run(seconds, traction=traction, steering=steering, active=True)


@pytest.mark.parametrize("car", CARS)
def test_car_state_valid_and_engagement_allowed(car):
    h = Harness(car)
    h.run(1.2)
    cs = h.port.car_state
    assert cs.canValid and not cs.canTimeout
    assert h.port.blockers() == ()
    assert h.port.sensors_valid()
    assert cs.cruiseState.enabled and not cs.doorOpen and not cs.seatbeltUnlatched


@pytest.mark.parametrize("car", CARS)
def test_every_emulator_frame_passes_opendbcs_parser_at_its_cadence(car):
    """3 s of frames: each parses (checksum and counter where opendbc checks
    them: every Tesla message), each comes exactly every period."""
    profile = get_profile(car)
    h = Harness(car)
    parsers = {}
    for bus in (profile.car_bus, profile.adas_bus):
        names = [(name, round(1 / period)) for name, b, period in FRAMES[car] if b == bus]
        parsers[bus] = CANParser(profile.dbc, names, bus)
    times: dict[tuple[int, int], list[float]] = {}
    for k in range(300):
        h.cycle()
        t_ns = k * 10_000_000
        for frame in h.car_frames:
            updated = parsers[frame.bus].update([(t_ns, [tuple(frame)])])
            assert updated == {frame.address}, f"0x{frame.address:X} rejected at t={k * DT}"
            times.setdefault((frame.bus, frame.address), []).append(k * DT)
    for parser in parsers.values():
        assert all(s.counter_fail == 0 for s in parser.message_states.values())
    db = DBC(profile.dbc)
    for name, bus, period in FRAMES[car]:
        stamps = times[(bus, db.name_to_msg[name].address)]
        assert len(stamps) == math.ceil(3.0 / period - 1e-9)
        assert all(abs(b - a - period) < 1e-9 for a, b in itertools.pairwise(stamps))


def test_ford_checksums_match_the_byte_level_definition():
    """BrakeSysFeatures and Yaw_Data_FD1 carry panda's checksum (written here
    over raw bytes, as the safety code defines it) and running counters."""
    h = Harness("FORD_ESCAPE_MK4")
    seen = Counter()
    last: dict[int, int] = {}
    for _ in range(300):
        h.cycle(traction=1500.0, steering=0.01, active=h.k > 120)
        for f in h.car_frames:
            d = f.data
            if f.address == 0x415:
                total = d[0] + d[1] + (d[2] >> 6) + ((d[2] >> 2) & 0xF)
                assert d[3] == 0xFF - (total & 0xFF)
                counter, modulo = (d[2] >> 2) & 0xF, 16
            elif f.address == 0x91:
                total = d[0] + d[1] + d[2] + d[3] + d[5] + (d[6] >> 6) + ((d[6] >> 4) & 0x3)
                assert d[4] == 0xFF - (total & 0xFF)
                counter, modulo = d[5], 256
            else:
                continue
            if f.address in last:
                assert counter == (last[f.address] + 1) % modulo
            last[f.address] = counter
            seen[f.address] += 1
    assert seen == {0x415: 150, 0x91: 300}
    assert h.emulator.state[3] > 1.0  # it drove: the speeds were not constant


def test_ford_commands_carry_no_counter_or_checksum():
    for name in ("LateralMotionControl", "ACCDATA", "Lane_Assist_Data1"):
        view = FrameView.of("ford_lincoln_base_pt", name)
        assert view.checksum is None and view.counter_sig is None


# --------------------------------------------------------------- Tesla faults
def _first(frames, address):
    return next(f for f in frames if f.address == address)


def test_tesla_corrupted_checksum_faults_the_eps():
    h = Harness("TESLA_MODEL_3")
    h.engaged_for(0.5)
    assert h.emulator.car.eps_active
    corrupt = [True]

    def deliver(frame):
        if frame.address == 0x488 and corrupt[0]:
            corrupt[0] = False
            data = bytearray(frame.data)
            data[3] ^= 0x01  # the checksum byte
            h.emulator.receive(h.k * DT, CanFrame(frame.address, bytes(data), frame.bus))
            return False
        return True

    cs = None
    for _ in range(5):
        cs = h.cycle(1000.0, 0.02, True, deliver)
    status = h.emulator.status()
    assert status["eps"]["fault"] == "DAS_steeringControl checksum"
    assert status["rejected"] == {"DAS_steeringControl_checksum": 1}
    assert cs.steerFaultTemporary and "steer_fault" in h.port.blockers()
    eps = FrameView.of("tesla_model3_party", "EPAS3S_sysStatus")
    frame = _first(h.car_frames, 0x370)
    assert eps.value(frame.data, "EPAS3S_eacStatus") == tesla.EAC_INHIBITED
    assert eps.value(frame.data, "EPAS3S_eacErrorCode") == tesla.EAC_EXTERNAL_MONITOR_INHIBIT
    assert status["acc"]["fault"] is None  # DAS_control was fine


def test_tesla_skipped_counter_faults_the_eps():
    h = Harness("TESLA_MODEL_3")
    h.engaged_for(0.5)
    dropped = []

    def deliver(frame):
        if frame.address == 0x488 and not dropped:
            dropped.append(frame)  # one frame lost: a 40 ms gap, under the timeout
            return False
        return True

    for _ in range(6):
        h.cycle(1000.0, 0.02, True, deliver)
    status = h.emulator.status()
    assert status["eps"]["fault"] == "DAS_steeringControl counter"
    assert h.port.car_state.steerFaultTemporary


def test_tesla_skipped_das_control_counter_faults_the_acc():
    h = Harness("TESLA_MODEL_3")
    h.engaged_for(0.5)
    dropped = []

    def deliver(frame):
        if frame.address == 0x2B9 and not dropped:
            dropped.append(frame)
            return False
        return True

    cs = None
    for _ in range(30):
        cs = h.cycle(1000.0, 0.02, True, deliver)
    assert h.emulator.status()["acc"]["fault"] == "DAS_control counter"
    assert cs.accFaulted and not cs.cruiseState.enabled


def test_tesla_100ms_gap_faults_eps_and_acc():
    h = Harness("TESLA_MODEL_3")
    h.engaged_for(0.5)
    for _ in range(10):  # 100 ms without any of the port's frames
        h.cycle(1000.0, 0.02, True, deliver=lambda f: False)
    assert h.emulator.status()["eps"]["fault"] == "DAS_steeringControl timeout"  # > 50 ms
    # DAS_control (25 Hz): the next frame comes >= 120 ms after the last one (> 100 ms)
    cs = h.run(0.05, traction=1000.0, steering=0.02, active=True)
    assert h.emulator.status()["acc"]["fault"] == "DAS_control timeout"
    assert cs.steerFaultTemporary and cs.accFaulted
    assert h.emulator.car.accel_applied == 0.0  # coasting, no ACC force


def test_tesla_late_frames_under_the_timeout_are_tolerated():
    """0x488 frames delivered one cycle late (30 ms apart, 2.5 periods is
    50 ms), in sequence: no fault."""
    h = Harness("TESLA_MODEL_3")
    h.engaged_for(0.5)
    held: list[CanFrame] = []
    delayed = []

    def deliver(frame):
        if frame.address == 0x488 and h.k % 4 == 1:
            held.append(frame)  # delivered at the start of the next cycle instead
            delayed.append(frame)
            return False
        return True

    for _ in range(40):
        for frame in held:
            h.emulator.receive(h.k * DT, frame)
        held.clear()
        h.cycle(1000.0, 0.02, True, deliver)
    status = h.emulator.status()
    assert len(delayed) == 10
    assert status["eps"]["fault"] is None and status["rejected"] == {}


def test_tesla_eps_fault_on_angle_step_and_recovery_on_none():
    h = Harness("TESLA_MODEL_3")
    h.engaged_for(0.3, steering=0.0)
    car = h.emulator.car
    # a frame the port would never send: +20° in one 20 ms frame
    from opendbc.can import CANPacker
    packer = CANPacker("tesla_model3_party")
    packer.counters[0x488] = (car.steer_mon.counter.last + 1) % 16
    _, data, _ = packer.make_can_msg("DAS_steeringControl", 0, {
        "DAS_steeringAngleRequest": -20.0, "DAS_steeringControlType": 1})
    h.emulator.receive(h.k * DT, CanFrame(0x488, bytes(data), 0))
    assert h.emulator.status()["eps"]["fault"] == "angle step beyond 12 deg/frame"
    assert car.eps_error == tesla.EAC_ERROR_HIGH_ANGLE_RATE_REQ
    h.emulator.car.steer_mon.counter.reset()
    cs = h.run(0.05)  # the port disengaged: NONE frames
    assert cs.steerFaultTemporary
    cs = h.run(0.2)
    assert h.emulator.status()["eps"]["fault"] is None and not cs.steerFaultTemporary


def test_tesla_acc_follows_the_request_at_the_jerk_limit():
    h = Harness("TESLA_MODEL_3")
    h.run(1.2)
    mass = h.port.params.mass_kg
    h.run(1.0, traction=1.5 * mass, steering=0.0, active=True)
    car = h.emulator.car
    assert car.accel_target == pytest.approx(1.52, abs=1e-9)  # 1.5 m/s² on the 0.04 grid
    assert car.accel_applied == pytest.approx(1.52, abs=1e-9)
    assert h.emulator.applied[0] == pytest.approx(1.52 * mass)


# ---------------------------------------------------------------- Ford faults
def test_ford_100ms_gap_faults_pscm_and_acc():
    h = Harness("FORD_ESCAPE_MK4")
    h.engaged_for(0.5)
    assert h.emulator.car.eps_active and h.emulator.car.following
    for _ in range(10):
        h.cycle(1000.0, 0.02, True, deliver=lambda f: False)
    status = h.emulator.status()
    # the keep-alive Lane_Assist_Data1 (33 Hz, 75 ms) expires before LateralMotionControl
    assert status["eps"]["fault"] == "Lane_Assist_Data1 timeout"
    assert status["acc"]["fault"] == "ACCDATA timeout"  # > 50 ms
    cs = h.run(0.05, traction=1000.0, steering=0.02, active=True)
    assert cs.steerFaultTemporary and cs.accFaulted


def test_ford_curvature_beyond_limit_faults_the_pscm():
    h = Harness("FORD_ESCAPE_MK4")
    h.engaged_for(0.3)
    from opendbc.can import CANPacker
    _, data, _ = CANPacker("ford_lincoln_base_pt").make_can_msg("LateralMotionControl", 0, {
        "LatCtl_D_Rq": 1, "LatCtlCurv_No_Actl": 0.0209})
    h.emulator.receive(h.k * DT, CanFrame(0x3D3, bytes(data), 0))
    assert h.emulator.status()["eps"]["fault"].startswith("curvature")
    cs = h.run(0.1)
    assert cs.steerFaultTemporary


def test_ford_wrong_length_is_rejected():
    h = Harness("FORD_ESCAPE_MK4")
    h.engaged_for(0.2)
    h.emulator.receive(h.k * DT, CanFrame(0x186, b"\x00" * 7, 0))
    status = h.emulator.status()
    assert status["rejected"] == {"ACCDATA_dlc": 1}
    assert status["acc"]["fault"] == "ACCDATA dlc"


# ------------------------------------------------------------- the vehicle
@pytest.mark.parametrize("car", CARS)
def test_standing_car_does_not_move_under_steering(car):
    h = Harness(car)
    h.run(1.2)
    h.run(1.0, traction=0.0, steering=0.3, active=True)
    assert h.emulator.state == (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert h.emulator.standing


def test_driver_brake_cancels_cruise_and_blocks():
    h = Harness("TESLA_MODEL_3")
    h.engaged_for(1.0)
    h.emulator.set_driver(brake_pressed=True)
    cs = h.run(0.1)
    assert cs.brakePressed and not cs.cruiseState.enabled
    assert {"brake_pressed", "cruise_not_engaged"} <= set(h.port.blockers())
    with pytest.raises(AttributeError):
        h.emulator.set_driver(no_such_input=True)


def test_stock_lane_keeping_setting_blocks_tesla():
    h = Harness("TESLA_MODEL_3", driver=DriverInputs(stock_lane_keeping=True))
    h.run(1.2)
    assert "stock_lane_keeping_on" in h.port.blockers()


def test_emulator_refuses_time_going_backwards_and_bad_state():
    emulator = CarEmulator("FORD_ESCAPE_MK4", (0.0,) * 6)
    emulator.step(1.0)
    with pytest.raises(ValueError, match="backwards"):
        emulator.step(0.5)
    with pytest.raises(ValueError):
        CarEmulator("FORD_ESCAPE_MK4", (0.0, 0.0, math.nan, 0.0, 0.0, 0.0))


@pytest.mark.parametrize("car", CARS)
def test_emulator_sends_every_message_the_ports_car_state_reads(car):
    """The port's parsers register what CarState reads on its first update;
    the emulator sends each of them on that bus (Tesla, measured: DI_speed,
    DI_systemStatus, ESP_status, EPAS3S_sysStatus, DI_state, ESP_B,
    UI_warning on bus 0, SCCM_steeringAngleSensor, DAS_status, DAS_control,
    DAS_steeringControl, DAS_settings on bus 2)."""
    port = CarPort(car)
    port.update(0, [])
    read = {(parser.bus, state.name) for parser in port.interface.can_parsers.values()
            for state in parser.message_states.values()}
    read |= {(bus, name) for name, _, bus in get_profile(car).estimator_messages}
    sent = {(bus, name) for name, bus, _ in FRAMES[car]}
    assert read <= sent
    if car == "TESLA_MODEL_3":
        assert {name for bus, name in read if bus == 0} == {
            "DI_speed", "DI_systemStatus", "ESP_status", "EPAS3S_sysStatus", "DI_state", "ESP_B",
            "UI_warning", "ESP_wheelSpeeds"}


@pytest.mark.parametrize("car", CARS)
@pytest.mark.parametrize("u0", [0.5, 1.26, 10.0])
def test_the_emulated_car_turns_like_opendbcs_vehicle_model(car, u0):
    """Through the port and the emulated ECUs: a held road-wheel angle at a held
    speed yaws as opendbc's VehicleModel says, within 2 % (issue 22), at
    walking pace too (model (5)'s tyre floor made it 4-10× too much there).
    The angle: round-smooth's 0.29 rad on the Tesla, within the Ford's
    curvature range (0.02 1/m: 0.054 rad) on the Ford, 0.02 rad at 10 m/s."""
    from hil.vehicle.fidelity import yaw_rate_ratio

    delta = 0.02 if u0 > 5.0 else (0.29 if car == "TESLA_MODEL_3" else 0.05)
    h = Harness(car)
    h.run(1.2)
    mass = h.port.params.mass_kg
    rows = []
    for _ in range(1500):
        u = h.emulator.state[3]
        accel = min(1.5, max(-1.0, 0.25 + 4.0 * (u0 - u)))
        h.cycle(traction=accel * mass, steering=delta, active=True)
        truth = h.emulator.truth
        rows.append((truth.t_s, truth.u_mps, truth.r_radps, truth.steering_rad))
    t, u, r, d = (np.array(col) for col in zip(*rows))
    last = t >= t[-1] - 3.0
    assert abs(np.median(u[last]) / u0 - 1.0) < 0.05
    assert np.ptp(d[last]) == 0.0 and d[-1] == pytest.approx(delta, abs=2e-4)  # the port's LSB
    ratio = yaw_rate_ratio(car, t[last], u[last], r[last], d[last])
    assert ratio["samples"] > 100
    assert 0.98 <= ratio["min"] <= ratio["max"] <= 1.02, ratio
