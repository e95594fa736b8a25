"""A node process's config file (hil.runner.nodeconfig): the run's options
cross it exactly, a hostile or broken file is refused in one line; the
capability table: what each engine still refuses, and nothing else."""
from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import pytest

from hil.common.rttuning import LoopTuning
from hil.link.safety import CommandLimits
from hil.runner.nodeconfig import NOT_SHIPPED, NodeConfig, NodeConfigError
from hil.runner.options import UNSUPPORTED, RunOptions, refusals
from plant_emulator.actuator import ActuatorParams
from plant_emulator.safety import SafeStateParams


def _every_field_changed() -> RunOptions:
    """Every shippable field away from its default (floats that do not round-trip
    through a short decimal, inf, nested dataclasses)."""
    return RunOptions(
        scenario="sudden", controller="et-dac", run_dir=Path("/tmp/x y"), trigger_mode="periodic",
        duration_s=0.1 + 0.2, log_name="bus.blf", controller_overrides={"gamma": 1 / 3, "b": True},
        limits=CommandLimits(traction_max_n=1234.5678901234567),
        heartbeat_period_s=0.07, heartbeat_bcm=True, state_timeout_s=0.2, rt_priority=50,
        tuning=LoopTuning(gc="auto", cpus=(0,), prepare_s=0.0005, mlock=True),
        controller_cpus=(1,), engine="processes", time_scale=0.5, ready_timeout_s=120.0,
        spawn="exec", arm=True, realtime=True, transport_delay=True,
        plant_overrides={"actuator": ActuatorParams(0.35),
                         "safe": SafeStateParams(), "step_s": 0.001},
        plant_params={"steering_rate_limit_radps": math.inf, "mass_kg": 1776.0},
        waypoint_speed_mps=2.5, node_options={"zenoh": {"prefix": "p", "connect": ["tcp/x"]},
                                              "link_keys": {"secoc": "file.key"}},
        bus_config={"interface": "socketcan", "channel": "vcan0", "bitrate": 500000},
        controller_fault="tx:drop=0.1", plant_fault="rx:delay=2ms", car_fault="tx:drop=0.3",
        fault_seed=7,
        car="TESLA_MODEL_3", car_bus_config={"interface": "socketcan", "channel": "vcan1"},
        adas_bus_config={"interface": "socketcan", "channel": "vcan2"}, ins=(0.1 + 0.2, 0.003))


def test_every_run_option_crosses_the_config_file_exactly(tmp_path: Path) -> None:
    options = _every_field_changed()
    defaults = RunOptions()
    for f in dataclasses.fields(RunOptions):
        if f.name not in NOT_SHIPPED:
            assert getattr(options, f.name) != getattr(defaults, f.name), f.name
    config = NodeConfig(node="plant", run=options, bus=dict(options.bus_config),
                        car_buses={0: {"interface": "virtual", "channel": "c"}},
                        files={"summary": str(tmp_path / "s.json")}, duration_s=None,
                        tuning=LoopTuning(rt_priority=10), spin_s=1e-4, fault="tx:drop=0.5",
                        fault_seed=3)
    back = NodeConfig.load(config.write(tmp_path / "node.plant.json"))
    assert back == config  # every field, floats bit for bit, tuples and dataclasses rebuilt
    assert back.run.plant_overrides["actuator"] == ActuatorParams(0.35)
    assert back.run.tuning.cpus == (0,) and back.run.controller_cpus == (1,)


@pytest.mark.parametrize("text, message", [
    ("[1, 2]", "a JSON object expected"),
    ("{", "is not JSON"),
    ('{"node": "plant", "bogus": 1}', "unknown key(s) bogus"),
    ('{"node": "plant", "run": {"nope": 1}}', "run options have no field 'nope'"),
    ('{"node": "plant", "run": {"limits": {"__dataclass__": "os:system"}}}',
     "which is not the project's"),
    ('{"node": "plant", "run": {"limits": {"__dataclass__": "hil.common.bus:open_bus"}}}',
     "not a dataclass"),
    ('{"node": "plant", "run": {"limits": {"__dataclass__": "hil.link.safety:CommandLimits",'
     ' "x": 1}}}', "CommandLimits has no field 'x'"),
    ('{"run": {}}', "missing key 'node'"),
    ('{"node": "plant", "fault_seed": "x"}', "invalid literal"),
])
def test_a_broken_or_hostile_config_is_refused_in_one_line(tmp_path: Path, text: str,
                                                           message: str) -> None:
    path = tmp_path / "node.json"
    path.write_text(text)
    with pytest.raises(NodeConfigError) as exc:
        NodeConfig.load(path)
    assert message in str(exc.value) and "\n" not in str(exc.value)


def test_a_config_for_another_node_is_refused(tmp_path: Path, capsys) -> None:
    from hil.cli import main

    path = NodeConfig(node="controller").write(tmp_path / "node.json")
    assert main(["plant", "--node-config", str(path)]) == 2
    assert capsys.readouterr().err.strip() == \
        f"hil plant: {path} configures the node 'controller', not 'plant'"


#: what each engine still refuses (engine, option): process mechanics where there
#: are no processes, real-clock features on the simulated clock, a plant where
#: there is none, what cannot cross into another process
REMAINING = {
    ("embedded", "spawn"), ("embedded", "ready_timeout_s"), ("embedded", "heartbeat_bcm"),
    ("embedded", "rt_priority"), ("embedded", "time_scale"), ("embedded", "tuning"),
    ("embedded", "controller_cpus"), ("embedded", "car"), ("embedded", "car_fault"),
    ("embedded", "ins"),
    ("threads", "spawn"), ("threads", "ready_timeout_s"), ("threads", "transport_delay"),
    ("threads", "car"), ("threads", "car_fault"), ("threads", "ins"),
    ("chain", "spawn"), ("chain", "ready_timeout_s"), ("chain", "car_bus_config"),
    ("chain", "adas_bus_config"), ("chain", "heartbeat_bcm"), ("chain", "rt_priority"),
    ("chain", "time_scale"), ("chain", "tuning"), ("chain", "controller_cpus"),
    ("chain", "transport_delay"), ("chain", "plant_overrides"), ("chain", "plant_params"),
    ("processes", "transport_delay"), ("processes", "sink"), ("processes", "car_fault"),
    ("processes", "ins"),  # the INS is emulated in the embedded chain
    ("processes-chain", "plant_overrides"), ("processes-chain", "plant_params"),
}


def test_the_capability_table_is_what_remains() -> None:
    table = {(engine, name) for engine, rules in UNSUPPORTED.items() for name in rules}
    assert table == REMAINING


def test_paced_runs_take_the_real_clock_options_and_the_simulated_ones_do_not() -> None:
    paced = RunOptions(realtime=True, rt_priority=10, time_scale=0.5)
    assert refusals("embedded", paced) == refusals("chain", paced) == []
    simulated = dataclasses.replace(paced, realtime=False)
    assert [m.split(" is ")[0] for m in refusals("embedded", simulated)] == \
        ["--rt-priority", "--time-scale"]


def test_what_used_to_be_refused_is_wired_into_every_engine() -> None:
    """Faults, plant parameters and overrides, extra parts and a sink, the time
    scale, the waypoint speed: taken by the engines that have the node."""
    wired = RunOptions(controller_fault="tx:drop=0.1", plant_fault="rx:drop=0.1",
                       plant_params={"mass_kg": 1800.0}, plant_overrides={"step_s": 0.001},
                       parts=(lambda ctx: None,), waypoint_speed_mps=2.0, realtime=True,
                       time_scale=0.5, heartbeat_bcm=True)
    assert refusals("threads", wired) == []
    assert refusals("processes", dataclasses.replace(wired, parts=())) == []
    chain = RunOptions(controller_fault="tx:drop=0.1", plant_fault="rx:drop=0.1",
                       parts=(lambda ctx: None,), realtime=True, time_scale=0.5)
    assert refusals("chain", chain) == refusals("processes-chain", chain) == []


def test_the_flag_table_is_the_one_place_a_flag_meets_its_field() -> None:
    """Every RunOptions field has its flag (or its reason for none) in one table."""
    from hil.runner.cli import OPTION_FLAGS

    names = {f.name for f in dataclasses.fields(RunOptions)}
    assert names - set(OPTION_FLAGS) <= {"run_dir", "duration_s", "log_name", "node_options",
                                         "progress", "should_stop"}
    assert set(OPTION_FLAGS) <= names
    assert json.dumps(sorted(OPTION_FLAGS))  # plain data


def test_the_controller_process_opens_its_zenoh_sink_from_the_config(monkeypatch) -> None:
    """``--zenoh`` and its session options on hil run become node_options["zenoh"]
    (what replaced the rebuilt ``--zenoh ...`` command line); the controller's
    shell opens its sink from them with the run's metadata."""
    import argparse

    from hil.cli.app import build_parser
    from hil.cli.cmd_controller import node_config
    from hil.runner import nodeprocess

    args = build_parser(only="controller").parse_args([
        "controller", "-i", "virtual", "-c", "z", "--zenoh", "--prefix", "p", "--vehicle",
        "bench7", "-e", "tcp/127.0.0.1:7447", "--mode", "client"])
    config = node_config(args)
    back = NodeConfig.from_json(json.loads(json.dumps(config.to_json())))
    settings = back.run.node_options["zenoh"]
    assert settings == {"prefix": "p", "vehicle": "bench7", "zenoh_mode": "client",
                        "zenoh_connect": ["tcp/127.0.0.1:7447"], "zenoh_listen": None,
                        "zenoh_config": None}
    seen = {}
    monkeypatch.setattr("hil.telemetry.runpart.sink_from_args",
                        lambda ns: seen.setdefault("args", ns))
    setup = argparse.Namespace(trigger_mode="event")
    assert nodeprocess._zenoh_sink(back.run, setup) is seen["args"]
    ns = seen["args"]
    assert (ns.zenoh, ns.prefix, ns.vehicle, ns.zenoh_connect, ns.scenario, ns.trigger_mode) \
        == (True, "p", "bench7", ["tcp/127.0.0.1:7447"], "round", "event")
    assert nodeprocess._zenoh_sink(RunOptions(), setup) is None  # no --zenoh: no sink
