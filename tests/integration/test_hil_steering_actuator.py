"""The plant's steering actuator on the bus (``hil run --plant-param
steering_rate_limit_radps=…``): the embedded run equals the offline
simulator with the same actuator, bit for bit; the applied δ never moves
faster than the limit; the safe state with the actuator adds no energy and
its steering rule acts on the command; the option on every engine and CLI."""
from __future__ import annotations

import csv
import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest
from hil_virtual_util import STEP_S, Rig

from hil.common.runfolder import load_samples
from hil.runner.embedded import run_embedded
from hil.runner.finalize import finalize_run
from hil.runner.options import OptionRefused, RunOptions, refuse_unsupported
from plant_emulator.actuator import ActuatorParams
from plant_emulator.safety import SafeStateParams

RATE_RADPS = 0.35  # a real actuator's road-wheel rate (docs/controller.md)
REACH_RAD = RATE_RADPS * STEP_S  # what the node computes: the largest move per sub-step
# |δ| <= 1 rad (the DBC range): one rounding of applied ± reach is at most half an
# ulp of 1 rad, the test's own difference another; 2^-52 bounds both
ROUNDING_RAD = 2.0 ** -52
EXACT_DURATION_S = 20.0  # ET-ACC is rate-limited into saturation well before this


def applied_rows(run_dir: Path) -> list[tuple[float, float]]:
    """The ``steering_applied`` rows of plant_applied.csv: (t, mean applied δ)."""
    with open(run_dir / "plant_applied.csv", newline="") as handle:
        return [(float(row["t_s"]), float(row["value"])) for row in csv.DictReader(handle)
                if row["command"] == "steering_applied"]


@pytest.fixture(scope="module", params=["et-acc", "et-acc-smooth"])
def limited_run(request, tmp_path_factory) -> tuple[str, Path]:
    run_dir = tmp_path_factory.mktemp(f"rate-limited-{request.param}")
    info = run_embedded(RunOptions(scenario="round", controller=request.param, run_dir=run_dir,
                                   duration_s=EXACT_DURATION_S,
                                   plant_params={"steering_rate_limit_radps": RATE_RADPS}))
    finalize_run(run_dir, info, plots=False)
    return request.param, run_dir


def test_the_rate_limited_run_is_the_offline_run_with_the_actuator(limited_run) -> None:
    """Exact: ``simulate(..., actuator=ActuatorParams(0.35))`` with the DBC's
    quantiser gives the controller the same state at every sample, the same
    triggers and commands, and the plant's recorded applied δ (the mean over
    each state period) is the offline applied δ, bit for bit."""
    from controller_app.law import make_controller
    from controller_app.law.reference import get_scenario
    from controller_app.law.types import Measurement
    from hil.common import quantise as q
    from hil.simulation.metrics import compute_metrics, tracking_errors
    from hil.simulation.simulator import Quantiser, simulate

    law, run_dir = limited_run
    offline = simulate(make_controller(law), get_scenario("round"), plant_dt_s=0.001,
                       duration_s=EXACT_DURATION_S,
                       quantise=Quantiser(q.quantise_measurement, q.quantise_commands),
                       actuator=ActuatorParams(RATE_RADPS))
    measured = np.array([q.quantise_measurement(Measurement(*row)) for row in offline.state])
    hil = load_samples(run_dir)
    names = ("x_m", "y_m", "psi_rad", "u_mps", "v_mps", "r_radps")
    assert np.array_equal(np.column_stack([hil[n] for n in names]), measured)
    assert np.array_equal(hil["traction_sent"].astype(bool), offline.traction_sent)
    assert np.array_equal(hil["steering_sent"].astype(bool), offline.steering_sent)
    assert np.array_equal(hil["traction_n"], offline.traction_n)
    assert np.array_equal(hil["steering_rad"], offline.steering_command_rad)  # the command
    rows = applied_rows(run_dir)
    n = len(offline.t_s)
    # one row per state period, stamped with its first instant: the samples' instants
    assert np.array_equal([t for t, _ in rows[:n]], hil["t_s"])
    applied = np.array([value for _, value in rows[:n]])
    assert np.array_equal(applied, offline.steering_rad)  # the road-wheel angle
    # the limit acts: the applied δ differs from the command in many samples
    assert np.count_nonzero(applied != hil["steering_rad"]) > n // 10
    summary = json.loads((run_dir / "plant_summary.json").read_text())["steering_actuator"]
    assert summary["rate_limit_radps"] == RATE_RADPS and summary["limited_steps"] > 0
    assert summary["max_step_rad"] <= REACH_RAD + ROUNDING_RAD
    run = json.loads((run_dir / "run.json").read_text())
    assert run["plant_params"] == {"steering_rate_limit_radps": RATE_RADPS}
    # metrics.json: the indices of (72) on the controller's samples (δ = the command)
    distance, heading = tracking_errors(measured[:, 0], measured[:, 1], measured[:, 2],
                                        offline.reference[:, 0], offline.reference[:, 1])
    expected = compute_metrics(offline.t_s, distance, heading, offline.traction_n,
                               offline.steering_command_rad, offline.traction_sent,
                               offline.steering_sent)
    metrics = json.loads((run_dir / "metrics.json").read_text())
    for key in ("mte_le_m", "mte_psi_rad", "mci_t_n", "mci_delta_rad", "tst_t", "tst_delta"):
        assert metrics[key] == expected[key], key


def _step_checked(rig: Rig, **alive: bool) -> None:
    """One plant step; the applied δ moved by the actuator's rule exactly."""
    previous = rig.plant.applied_steering_rad
    rig.step(**alive)
    command, applied = rig.plant.steering_command_rad, rig.plant.applied_steering_rad
    if command > previous + REACH_RAD:
        assert applied == previous + REACH_RAD
    elif command < previous - REACH_RAD:
        assert applied == previous - REACH_RAD
    else:
        assert applied == command
    assert abs(applied - previous) <= REACH_RAD + ROUNDING_RAD


def test_the_applied_steering_never_moves_faster_than_the_limit() -> None:
    """ET-ACC's δ pulses (≈ 0.11 rad per event): every sub-step the road-wheel
    angle moves by the limit·h at most, and lands on the command once it is
    within reach."""
    rig = Rig(duration_s=10.0, plant_overrides={"actuator": ActuatorParams(RATE_RADPS)})
    try:
        limited = 0
        while rig.now < 4.0 - 1e-12:
            _step_checked(rig)
            limited += rig.plant.steering_command_rad != rig.plant.applied_steering_rad
        assert limited > 100
    finally:
        rig.close()


def test_a_full_range_steering_jump_is_a_ramp_at_the_limit() -> None:
    """A valid δ command from 0 to -1 rad (the DBC's range): the wheels ramp at
    exactly the limit, 1 rad / (0.35 rad/s) = 2.857 s, then stay on the command."""
    from hil.common.codec import ControllerHeartbeat, SteeringCommand, TractionCommand

    rig = Rig(with_controller=False, initial_state=(0.0, 0.0, 0.0, 5.0, 0.0, 0.0),
              plant_overrides={"actuator": ActuatorParams(RATE_RADPS)})
    heartbeats = iter(range(10 ** 6))

    def heartbeat(rig: Rig) -> None:  # every 100 ms: the link stays armed
        if rig.k % 100 == 0:
            rig.injector.send(rig.codec.encode(ControllerHeartbeat(
                mode="running", armed=True, trigger_mode="event",
                counter=next(heartbeats) % 16)))

    try:
        heartbeat(rig)
        rig.injector.send(rig.codec.encode(TractionCommand(traction_n=0.0, counter=0)))
        rig.injector.send(rig.codec.encode(SteeringCommand(steering_rad=0.0, counter=0)))
        _step_checked(rig)
        assert rig.plant.supervisor.state == "active"
        rig.injector.send(rig.codec.encode(SteeringCommand(steering_rad=-1.0, counter=1)))
        steps = 0
        while rig.plant.applied_steering_rad != -1.0:
            heartbeat(rig)
            _step_checked(rig)
            assert rig.plant.steering_command_rad == -1.0
            steps += 1
            assert steps <= 3000
        assert steps == math.ceil(1.0 / REACH_RAD - 1e-9)  # 2858 sub-steps, the last one short
        for _ in range(50):
            heartbeat(rig)
            _step_checked(rig)
        assert rig.plant.applied_steering_rad == -1.0
        assert rig.plant.supervisor.state == "active"
    finally:
        rig.close()


def _silence_with_a_steering_jump(rig: Rig, steering_rad: float) -> None:
    """20 kN held and a steering jump commanded just before the controller goes
    silent (issue 9's worst held command, with the actuator mid-ramp)."""
    from hil.common.codec import SteeringCommand, TractionCommand
    from hil.common.quantise import quantise_commands

    rig.run_until(1.99)
    rig.injector.send(rig.codec.encode(TractionCommand(
        traction_n=20000.0, counter=rig.take_counter("traction"))))
    rig.injector.send(rig.codec.encode(SteeringCommand(
        steering_rad=steering_rad, counter=rig.take_counter("steering"))))
    rig.run_until(2.0)
    assert rig.plant.held_steering_rad == quantise_commands(0.0, steering_rad)[1]


@pytest.mark.parametrize("rule, return_rate_radps", [("hold", 0.1), ("return", 0.1),
                                                     ("return", 1.0)])
def test_the_safe_state_with_the_actuator_adds_no_energy(rule, return_rate_radps) -> None:
    """From the safe-state entry on: T <= 0 at every step, and the steering rule
    acts on the command from the road-wheel angle at the entry: ``hold`` stops
    the wheels there (they never carry on towards the 0.9 rad commanded before
    the fault), ``return`` brings them to 0 at the slower of the rule's rate and
    the actuator's; |δ| never grows. The stop is the offline safe stop through
    the same actuator, step for step."""
    from plant_emulator.actuator import steering_actuator_step
    from plant_emulator.loop import standstill
    from plant_emulator.model import VehicleParams, rk4_advance
    from plant_emulator.safety import safe_steering_rad, safe_traction_n

    safe = SafeStateParams(steering_rule=rule, steering_return_rate_radps=return_rate_radps)
    actuator = ActuatorParams(RATE_RADPS)
    rig = Rig(duration_s=30.0, plant_overrides={"actuator": actuator, "safe": safe})
    try:
        _silence_with_a_steering_jump(rig, 0.9)
        plant = rig.plant
        silence_steering = plant.applied_steering_rad
        while plant.supervisor.state != "safe":
            _step_checked(rig, controller_alive=False)
            assert rig.now < 2.5
        assert plant.supervisor.fault == "heartbeat_lost"
        assert plant.applied_traction_n <= 0.0
        entry_steering = plant.applied_steering_rad
        # mid-ramp: towards the 0.9 rad, not there (the limit acted during the 0.2 s)
        assert silence_steering < entry_steering < 0.9
        entry = (plant.state, plant.applied_traction_n, entry_steering)
        path, steering = [], [entry_steering]
        while plant.state[3] > 0.0:
            _step_checked(rig, controller_alive=False)
            assert plant.applied_traction_n <= 0.0  # no positive propulsion
            path.append(plant.state)
            steering.append(plant.applied_steering_rad)
            assert rig.now < 10.0
        assert all(abs(b) <= abs(a) for a, b in itertools.pairwise(steering))
        if rule == "hold":
            assert set(steering) == {entry_steering}
        else:
            rate = min(return_rate_radps, RATE_RADPS)
            moving = [abs(a) - abs(b) for a, b in itertools.pairwise(steering) if b != 0.0]
            assert moving and max(moving) <= rate * STEP_S + ROUNDING_RAD
            assert min(moving) >= rate * STEP_S - ROUNDING_RAD  # at that rate, not slower
        # the same stop offline: the rule's command through the actuator into model (5)
        state, traction, command, applied = entry[0], entry[1], entry_steering, entry_steering
        params, expected = VehicleParams(), []
        for _ in path:
            traction = safe_traction_n(traction, state[3], STEP_S, safe)
            command = safe_steering_rad(command, STEP_S, safe)
            applied = steering_actuator_step(applied, command, STEP_S, actuator)
            new_state = rk4_advance(state, traction, applied, STEP_S, 1, params)
            state = standstill(state) if new_state[3] < 0.0 else new_state
            expected.append(state)
        assert path == expected
    finally:
        rig.close()


def test_no_limit_is_the_plant_without_an_actuator() -> None:
    """The default actuator (no limit) applies the command itself, and the
    plant records no ``steering_applied`` row and no actuator counters."""
    rig = Rig(duration_s=3.0)
    try:
        while rig.now < 2.0 - 1e-12:
            rig.step()
            assert rig.plant.applied_steering_rad == rig.plant.steering_command_rad
        assert {row[1] for row in rig.applied} == {"traction", "steering"}
        assert rig.plant.summary()["steering_actuator"] == {
            "rate_limit_radps": None, "applied_rad": rig.plant.applied_steering_rad,
            "command_rad": rig.plant.steering_command_rad}
    finally:
        rig.close()


# ------------------------------------------------------------ the option
def test_hil_run_takes_the_plant_param(tmp_path: Path, capsys) -> None:
    from hil.cli import main

    out = tmp_path / "run"
    assert main(["run", "--scenario", "round", "--controller", "et-acc-smooth", "--duration",
                 "3", "--out", str(out), "--no-plots", "--no-busload", "--plant-param",
                 f"steering_rate_limit_radps={RATE_RADPS}", "--plant-param",
                 "mass_kg=1776"]) == 0
    run = json.loads((out / "run.json").read_text())
    assert run["plant_params"] == {"steering_rate_limit_radps": RATE_RADPS, "mass_kg": 1776}
    summary = json.loads((out / "plant_summary.json").read_text())
    assert summary["steering_actuator"]["rate_limit_radps"] == RATE_RADPS
    samples = load_samples(out)
    rows = applied_rows(out)
    assert len(rows) >= len(samples["t_s"])  # + the stop sequence's tail
    # the heavier plant is the plant the controller saw: the offline run with it
    from controller_app.law import make_controller
    from controller_app.law.reference import get_scenario
    from hil.common import quantise as q
    from hil.simulation.simulator import Quantiser, simulate
    from plant_emulator.model import VehicleParams

    offline = simulate(make_controller("et-acc-smooth"), get_scenario("round"), duration_s=3.0,
                       plant_dt_s=0.001, params=VehicleParams(mass_kg=1776.0),
                       quantise=Quantiser(q.quantise_measurement, q.quantise_commands),
                       actuator=ActuatorParams(RATE_RADPS))
    assert np.array_equal([value for _, value in rows[:len(offline.t_s)]], offline.steering_rad)
    assert np.array_equal(samples["traction_n"], offline.traction_n)


@pytest.mark.parametrize("argv, text", [
    (["--plant-param", "steering_rate_limit_radps=0"], "steering_rate_limit_radps must be > 0"),
    (["--plant-param", "steering_rate_limit_radps=-1"], "steering_rate_limit_radps must be > 0"),
    (["--plant-param", "steering_rate_limit_radps=inf"], "must be a finite number"),
    (["--plant-param", "steering_rate_limit_radps=fast"], "must be a number, got 'fast'"),
    (["--plant-param", "wheels=4"], "unknown plant parameter 'wheels'"),
    (["--plant-param", "mass_kg=-3"], "mass_kg must be finite and > 0"),
    (["--plant-param", "mass_kg"], "must be NAME=VALUE"),
    (["--car", "TESLA_MODEL_3", "--plant-param", "steering_rate_limit_radps=0.35"],
     "--plant-param is not supported by the chain run"),
])
def test_bad_plant_params_are_refused_in_one_line(argv, text, tmp_path: Path, capsys) -> None:
    from hil.cli import main

    for command in (["run", "--out", str(tmp_path / "run"), "--duration", "1"],
                    ["plant", "-i", "virtual", "-c", "bad-plant-param", "--duration", "0.1"]):
        if command[0] == "plant" and argv[0] != "--plant-param":
            continue  # engines are hil run's
        try:
            status = main(command + argv)
        except SystemExit as exc:  # refused while parsing
            status = exc.code
        err = capsys.readouterr().err
        assert status == 2, (command, argv)
        assert "Traceback" not in err
        lines = [line for line in err.splitlines() if line.strip()]
        assert len(lines) <= 3 and text in lines[-1], err  # argparse: usage lines + the error


def test_hil_plant_takes_the_plant_param(tmp_path: Path) -> None:
    """``hil plant`` (the process the processes engine starts) builds its
    actuator from --plant-param: alone on a bus it goes to the safe state with
    the limit in its summary."""
    import os

    from hil.cli import main

    summary = tmp_path / "plant.json"
    assert main(["plant", "-i", "virtual", "-c", f"plant-param-{os.getpid()}", "--duration",
                 "0.5", "--summary", str(summary), "--plant-param",
                 "steering_rate_limit_radps=0.35"]) == 0
    data = json.loads(summary.read_text())
    assert data["steering_actuator"]["rate_limit_radps"] == 0.35
    assert data["supervision"]["fault"] == "never_armed"


def test_each_engine_takes_or_refuses_the_plant_params() -> None:
    """The processes engine hands them to ``hil plant`` in its config file
    (exactly: the floats' repr); the engines without a plant emulator refuse them."""
    from hil.runner.nodeconfig import NodeConfig

    options = RunOptions(plant_params={"steering_rate_limit_radps": 0.35, "mass_kg": 1776},
                         plant_overrides={"actuator": ActuatorParams(0.1 + 0.2)})
    shipped = NodeConfig.from_json(json.loads(json.dumps(
        NodeConfig(node="plant", run=options).to_json()))).run
    assert shipped.plant_params == options.plant_params
    assert shipped.plant_overrides == options.plant_overrides  # the dataclass, bit for bit
    for engine in ("embedded", "threads", "processes"):
        refuse_unsupported(engine, options)
    for engine in ("chain", "processes-chain"):
        with pytest.raises(OptionRefused, match=r"(--plant-param|plant overrides) is not supp"):
            refuse_unsupported(engine, options)
        with pytest.raises(OptionRefused, match="--plant-param is not supported"):
            refuse_unsupported(engine, RunOptions(plant_params=options.plant_params))


def test_the_threads_engine_takes_the_plant_params(tmp_path: Path) -> None:
    """Wired once (hil.runner.nodes.build_plant): the threads run's plant has the
    limit and model (5)'s mass it was given."""
    from hil.runner.run import run

    info = run(RunOptions(scenario="round", run_dir=tmp_path, duration_s=1.0, engine="threads",
                          plant_params={"steering_rate_limit_radps": 0.35, "mass_kg": 1776.0}))
    plant = json.loads((tmp_path / "plant_summary.json").read_text())
    assert info["mode"] == "threads" and info["plant_params"]["mass_kg"] == 1776.0
    assert plant["steering_actuator"]["rate_limit_radps"] == 0.35
    assert plant["steering_actuator"]["limited_steps"] > 0  # the round run steers at once


def test_the_plant_params_by_name() -> None:
    from plant_emulator.params import plant_parameters

    vehicle, actuator = plant_parameters({"steering_rate_limit_radps": 0.35, "mass_kg": 1776})
    assert actuator.steering_rate_limit_radps == 0.35 and vehicle.mass_kg == 1776.0
    assert isinstance(vehicle.mass_kg, float)
    vehicle, actuator = plant_parameters({})
    assert math.isinf(actuator.steering_rate_limit_radps)
    with pytest.raises(ValueError, match="must be a number"):
        plant_parameters({"mass_kg": True})
