"""Recorder, plant and controller as separate processes (``hil record``,
``hil plant``, ``hil controller``) on one bus (SocketCAN), each on its own
monotonic clock. Started in that order, each waited for (ready file); the run
ends when the controller finishes its stop sequence; then the plant and the
recorder get SIGINT. A signal to this process (``should_stop``) is passed on
to the controller as SIGINT: it runs its stop sequence and the run folder is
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

from hil_common.process import wait_ready
from hil_common.runfolder import APPLIED, CONTROLLER_SUMMARY, PLANT_SUMMARY, RECORDER_SUMMARY
from hil_common.runparts import RunContext, RunPart, stop_parts, stop_process
from runner.options import RunOptions, refuse_unsupported
from runner.setup import prepare, run_info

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


def run_processes(options: RunOptions, *, ready_timeout_s: float = 60.0) -> dict[str, Any]:
    refuse_unsupported("processes", options)
    setup = prepare(options)
    run_dir = options.run_dir
    run_dir.mkdir(parents=True, exist_ok=True)
    for stale in ("ready.recorder", "ready.plant", "ready.controller"):
        (run_dir / stale).unlink(missing_ok=True)
    base = [sys.executable, "-m", "hil"]
    bus = bus_argv(options.bus_config)
    scale = ["--time-scale", repr(options.time_scale)]
    heartbeat = [] if options.heartbeat_period_s is None else \
        ["--heartbeat-period", repr(options.heartbeat_period_s)]
    procs: dict[str, subprocess.Popen] = {}
    logs = []
    ctx = RunContext(run_dir, False, options.bus_config, setup.scenario.name,
                     options.controller, setup.trigger_mode, options.time_scale)
    extra_parts: list[RunPart] = []
    should_stop = options.should_stop or (lambda: False)
    interrupted = False

    def start(name: str, argv: list[str]) -> subprocess.Popen:
        log = open(run_dir / f"{name}.stderr.log", "w")
        logs.append(log)
        process = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT,
                                   env={**os.environ, "PYTHONUNBUFFERED": "1"})
        procs[name] = process
        return process

    wall_start = time.perf_counter()
    try:
        wait_ready(run_dir / "ready.recorder", start("recorder", [
            *base, "record", *bus, "--out", str(run_dir / options.log_name),
            "--summary", str(run_dir / RECORDER_SUMMARY),
            "--ready-file", str(run_dir / "ready.recorder")]), "recorder", ready_timeout_s)
        for make_part in options.parts:
            part = make_part(ctx)
            if part is not None:
                extra_parts.append(part)
        wait_ready(run_dir / "ready.plant", start("plant", [
            *base, "plant", *bus, *scale, "--scenario", options.scenario,
            "--summary", str(run_dir / PLANT_SUMMARY), "--applied", str(run_dir / APPLIED),
            *(["--rt-priority", str(options.rt_priority)] if options.rt_priority else []),
            *(["--fault", options.plant_fault, "--fault-seed", str(options.fault_seed * 2)]
              if options.plant_fault else []),
            *heartbeat, "--ready-file", str(run_dir / "ready.plant")]), "plant", ready_timeout_s)
        controller = start("controller", [
            *base, "controller", *bus, *scale, "--scenario", options.scenario,
            "--controller", options.controller, "--trigger-mode", setup.trigger_mode,
            "--duration", repr(setup.duration_s), "--out", str(run_dir),
            "--ready-file", str(run_dir / "ready.controller"), *heartbeat,
            *(["--arm"] if options.arm else []), *controller_argv(options)])
        wait_ready(run_dir / "ready.controller", controller, "controller", ready_timeout_s)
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
            for name in ("plant", "recorder"):
                if procs[name].poll() is not None:
                    raise RuntimeError(f"{name} exited early with status "
                                       f"{procs[name].returncode}")
            try:
                controller.wait(timeout=0.05)
            except subprocess.TimeoutExpired:
                pass
    finally:
        codes = {}
        for name in ("controller", "plant", "recorder"):
            if name in procs:
                codes[name] = stop_process(procs[name], name)
        stop_parts(extra_parts)
        for log in logs:
            log.close()
    wall_s = time.perf_counter() - wall_start
    controller_summary = json.loads((run_dir / CONTROLLER_SUMMARY).read_text())
    return run_info("processes", f"monotonic x{options.time_scale}", options, setup, wall_s,
                    interrupted,
                    bus={k: v for k, v in options.bus_config.items()
                         if isinstance(v, (str, int, float))},
                    time_scale=options.time_scale, exit_codes=codes,
                    controller_fault=controller_summary.get("fault"))
