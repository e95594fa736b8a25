"""Recorder, plant and controller as separate processes (``hil record``,
``hil plant``, ``hil controller``, each given its configuration file,
``hil <node> --node-config run_dir/node.<name>.json``; forked from this
process once it has their imports, or new interpreters) on one bus
(SocketCAN, or udp_multicast inside a private network namespace), each on
its own monotonic clock (a chain run: ``hil car``
and ``hil gateway`` in the plant's place, on the link bus and the car's
buses). The recorders start first, then the vehicle side and the controller
together, each waited for (ready file); the run ends when the controller
finishes its stop sequence; then the vehicle side and the recorders get
SIGINT. A signal to this process (``should_stop``) is passed on to the
controller as SIGINT: it runs its stop sequence and the run folder is
completed as usual, marked as interrupted."""
from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from hil.common.process import ForkRefused, fork_module, wait_ready
from hil.common.runfolder import (
    APPLIED,
    CAR_COMMANDS,
    CAR_LOGS,
    CAR_SUMMARY,
    CAR_TRUTH,
    CONTROLLER_SUMMARY,
    FAULTS_SUMMARY,
    GATEWAY_SUMMARY,
    PLANT_SUMMARY,
    RECORDER_SUMMARY,
    write_json,
)
from hil.common.runparts import RunContext, RunPart, stop_parts, stop_process
from hil.common.secoc import KEY_ENV as SECOC_KEY_ENV
from hil.runner.nodeconfig import NodeConfig
from hil.runner.nodeprocess import COMMANDS
from hil.runner.nodes import CAR, CONTROLLER, GATEWAY, PLANT, RECORDER, node_fault, resolved_car
from hil.runner.options import OptionRefused, RunOptions, refuse_unsupported, replace
from hil.runner.setup import prepare, run_info

logger = logging.getLogger(__name__)


def shippable(bus_config: dict[str, Any]) -> dict[str, Any]:
    """The parts of a python-can config a node's config file carries (JSON values)."""
    return {k: v for k, v in bus_config.items() if isinstance(v, (str, int, float, bool))}


# what the node processes import (their subcommands import them lazily): with
# spawn "fork" this process imports them once and every node starts with them
_NODE_MODULES = ("hil.common.bus", "hil.common.clock", "hil.common.codec",
                 "hil.common.nodeloop", "hil.common.recorder", "hil.common.runfolder",
                 "hil.link.safety", "hil.runner.cli", "hil.runner.nodeprocess",
                 "hil.runner.setup", "controller_app.loop", "hil.telemetry.runpart")
_PLANT_MODULES = ("plant_emulator.loop", "plant_emulator.params")
_CAR_MODULES = ("hil.vehicle.gateway", "hil.vehicle.carside", "hil.vehicle.car_emulator")


def preload_node_modules(car: bool) -> None:
    """Import what the nodes of a run import (and compile or load the model's
    JIT), so that forked nodes inherit it."""
    import importlib

    for name in (*_NODE_MODULES, *(_CAR_MODULES if car else _PLANT_MODULES)):
        importlib.import_module(name)
    from plant_emulator.model import VehicleParams, model_coefficients, rk4_advance

    rk4_advance((0.0, 0.0, 0.0, 1.0, 0.0, 0.0), 0.0, 0.0, 0.001, 1,
                model_coefficients(VehicleParams()))


def run_processes(options: RunOptions) -> dict[str, Any]:
    """The run as processes. With ``options.car`` the chain: ``hil car`` (the
    car emulator on the car's buses) and ``hil gateway`` in the plant's place,
    a recorder per car bus, the controller told the car's parameters. Each
    node is given its configuration file (``node.<name>.json`` in the run
    folder, :mod:`hil.runner.nodeconfig`): the run's options whole, its buses
    and files."""
    refuse_unsupported("processes", options)
    ready_timeout_s = options.ready_timeout_s
    car = None
    if options.car:
        refuse_unsupported("processes-chain", options)
        car = resolved_car(options)  # once here: the car's buses, the law's knowledge
    # (each node process resolves the car once for itself: the gateway and the
    # car emulator for their parts, the controller for what its law knows)
    setup = prepare(options, car=car)
    run_dir = options.run_dir
    run_dir.mkdir(parents=True, exist_ok=True)
    for stale in (*run_dir.glob("ready.*"), *run_dir.glob("node.*.json")):
        stale.unlink()
    spawn = options.spawn
    if spawn == "fork":
        preload_node_modules(car is not None)
    bus = shippable(options.bus_config)
    shipped = replace(options, parts=(), sink=None, progress=None, should_stop=None,
                      secoc_key=None)  # the key goes by the environment (node_env)
    procs: dict[str, Any] = {}  # name -> ForkedProcess or subprocess.Popen
    logs = []
    ctx = RunContext(run_dir, False, options.bus_config, setup.scenario.name,
                     options.controller, setup.trigger_mode, options.time_scale)
    extra_parts: list[RunPart] = []
    should_stop = options.should_stop or (lambda: False)
    interrupted = False
    car_buses = car_bus_configs(options, car) if car else {}

    def node(name: str, role: str, **fields: Any) -> NodeConfig:
        fault, seed = node_fault(options, role)
        return NodeConfig(node=role, run=shipped, fault=fault, fault_seed=seed,
                          secoc=options.secoc_key is not None, **{"bus": bus, **fields})

    # the SecOC key reaches the nodes through their environment, never their config
    # file (in the run folder) or their command line (which every user can read)
    node_env = {"PYTHONUNBUFFERED": "1"}
    if options.secoc_key is not None:
        node_env[SECOC_KEY_ENV] = options.secoc_key.hex()

    def start(name: str, config: NodeConfig) -> Any:
        nonlocal spawn
        config.files["ready"] = str(run_dir / f"ready.{name}")
        argv = [COMMANDS[config.node], "--node-config",
                str(config.write(run_dir / f"node.{name}.json"))]
        log_path = run_dir / f"{name}.stderr.log"
        if spawn == "fork":
            try:
                procs[name] = fork_module("hil", argv, log_path, node_env)
                return procs[name]
            except ForkRefused as exc:
                logger.warning("starting the nodes as new interpreters, not forked: %s", exc)
                spawn = "exec"
        log = open(log_path, "w")
        logs.append(log)
        procs[name] = subprocess.Popen([sys.executable, "-m", "hil", *argv], stdout=log,
                                       stderr=subprocess.STDOUT,
                                       env={**os.environ, **node_env})
        return procs[name]

    def start_ready(*nodes: tuple[str, NodeConfig]) -> list[Any]:
        """Start ``nodes`` (name, config) at once and wait until each is ready: their
        start-ups overlap (a minute each in the test VM), the groups stay in order."""
        started = [(name, start(name, config)) for name, config in nodes]
        for name, process in started:
            wait_ready(run_dir / f"ready.{name}", process, name, ready_timeout_s)
        return [process for _, process in started]

    wall_start = time.perf_counter()
    phases: dict[str, float] = {}  # wall seconds of each phase (where a slow run spends them)

    def phase_ended(name: str) -> None:
        phases[name] = time.perf_counter() - wall_start - sum(phases.values())

    try:
        # the recorders first (they see every frame), then the vehicle side and the
        # controller together (the controller waits for state frames; a plant ready
        # before it latches never_armed and is re-armed by it)
        recorders = [("recorder", node("recorder", RECORDER, files={
            "log": str(run_dir / options.log_name),
            "summary": str(run_dir / RECORDER_SUMMARY)}))]
        for number, config in car_buses.items():
            log_name = CAR_LOGS.get(number, f"bus{number}")
            recorders.append((f"recorder-{log_name}", node(
                f"recorder-{log_name}", RECORDER, bus=config, files={
                    "log": str(run_dir / f"{log_name}.log"),
                    "summary": str(run_dir / f"recorder_{log_name}_summary.json")})))
        start_ready(*recorders)
        phase_ended("recorders_ready_s")
        for make_part in options.parts:
            part = make_part(ctx)
            if part is not None:
                extra_parts.append(part)
        if car is not None:
            car_fault, car_seed = node_fault(options, CAR)
            nodes = [("car", node("car", CAR, bus={}, car_buses=car_buses, files={
                "truth": str(run_dir / CAR_TRUTH),
                "summary": str(run_dir / "car_emulator_summary.json")})),
                ("gateway", node("gateway", GATEWAY, car_buses=car_buses, files={
                    "summary": str(run_dir / GATEWAY_SUMMARY),
                    "applied": str(run_dir / APPLIED),
                    "car_commands": str(run_dir / CAR_COMMANDS)},
                    car_fault=car_fault, car_fault_seed=car_seed))]
        else:
            nodes = [("plant", node("plant", PLANT, files={
                "summary": str(run_dir / PLANT_SUMMARY), "applied": str(run_dir / APPLIED)}))]
        nodes.append(("controller", node("controller", CONTROLLER,
                                         files={"out": str(run_dir)})))
        controller = start_ready(*nodes)[-1]
        phase_ended("nodes_ready_s")
        limit_s = setup.duration_s / options.time_scale + ready_timeout_s
        started = time.monotonic()
        next_progress = 0.0
        while controller.poll() is None:
            if not interrupted and should_stop():
                interrupted = True
                controller.send_signal(signal.SIGINT)  # its stop sequence
            elapsed = (time.monotonic() - started) * options.time_scale
            if options.progress is not None and elapsed >= next_progress:
                options.progress(min(elapsed, setup.duration_s), setup.duration_s)
                next_progress += setup.duration_s / 10.0
            if time.monotonic() - started > limit_s:
                logger.error("controller still running after %.0f s: stopping it", limit_s)
                break
            for name, proc in procs.items():
                if name != "controller" and proc.poll() is not None:
                    raise RuntimeError(f"{name} exited early with status {proc.returncode}")
            try:
                controller.wait(timeout=0.05)
            except subprocess.TimeoutExpired:
                pass
    finally:
        phase_ended("running_s")
        codes = {}
        # the controller first (its stop sequence), then the vehicle side, the recorders last
        order = ["controller", "gateway", "plant", "car"]
        for name in order + [n for n in procs if n not in order]:
            if name in procs:
                codes[name] = stop_process(procs[name], name)
        stop_parts(extra_parts)
        for log in logs:
            log.close()
        phase_ended("stopping_s")
    wall_s = time.perf_counter() - wall_start
    controller_summary = json.loads((run_dir / CONTROLLER_SUMMARY).read_text())
    vehicle_end = _read_json(run_dir / (GATEWAY_SUMMARY if car is not None else PLANT_SUMMARY))
    write_faults(run_dir, options, {
        "controller": controller_summary.get("fault_injection"),
        ("gateway" if car is not None else "plant"): (vehicle_end or {}).get("fault_injection"),
        "car": (vehicle_end or {}).get("car_fault_injection")})
    extra: dict[str, Any] = {}
    if car is not None:
        extra = chain_after_processes(run_dir, options, controller_summary)
    return run_info("processes", f"monotonic x{options.time_scale}", options, setup, wall_s,
                    interrupted, bus=bus, time_scale=options.time_scale, exit_codes=codes,
                    controller_fault=controller_summary.get("fault"), phases_s=phases,
                    spawn=spawn, **extra)


def write_faults(run_dir: Path, options: RunOptions, injected: dict[str, Any]) -> None:
    """faults.json (as the embedded runs write it) from what the nodes' summaries
    say was injected on each bus (name -> the injector's summary, None: none)."""
    if not (options.controller_fault or options.plant_fault or options.car_fault):
        return
    write_json(run_dir / FAULTS_SUMMARY, {
        "seed": options.fault_seed,
        **{name: summary for name, summary in injected.items() if summary is not None}})


def car_bus_configs(options: RunOptions, car: Any) -> dict[int, dict[str, Any]]:
    """opendbc bus number -> python-can config of the chain's car buses (the
    resolved ``car``'s numbers)."""
    profile = car.profile
    configs = {profile.car_bus: shippable(options.car_bus_config)}
    if profile.adas_bus != profile.car_bus:
        if not options.adas_bus_config:
            raise OptionRefused(f"{options.car} has an opendbc bus {profile.adas_bus} (the "
                                "stock-ADAS side): give --adas-channel")
        configs[profile.adas_bus] = shippable(options.adas_bus_config)
    for number, config in configs.items():
        if not config.get("channel"):
            raise OptionRefused(f"the car bus {number} has no channel (--car-channel, "
                                "--adas-channel)")
    return configs


def chain_after_processes(run_dir, options: RunOptions, controller_summary: dict[str, Any]
                          ) -> dict[str, Any]:
    """truth.csv aligned to the samples, car_summary.json from the car emulator's
    and the gateway's summaries; what run.json adds for a chain."""
    from hil.runner.chain import align_truth

    gateway = _read_json(run_dir / GATEWAY_SUMMARY)
    emulator = _read_json(run_dir / "car_emulator_summary.json")
    write_json(run_dir / CAR_SUMMARY, {"car": options.car, "emulator": emulator,
                                       "car_side": (gateway or {}).get("car_side", {})})
    origin = controller_summary.get("clock_origin_monotonic_s")
    first = controller_summary.get("first_sample_now_s")
    if origin is not None and first is not None and (run_dir / CAR_TRUTH).exists():
        try:
            align_truth(run_dir, origin, first, options.time_scale)
        except (ValueError, OSError) as exc:
            logger.error("no truth.csv (the indices are on the estimate): %s", exc)
    return {"car": options.car,
            "car_disengages": (gateway or {}).get("car_disengages")}


def _read_json(path) -> dict[str, Any] | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None
