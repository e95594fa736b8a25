"""The whole chain (``hil run --car``): controller →(event-triggered, the
project's DBC)→ vehicle gateway →(the car's DBC via opendbc)→ car emulator,
embedded on python-can ``virtual`` buses and one simulated clock.

The chain equals, sample for sample and exactly, the car-side closed loop
(:func:`hil.vehicle.closed_loop.run_closed_loop`, no link) with the link modelled
(:class:`hil.vehicle.closed_loop.LinkModel`: the DBC's quantisation, the
controller's limiter, the hold between triggers, engagement on the first
command): the gateway adds nothing the model does not name. Its safety:
heartbeat loss disengages the car within the stated deadline; a car-side
disengage faults the link, and the controller; a non-test car bus is refused.
"""
from __future__ import annotations

import itertools
import json
import math
from collections import defaultdict
from pathlib import Path

import can
import numpy as np
import pytest

pytest.importorskip("opendbc", reason="opendbc (the 'car' extra, Python >= 3.11, < 3.13) "
                    "is not installed")

from opendbc.can import CANParser

from hil.cli import main
from hil.common.codec import Codec
from hil.common.recorder import run_time_s
from hil.common.runfolder import load_samples, log_time_offset_of
from hil.runner.chain import align_truth, car_knowledge, run_chain
from hil.runner.finalize import finalize_run
from hil.runner.options import OptionRefused, RunOptions
from hil.simulation.metrics import compute_metrics, tracking_errors
from hil.vehicle.car_emulator import CarEmulator, CarEmulatorNode
from hil.vehicle.cars import get_profile
from hil.vehicle.closed_loop import LinkModel, run_closed_loop
from hil.vehicle.dbcview import FrameView
from hil.vehicle.gateway import GatewayConfig, GatewayNode, open_car_side
from tests.linkids import HEX_D

STATE = ("x_m", "y_m", "psi_rad", "u_mps", "v_mps", "r_radps")
_TAG = itertools.count()


@pytest.mark.slow
@pytest.mark.parametrize("car,scenario,ins", [("TESLA_MODEL_3", "round-smooth", None),
                                              ("FORD_ESCAPE_MK4", "round-r60", None),
                                              # an INS on the car: the same fixes, fused
                                              ("TESLA_MODEL_3", "round-smooth", (0.01, 0.003))])
def test_chain_equals_the_car_side_closed_loop_with_the_link_modelled(tmp_path, car, scenario,
                                                                      ins):
    from hil.vehicle.ins import EmulatedIns

    duration = 10.0
    info = run_chain(RunOptions(scenario=scenario, run_dir=tmp_path, duration_s=duration,
                                car=car, ins=ins))
    metrics = finalize_run(tmp_path, info, plots=False)
    truth = load_samples(tmp_path, "truth.csv")
    samples = load_samples(tmp_path)
    direct = run_closed_loop(car, scenario, duration_s=duration, link=LinkModel.of_the_dbc(),
                             ins=None if ins is None else EmulatedIns(*ins))
    n = samples["t_s"].size
    # the closed loop also takes the sample at τ = duration; the chain stops before it
    assert n == round(duration / 0.01) and direct.t_s.size == n + 1
    assert np.allclose(samples["t_s"], direct.t_s[:n], rtol=0, atol=1e-12)
    for i, name in enumerate(STATE):
        assert np.array_equal(truth[name], direct.truth[:n, i]), name
    assert np.array_equal(samples["traction_n"], direct.traction_n[:n])
    assert np.array_equal(samples["steering_rad"], direct.steering_rad[:n])
    assert np.array_equal(samples["traction_sent"].astype(bool), direct.traction_sent[:n])
    # so the indices are the same numbers, computed on the same samples
    le, pe = tracking_errors(direct.truth[:n, 0], direct.truth[:n, 1], direct.truth[:n, 2],
                             direct.reference[:n, 0], direct.reference[:n, 1])
    same = compute_metrics(direct.t_s[:n], le, pe, direct.traction_n[:n],
                           direct.steering_rad[:n], direct.traction_sent[:n],
                           direct.steering_sent[:n], start_s=5.0)
    for key in ("tst_t", "tst_delta"):
        assert metrics[key] == same[key], key
    for key in ("mte_le_m", "mte_psi_rad", "mci_t_n", "mci_delta_rad"):
        # equal samples; the means are summed in another order (run folder vs arrays)
        assert metrics[key] == pytest.approx(same[key], rel=1e-12, abs=0), key
    # engaged at every sample but the first (the car engages on the first command)
    assert np.array_equal(truth["car_engaged"], (np.arange(n) > 0).astype(float))
    assert metrics["fault"] is None


def test_chain_run_folder_from_the_command_line(tmp_path, capsys):
    out = tmp_path / "tesla"
    assert main(["run", "--car", "TESLA_MODEL_3", "--scenario", "round-smooth",
                 "--duration", "6", "--out", str(out), "--no-plots"]) == 0
    printed = capsys.readouterr().out
    assert "car bus-load report" in printed and "car TESLA_MODEL_3: engaged" in printed
    for name in ("bus.log", "car_bus.log", "adas_bus.log", "truth.csv", "samples.csv",
                 "triggers.csv", "metrics.json", "run.json", "gateway_summary.json",
                 "car_summary.json", "busload.md", "car_busload.md", "plant_applied.csv"):
        assert (out / name).is_file(), name
    metrics = json.loads((out / "metrics.json").read_text())
    run = json.loads((out / "run.json").read_text())
    assert run["mode"] == "chain" and run["car"] == "TESLA_MODEL_3"
    for key in ("estimator_position_rms_m", "estimator_heading_rms_rad", "car_clamps",
                "mci_t_applied_n", "car_engaged_fraction"):
        assert key in metrics, key
    assert 0.0 < metrics["estimator_position_rms_m"] < 0.05
    # the car port clamps the start transient (Tesla: angle rate, acceleration and jerk)
    assert metrics["car_clamps"]["steering_clamped"] > 0
    assert load_samples(out, "truth.csv")["t_s"].size == load_samples(out)["t_s"].size
    car_load = json.loads((out / "car_busload.json").read_text())
    ids = {e["id"]: e for e in car_load["buses"][0]["ids"]}
    assert ids["0x488"]["name"] == "DAS_steeringControl"
    # the link carries the event-triggered commands, fewer than one per sample
    gateway = json.loads((out / "gateway_summary.json").read_text())
    assert 0 < gateway["frames_received"][HEX_D] < 600 and gateway["rejected_total"] == 0
    _check_car_bus_log(out / "car_bus.log", "TESLA_MODEL_3")


def _check_car_bus_log(path: Path, car: str) -> None:
    """Every frame of the run's car-bus log passes opendbc's CANParser for the
    car (checksums, counters); the port's command messages come at their
    period exactly (simulated time stamps)."""
    profile = get_profile(car)
    frames = list(can.LogReader(str(path)))
    assert frames
    offset = log_time_offset_of(path.parent)  # epoch times in the log: offset + t
    assert offset is not None and frames[0].timestamp >= offset > 1.7e9
    addresses = sorted({m.arbitration_id for m in frames})
    parser = CANParser(profile.dbc, [(a, 0) for a in addresses], profile.car_bus)
    stamps = defaultdict(list)
    for msg in frames:
        t_s = run_time_s(msg.timestamp, offset)
        updated = parser.update([(int(round(t_s * 1e9)), [
            (msg.arbitration_id, bytes(msg.data), profile.car_bus)])])
        assert updated == {msg.arbitration_id}, f"0x{msg.arbitration_id:X} at {t_s}"
        stamps[msg.arbitration_id].append(t_s)
    assert all(s.counter_fail == 0 for s in parser.message_states.values())
    for spec in profile.commands:
        if spec.monitored:
            assert np.allclose(np.diff(stamps[spec.address]), spec.period_s, rtol=0,
                               atol=1e-9), spec.name


class Chain:
    """The embedded chain's parts, stepped by the test (10 ms, simulated)."""

    def __init__(self, car: str, scenario: str = "round-smooth") -> None:
        from controller_app.loop import ControllerNode
        from hil.runner.setup import get_scenario, make_law

        tag = next(_TAG)
        self.codec = Codec()
        self.scenario = get_scenario(scenario)
        self.profile = get_profile(car)
        self.link = [can.Bus(interface="virtual", channel=f"chain-link-{tag}",
                             preserve_timestamps=True) for _ in range(3)]
        ends = {role: {} for role in ("emulator", "side")}
        for number in sorted({self.profile.car_bus, self.profile.adas_bus}):
            for by_number in ends.values():
                by_number[number] = can.Bus(interface="virtual",
                                             channel=f"chain-car{number}-{tag}",
                                             preserve_timestamps=True)
        self.car_buses = [b for group in ends.values() for b in group.values()]
        self.emulator = CarEmulator(car, self.scenario.initial_state)
        self.node = CarEmulatorNode(self.emulator, ends["emulator"])
        self.side = open_car_side(car, ends["side"], self.scenario.initial_state)
        self.gateway = GatewayNode(self.link[1], self.codec, self.side,
                                   GatewayConfig.from_codec(self.codec))
        law, _ = make_law("et-acc", None, car_knowledge(self.side.port.params))
        self.controller = ControllerNode(self.link[0], self.codec, law,
                                         self.scenario.reference,
                                         initial_psi_rad=self.scenario.initial_state[2])
        self.heartbeat_id = self.codec.spec(self.codec.messages_of_class("heartbeat")[0]).frame_id
        self.last_heartbeat_s: float | None = None
        self.k = 0
        self.controller_silent = False
        self.accel = FrameView.of(self.profile.dbc, self.profile.command(
            "DAS_control" if car == "TESLA_MODEL_3" else "ACCDATA").address)
        self.positive_accel_after: list[float] = []  # accel requests > 0 after a disengage

    def step(self) -> float:
        t = self.k * 0.01
        self.node.step(t)
        self.gateway.step(t)
        if not self.controller_silent:
            self.controller.step(t)
        while (msg := self.link[2].recv(timeout=0.0)) is not None:
            if msg.arbitration_id == self.heartbeat_id:
                self.last_heartbeat_s = msg.timestamp
        self.k += 1
        return t

    def run_until(self, condition, limit_s: float) -> float:
        while self.k * 0.01 <= limit_s:
            t = self.step()
            if condition():
                return t
        raise AssertionError(f"not reached within {limit_s} s")

    def close(self) -> None:
        for bus in self.link + self.car_buses:
            bus.shutdown()


@pytest.mark.parametrize("car", ["TESLA_MODEL_3", "FORD_ESCAPE_MK4"])
def test_heartbeat_loss_disengages_the_car_within_the_deadline(car):
    chain = Chain(car, "round-smooth" if car == "TESLA_MODEL_3" else "round-r60")
    try:
        chain.run_until(lambda: chain.emulator.car.eps_active, 5.0)
        chain.run_until(lambda: chain.k * 0.01 >= 3.0, 5.0)
        assert chain.side.status().engaged and chain.gateway.supervisor.state == "active"
        chain.controller_silent = True  # the controller process hangs: nothing more on the link
        silenced_s = chain.last_heartbeat_s
        off_s = chain.run_until(lambda: not chain.emulator.car.eps_active, 5.0)
        config = chain.gateway.config.link
        steering_period = chain.profile.commands[0].period_s
        # the gateway's timeout check runs every 10 ms cycle; the car port's next
        # steering frame carries the disengage; the emulated EPS acts on it in its
        # next cycle
        deadline = config.heartbeat_timeout_s + 0.01 + steering_period + 0.01
        assert off_s - silenced_s <= deadline + 1e-9, (off_s - silenced_s, deadline)
        assert chain.gateway.supervisor.fault == "heartbeat_lost"
        assert chain.gateway.car_disengages == 1
        # no acceleration above zero is asked for once disengaged
        sent_after = []
        for _ in range(100):
            chain.step()
            sent_after.append(chain.side.status().engaged)
        assert not any(sent_after) and not chain.emulator.car.eps_active
        assert chain.emulator.applied[0] <= 0.0
    finally:
        chain.close()


def test_a_car_side_disengage_faults_the_link_and_the_controller():
    chain = Chain("TESLA_MODEL_3")
    try:
        chain.run_until(lambda: chain.emulator.car.eps_active, 5.0)
        chain.run_until(lambda: chain.k * 0.01 >= 3.0, 5.0)
        chain.emulator.set_driver(brake_pressed=True)  # the driver brakes: the car port blocks
        chain.run_until(lambda: chain.controller.fault_reason is not None, 5.0)
        assert chain.gateway.supervisor.fault == "car_disengaged"
        assert chain.controller.fault_reason == "plant_safe_state:car_disengaged"
        status = chain.side.status()
        assert not status.engaged and "brake_pressed" in status.blockers
        chain.emulator.set_driver(brake_pressed=False)
        for _ in range(100):  # the car stays off until the controller re-arms
            chain.step()
            assert not chain.side.status().engaged
    finally:
        chain.close()


def test_a_blocker_at_the_arming_keeps_the_car_off_and_is_counted():
    """The driver brakes before the controller arms: the link goes active, the
    car stays off, and the car side's summary says why, cycle by cycle."""
    chain = Chain("TESLA_MODEL_3")
    try:
        chain.emulator.set_driver(brake_pressed=True)
        chain.run_until(lambda: chain.gateway.supervisor.state == "active", 5.0)
        before = chain.side.summary()["blocked_cycles"].get("brake_pressed", 0)
        for _ in range(50):
            chain.step()
        summary = chain.side.summary()
        assert not chain.side.status().engaged and summary["engagements"] == 0
        assert summary["blocked_cycles"]["brake_pressed"] - before == 50
        assert summary["blocked_cycles"]["cruise_not_engaged"] >= 50  # the brake cancelled it
    finally:
        chain.close()


@pytest.mark.parametrize("argv,code,message", [
    (["gateway", "--car", "TESLA_MODEL_3", "-c", "vcan0", "--car-interface",
      "socketcan", "--car-channel", "can0", "--adas-channel", "can1"], 3, "not a test bus"),
    (["gateway", "--car", "TESLA_MODEL_3", "-c", "x", "--car-channel", "y"], 2,
     "give --adas-channel"),
    (["car", "--car", "TESLA_MODEL_3", "-i", "socketcan", "-c", "can0",
      "--adas-channel", "can1"], 2, "test buses only"),
    (["run", "--car-channel", "vcan1"], 2, "need --car"),
    (["run", "--car", "TESLA_MODEL_3", "--car-channel", "vcan1"], 2, "virtual buses"),
    (["run", "--car", "TESLA_MODEL_3", "--interface", "socketcan", "--channel", "vcan0",
      "--car-interface", "socketcan", "--car-channel", "can0", "--adas-channel", "can1"], 2,
     "emulates the car"),
    (["run", "--car", "TOYOTA_RAV4"], 2, "invalid choice"),
])
def test_refusals_are_one_line(tmp_path, capsys, argv, code, message):
    if argv[0] == "run":
        argv = [*argv, "--out", str(tmp_path / "r")]
    try:
        status = main(argv)
    except SystemExit as exc:  # argparse's usage errors
        status = exc.code
    err = capsys.readouterr().err.strip()
    assert status == code
    assert message in err and len(err.splitlines()) == 1, err


def test_the_embedded_chain_refuses_what_it_cannot_do(tmp_path):
    with pytest.raises(OptionRefused, match="--time-scale"):
        run_chain(RunOptions(run_dir=tmp_path, car="TESLA_MODEL_3", time_scale=0.5))
    with pytest.raises(ValueError, match=r"options.car"):
        run_chain(RunOptions(run_dir=tmp_path))


def test_align_truth_interpolates_on_the_shared_clock(tmp_path):
    """Processes: the car emulator's truth on its own clock, the controller's
    samples on its own; both on CLOCK_MONOTONIC, at time scale 0.5."""
    from hil.common.runfolder import SAMPLE_COLUMNS, TRUTH_COLUMNS

    scale, origin, first = 0.5, 1000.0, 0.73
    mono = 990.0 + 0.02 * np.arange(2000)  # the emulator's steps (10 ms simulated)
    with open(tmp_path / "car_truth.csv", "w") as handle:
        handle.write(",".join((*TRUTH_COLUMNS, "monotonic_s")) + "\n")
        for k, m in enumerate(mono):
            psi = (0.3 * m) % (2 * math.pi)  # wrapped: the alignment unwraps it
            handle.write(",".join(repr(float(v)) for v in (
                k * 0.01, 2.0 * m, -m, psi, 1.0, 0.0, 0.3, 100.0, 0.01, float(k >= 600),
                m)) + "\n")
    t = 0.01 * np.arange(500)
    with open(tmp_path / "samples.csv", "w") as handle:
        handle.write(",".join(SAMPLE_COLUMNS) + "\n")
        for value in t:
            handle.write(",".join([repr(float(value))] + ["0"] * (len(SAMPLE_COLUMNS) - 1)) + "\n")
    assert align_truth(tmp_path, origin, first, scale) == 500
    truth = load_samples(tmp_path, "truth.csv")
    at = origin + (first + t) / scale
    assert np.allclose(truth["x_m"], 2.0 * at, rtol=0, atol=1e-9)
    assert np.allclose(np.mod(truth["psi_rad"], 2 * math.pi), np.mod(0.3 * at, 2 * math.pi),
                       rtol=0, atol=1e-9)
    engaged_from = 990.0 + 0.02 * 600
    assert np.array_equal(truth["car_engaged"], (at >= engaged_from - 1e-12).astype(float))


def test_the_car_is_resolved_once_and_shared(tmp_path, monkeypatch) -> None:
    """One run_chain asks opendbc for the car's CarParams once; the emulator, the
    port, the car side and the estimator share that one resolved car."""
    import hil.runner.nodes as nodes
    import hil.vehicle.carport as carport

    opened, built = [], {}
    real_open = carport._open_car_params
    monkeypatch.setattr(carport, "_open_car_params",
                        lambda *a: opened.append(a[0].platform) or real_open(*a))
    real_emulator, real_gateway = nodes.build_car_emulator, nodes.build_gateway

    def emulator(setup, car, buses):
        built["emulator"] = real_emulator(setup, car, buses)
        return built["emulator"]

    def gateway(*args):
        built["gateway"] = real_gateway(*args)
        return built["gateway"]

    monkeypatch.setattr("hil.runner.chain.build_car_emulator", emulator)
    monkeypatch.setattr("hil.runner.chain.build_gateway", gateway)
    run_chain(RunOptions(scenario="round-smooth", run_dir=tmp_path, duration_s=0.5,
                         car="TESLA_MODEL_3"))
    assert opened == ["TESLA_MODEL_3"]  # get_params once
    port = built["gateway"].car.port
    assert built["emulator"].emulator.port_params is port.params is port.car.params
    assert built["emulator"].emulator.profile is port.profile
    assert port.car_params is port.car.car_params  # one CarParams for the port and the side
