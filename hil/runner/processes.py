"""Recorder, plant and controller as separate processes (``hil record``,
``hil plant``, ``hil controller``, each given as its ``hil`` command line;
forked from this process once it has their imports, or new interpreters) on
one bus (SocketCAN), each on its own monotonic clock (a chain run: ``hil car``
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
from typing import Any

from hil.common.process import ForkRefused, fork_module, wait_ready
from hil.common.runfolder import (APPLIED, CAR_COMMANDS, CAR_LOGS, CAR_SUMMARY, CAR_TRUTH,
                                  CONTROLLER_SUMMARY, GATEWAY_SUMMARY, PLANT_SUMMARY,
                                  RECORDER_SUMMARY, write_json)
from hil.common.runparts import RunContext, RunPart, stop_parts, stop_process
from hil.common.secoc import KEY_ENV as SECOC_KEY_ENV
from hil.runner.options import OptionRefused, RunOptions, refuse_unsupported
from hil.runner.setup import prepare, run_info

logger = logging.getLogger(__name__)

LIMIT_FLAGS = (("traction_min_n", "--traction-min"), ("traction_max_n", "--traction-max"),
               ("traction_rate_nps", "--traction-rate"), ("steering_max_rad", "--steering-max"),
               ("steering_rate_radps", "--steering-rate"))


def bus_argv(bus_config: dict[str, Any]) -> list[str]:
    argv = ["--interface", str(bus_config["interface"])]
    if bus_config.get("channel") is not None:
        argv += ["--channel", str(bus_config["channel"])]
    if bus_config.get("bitrate"):
        argv += ["--bitrate", str(bus_config["bitrate"])]
    return argv


def controller_argv(options: RunOptions) -> list[str]:
    """The options of ``options`` that ``hil controller`` takes on its command line."""
    argv = [f"--param={name}={value}" for name, value in options.controller_overrides.items()]
    if options.limits is not None:
        for name, flag in LIMIT_FLAGS:
            argv += [flag, repr(getattr(options.limits, name))]
    if options.rt_priority:
        argv += ["--rt-priority", str(options.rt_priority)]
    if options.heartbeat_bcm:
        argv += ["--heartbeat-bcm"]
    if options.state_timeout_s is not None:
        argv += ["--state-timeout", repr(options.state_timeout_s)]
    if options.controller_fault:
        argv += ["--fault", options.controller_fault,
                 "--fault-seed", str(options.fault_seed * 2 + 1)]
    return argv + list(options.controller_argv)


def plant_argv(options: RunOptions) -> list[str]:
    """The plant parameters of ``options`` as ``hil plant`` takes them (the
    values' repr: a float crosses the command line exactly)."""
    return [f"--plant-param={name}={value!r}" for name, value in options.plant_params.items()]


def _named_bus_argv(name: str, config: dict[str, Any]) -> list[str]:
    argv = [f"--{name}-interface", str(config["interface"]),
            f"--{name}-channel", str(config["channel"])]
    if config.get("bitrate"):
        argv += [f"--{name}-bitrate", str(config["bitrate"])]
    return argv


# what the node processes import (their subcommands import them lazily): with
# spawn "fork" this process imports them once and every node starts with them
_NODE_MODULES = ("hil.common.bus", "hil.common.clock", "hil.common.codec",
                 "hil.common.recorder", "hil.common.runfolder", "hil.link.safety", "hil.runner.cli",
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
    a recorder per car bus, the controller told the car's parameters."""
    refuse_unsupported("processes", options)
    ready_timeout_s = options.ready_timeout_s
    if options.car:
        refuse_unsupported("processes-chain", options)
    setup = prepare(options)
    run_dir = options.run_dir
    run_dir.mkdir(parents=True, exist_ok=True)
    for stale in run_dir.glob("ready.*"):
        stale.unlink()
    spawn = options.spawn
    if spawn == "fork":
        preload_node_modules(bool(options.car))
    bus = bus_argv(options.bus_config)
    scale = ["--time-scale", repr(options.time_scale)]
    rt_priority = ["--rt-priority", str(options.rt_priority)] if options.rt_priority else []
    heartbeat = [] if options.heartbeat_period_s is None else \
        ["--heartbeat-period", repr(options.heartbeat_period_s)]
    procs: dict[str, Any] = {}  # name -> ForkedProcess or subprocess.Popen
    logs = []
    ctx = RunContext(run_dir, False, options.bus_config, setup.scenario.name,
                     options.controller, setup.trigger_mode, options.time_scale)
    extra_parts: list[RunPart] = []
    should_stop = options.should_stop or (lambda: False)
    interrupted = False
    car_buses = car_bus_configs(options) if options.car else {}
    law_params: list[str] = []
    if options.car:  # the controller process is told the car it drives
        from hil.vehicle.envelope import law_knowledge

        knowledge = law_knowledge(options.controller, options.car)
        law_params = [f"--param={k}={v!r}" for k, v in knowledge.items()
                      if k not in options.controller_overrides]

    # the SecOC key reaches the nodes through their environment (never their command
    # line, which every user of the machine can read); --no-secoc is passed on
    node_env = {"PYTHONUNBUFFERED": "1"}
    if options.secoc_key is not None:
        node_env[SECOC_KEY_ENV] = options.secoc_key.hex()

    def start(name: str, argv: list[str]) -> Any:
        nonlocal spawn
        log_path = run_dir / f"{name}.stderr.log"
        if options.secoc_key is None and name in ("plant", "controller", "gateway"):
            argv = [*argv, "--no-secoc"]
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

    def start_ready(*nodes: tuple[str, list[str]]) -> list[Any]:
        """Start ``nodes`` (name, argv) at once and wait until each is ready: their
        start-ups overlap (a minute each in the test VM), the groups stay in order."""
        started = [(name, run_dir / f"ready.{name}",
                    start(name, [*argv, "--ready-file", str(run_dir / f"ready.{name}")]))
                   for name, argv in nodes]
        for name, ready, process in started:
            wait_ready(ready, process, name, ready_timeout_s)
        return [process for _, _, process in started]

    wall_start = time.perf_counter()
    phases: dict[str, float] = {}  # wall seconds of each phase (where a slow run spends them)

    def phase_ended(name: str) -> None:
        phases[name] = time.perf_counter() - wall_start - sum(phases.values())

    try:
        # the recorders first (they see every frame), then the vehicle side and the
        # controller together (the controller waits for state frames; a plant ready
        # before it latches never_armed and is re-armed by it)
        recorders = [("recorder", [
            "record", *bus, "--out", str(run_dir / options.log_name),
            "--summary", str(run_dir / RECORDER_SUMMARY)])]
        for number, config in car_buses.items():
            log_name = CAR_LOGS.get(number, f"bus{number}")
            recorders.append((f"recorder-{log_name}", [
                "record", *bus_argv(config), "--out", str(run_dir / f"{log_name}.log"),
                "--summary", str(run_dir / f"recorder_{log_name}_summary.json")]))
        start_ready(*recorders)
        phase_ended("recorders_ready_s")
        for make_part in options.parts:
            part = make_part(ctx)
            if part is not None:
                extra_parts.append(part)
        if options.car:
            car_argv = _named_bus_argv("car", car_buses[0])
            if 2 in car_buses:
                car_argv += ["--adas-channel", str(car_buses[2]["channel"])]
            nodes = [("car", [
                "car", "--car", options.car, *car_argv, *scale,
                "--scenario", options.scenario, "--truth", str(run_dir / CAR_TRUTH),
                "--summary", str(run_dir / "car_emulator_summary.json"), *rt_priority]),
                ("gateway", [
                    "gateway", "--car", options.car, *car_argv,
                    *_named_bus_argv("link", options.bus_config), *scale,
                    "--scenario", options.scenario, "--summary", str(run_dir / GATEWAY_SUMMARY),
                    "--applied", str(run_dir / APPLIED),
                    "--car-commands", str(run_dir / CAR_COMMANDS), *heartbeat, *rt_priority,
                    *(["--arm"] if options.arm else []),
                    *(["--fault", options.plant_fault] if options.plant_fault else []),
                    *(["--car-fault", options.car_fault] if options.car_fault else []),
                    *(["--fault-seed", str(options.fault_seed * 2)]
                      if options.plant_fault or options.car_fault else [])])]
        else:
            nodes = [("plant", [
                "plant", *bus, *scale, "--scenario", options.scenario,
                "--summary", str(run_dir / PLANT_SUMMARY), "--applied", str(run_dir / APPLIED),
                *rt_priority,
                *(["--fault", options.plant_fault, "--fault-seed", str(options.fault_seed * 2)]
                  if options.plant_fault else []),
                *plant_argv(options), *heartbeat])]
        nodes.append(("controller", [
            "controller", *bus, *scale, "--scenario", options.scenario,
            "--controller", options.controller, "--trigger-mode", setup.trigger_mode,
            "--duration", repr(setup.duration_s), "--out", str(run_dir), *heartbeat,
            *(["--arm"] if options.arm else []), *law_params, *controller_argv(options)]))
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
            for name in procs:
                if name != "controller" and procs[name].poll() is not None:
                    raise RuntimeError(f"{name} exited early with status "
                                       f"{procs[name].returncode}")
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
    extra: dict[str, Any] = {}
    if options.car:
        extra = chain_after_processes(run_dir, options, controller_summary)
    return run_info("processes", f"monotonic x{options.time_scale}", options, setup, wall_s,
                    interrupted,
                    bus={k: v for k, v in options.bus_config.items()
                         if isinstance(v, (str, int, float))},
                    time_scale=options.time_scale, exit_codes=codes,
                    controller_fault=controller_summary.get("fault"), phases_s=phases,
                    spawn=spawn, **extra)


def car_bus_configs(options: RunOptions) -> dict[int, dict[str, Any]]:
    """opendbc bus number -> python-can config of the chain's car buses."""
    from hil.vehicle.cars import get_profile

    profile = get_profile(options.car)
    configs = {profile.car_bus: dict(options.car_bus_config)}
    if profile.adas_bus != profile.car_bus:
        if not options.adas_bus_config:
            raise OptionRefused(f"{options.car} has an opendbc bus {profile.adas_bus} (the "
                                "stock-ADAS side): give --adas-channel")
        configs[profile.adas_bus] = dict(options.adas_bus_config)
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
