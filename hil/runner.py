"""The engine behind ``hil run``: the embedded (virtual bus, simulated clock)
and the multi-process (SocketCAN, monotonic clocks) runs, and the run folder.

Run folder (both modes)::

    DIR/bus.log                 every frame (candump -l format; or .blf/.asc by --log-format)
    DIR/samples.csv             controller, per sample: t, state, reference, errors, held T/δ,
                                sent flags, law values, internals
    DIR/triggers.csv            controller, per transmitted command: t, channel, value sent,
                                law value, inter-event time, counter, kind (trigger|neutral)
    DIR/metrics.json            the indices of (72), same keys as ``hil sim``
    DIR/controller_summary.json frames sent per ID, triggers, rejected, latency percentiles
    DIR/plant_summary.json      frames sent/received per ID, rejected by reason, supervision,
                                timing (period percentiles, overruns)
    DIR/recorder_summary.json   frames recorded per ID
    DIR/plant_applied.csv       every command the plant applied (t, channel, value)
    DIR/run.json                what ran: scenario, controller, mode, bus, time scale, wall time
    DIR/*.png                   the figures of ``hil sim`` (simulation.plots) for this run
"""
from __future__ import annotations

import csv
import json
import logging
import math
import os
import signal
import subprocess
import sys
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

logger = logging.getLogger(__name__)

PLANT_SUMMARY = "plant_summary.json"
CONTROLLER_SUMMARY = "controller_summary.json"
RECORDER_SUMMARY = "recorder_summary.json"


def jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, (np.floating, float)):
        value = float(value)
        return value if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, Path):
        return str(value)
    return value


def write_json(path: Path, data: Any) -> None:
    path.write_text(json.dumps(jsonable(data), indent=2) + "\n")


def make_law(name: str, trigger_mode: str | None = None,
             overrides: dict[str, Any] | None = None) -> tuple[Any, str]:
    """``make_controller(name, ...)`` and the trigger mode it actually uses
    (``None``: the controller's default: event for ET-ACC/ET-DAC, periodic
    for RDC)."""
    from controller_app.law import make_controller

    kwargs = dict(overrides or {})
    if trigger_mode is not None:
        kwargs["trigger_mode"] = trigger_mode
    law = make_controller(name, **kwargs)
    params = getattr(law, "params", None)
    actual = getattr(params, "trigger_mode", None) or trigger_mode or "event"
    return law, actual


# ------------------------------------------------------------- node outputs
def write_controller_outputs(node: Any, run_dir: Path) -> None:
    from controller_app.loop import SAMPLE_COLUMNS, TRIGGER_COLUMNS

    run_dir.mkdir(parents=True, exist_ok=True)
    internal_names = sorted(node.internals[0]) if node.internals else []
    with open(run_dir / "samples.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow([*SAMPLE_COLUMNS, *(f"internal.{name}" for name in internal_names)])
        for row, internals in zip(node.samples, node.internals):
            writer.writerow([*(int(v) if isinstance(v, bool) else v for v in row),
                             *(internals.get(name, float("nan")) for name in internal_names)])
    with open(run_dir / "triggers.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(TRIGGER_COLUMNS)
        writer.writerows(node.triggers)
    write_json(run_dir / CONTROLLER_SUMMARY, node.summary())


def write_plant_outputs(node: Any, run_dir: Path, timing: dict[str, Any] | None) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    summary = node.summary()
    summary["timing"] = timing or {"clock": "simulated"}
    write_json(run_dir / PLANT_SUMMARY, summary)
    with open(run_dir / "plant_applied.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(("t_s", "channel", "value"))
        writer.writerows(node.applied_commands)


def load_samples(run_dir: Path) -> dict[str, np.ndarray]:
    """samples.csv as name -> float array."""
    path = run_dir / "samples.csv"
    with open(path, newline="") as handle:
        reader = csv.reader(handle)
        header = next(reader)
        rows = [[float(value) for value in row] for row in reader]
    data = np.array(rows, dtype=float).reshape(len(rows), len(header))
    return {name: data[:, i] for i, name in enumerate(header)}


def load_triggers(run_dir: Path) -> list[dict[str, Any]]:
    with open(run_dir / "triggers.csv", newline="") as handle:
        return [{**row, "t_s": float(row["t_s"]), "value": float(row["value"])}
                for row in csv.DictReader(handle)]


def result_from_samples(samples: dict[str, np.ndarray], scenario: str, controller: str,
                        ct_s: float | None, control_period_s: float = 0.01,
                        plant_dt_s: float = 0.001) -> Any:
    """The HIL run as a :class:`simulation.simulator.SimulationResult` (for the
    metrics and the figures of ``hil sim``)."""
    from simulation.simulator import SimulationResult

    state = np.column_stack([samples[name] for name in (
        "x_m", "y_m", "psi_rad", "u_mps", "v_mps", "r_radps")])
    reference = np.column_stack([samples[name] for name in (
        "x_d_m", "y_d_m", "vx_d_mps", "vy_d_mps", "ax_d_mps2", "ay_d_mps2")])
    internals = {name[len("internal."):]: values for name, values in samples.items()
                 if name.startswith("internal.")}
    return SimulationResult(
        scenario=scenario, controller=controller, t_s=samples["t_s"], state=state,
        reference=reference, traction_n=samples["traction_n"],
        steering_rad=samples["steering_rad"],
        traction_sent=samples["traction_sent"].astype(bool),
        steering_sent=samples["steering_sent"].astype(bool), internals=internals,
        ct_s=ct_s if ct_s is not None else float("nan"), control_period_s=control_period_s,
        plant_dt_s=plant_dt_s, final_state=state[-1] if len(state) else np.zeros(6))


def finalize_run(run_dir: Path, run_info: dict[str, Any], plots: bool = True,
                 hooks: list[Callable[[Path, dict[str, Any]], None]] | None = None
                 ) -> dict[str, Any]:
    """metrics.json, the figures, run.json, then the post-process hooks."""
    samples = load_samples(run_dir)
    metrics: dict[str, Any]
    result = None
    if samples["t_s"].size >= 2:
        result = result_from_samples(samples, run_info.get("scenario", ""),
                                     run_info.get("controller", ""), run_info.get("wall_s"))
        try:
            metrics = result.metrics()
        except ValueError as exc:  # e.g. a run that faulted before t = 5 s
            metrics = {"error": str(exc)}
    else:
        metrics = {"error": "fewer than 2 controller samples"}
    controller_summary = json.loads((run_dir / CONTROLLER_SUMMARY).read_text())
    metrics["diverged_at_s"] = None
    metrics["fault"] = controller_summary.get("fault")
    metrics["run"] = run_info
    write_json(run_dir / "metrics.json", metrics)
    if plots and result is not None and samples["t_s"].size > 2:
        try:
            from simulation.plots import plot_all
            plot_all([result], run_dir)
        except Exception:  # noqa: BLE001 - plots must not lose the run folder
            logger.exception("plots failed (the rest of the run folder is written)")
    write_json(run_dir / "run.json", run_info)
    for hook in hooks or ():
        try:
            hook(run_dir, run_info)
        except Exception:  # noqa: BLE001
            logger.exception("run-folder hook %r failed", hook)
    return metrics


def stop_parts(parts: list[Any]) -> None:
    """Stop every extra part of a run; one that fails is logged, the rest still stop."""
    for part in parts:
        try:
            part.stop()
        except Exception:  # noqa: BLE001 - a part must not lose the run folder
            logger.exception("stopping part %r failed", part)


# ------------------------------------------------------------ extension
@dataclass
class RunContext:
    """What an extra part (Zenoh bridge, bus-load listener) needs to join a run."""

    run_dir: Path
    embedded: bool  # True: virtual bus + simulated clock, one process
    bus_config: dict[str, Any]  # python-can config: interface, channel, ...
    scenario: str
    controller: str
    trigger_mode: str
    time_scale: float
    sink: Any = None  # telemetry sink the controller publishes to (set by a part)
    extra: dict[str, Any] = field(default_factory=dict)


class RunPart:
    """An extra part of a run. Embedded runs call ``poll(now)`` every plant step
    (on the simulated clock); every run calls ``stop()`` at the end."""

    def poll(self, now_s: float) -> None:  # pragma: no cover - default no-op
        return None

    def stop(self) -> None:  # pragma: no cover - default no-op
        return None


class ProcessPart(RunPart):
    """An extra process (argv) of a multi-process run, stopped with SIGINT."""

    def __init__(self, argv: list[str], name: str, log_path: Path | None = None) -> None:
        self.name = name
        self.argv = argv
        self._log = open(log_path, "w") if log_path else subprocess.DEVNULL
        self.process = subprocess.Popen(argv, stdout=self._log, stderr=subprocess.STDOUT)

    def stop(self) -> None:
        stop_process(self.process, self.name)
        if self._log is not subprocess.DEVNULL:
            self._log.close()


# --------------------------------------------------------------- embedded
def run_embedded(*, scenario_name: str, controller_name: str, run_dir: Path,
                 trigger_mode: str | None = None, duration_s: float | None = None,
                 realtime: bool = False, log_name: str = "bus.log",
                 controller_overrides: dict[str, Any] | None = None,
                 limits: Any = None, heartbeat_period_s: float | None = None,
                 parts: list[Callable[[RunContext], RunPart | None]] | None = None,
                 sink: Any = None, progress: Callable[[float, float], None] | None = None,
                 waypoint_speed_mps: float | None = None,
                 transport_delay: bool = False,
                 plant_overrides: dict[str, Any] | None = None,
                 state_timeout_s: float | None = None) -> dict[str, Any]:
    """Plant, controller and recorder on one ``virtual`` channel, stepped in
    that order every plant step (1 ms) on one clock (the controller answers a
    state sample within the same step, so the command computed from x(t_k)
    acts from t_k on, as offline; ``transport_delay`` delays it by one plant
    step, as in the process loop): a :class:`SimulatedClock`
    (default, as fast as the CPU allows) or, with ``realtime``, a
    :class:`MonotonicClock` (paced at 1x). Returns run info (summaries)."""
    import can

    from controller_app.law.reference import get_scenario
    from controller_app.loop import ControllerConfig, ControllerNode
    from hil_common.clock import MonotonicClock, SimulatedClock
    from hil_common.codec import Codec
    from hil_common.recorder import BusRecorder
    from plant_emulator.loop import PlantConfig, PlantNode

    run_dir.mkdir(parents=True, exist_ok=True)
    scenario = _get_scenario(get_scenario, scenario_name, waypoint_speed_mps)
    duration = scenario.duration_s if duration_s is None else float(duration_s)
    codec = Codec()
    law, trigger_mode = make_law(controller_name, trigger_mode, controller_overrides)
    channel = f"hil-run-{uuid.uuid4().hex[:12]}"  # private: concurrent runs do not mix
    bus_config = {"interface": "virtual", "channel": channel}
    ctx = RunContext(run_dir, True, bus_config, scenario.name, controller_name, trigger_mode, 1.0,
                     sink=sink)

    def open_bus() -> can.BusABC:
        return can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)

    buses = [open_bus() for _ in range(3)]
    plant_bus, controller_bus, recorder_bus = buses
    extra_parts: list[RunPart] = []
    try:
        # the private channel name means nothing outside the run: label the log "virtual0"
        # (candump/ASC text) or channel 1 (BLF numbers its channels)
        label: str | int = 1 if log_name.lower().endswith(".blf") else "virtual0"
        recorder = BusRecorder(recorder_bus, run_dir / log_name, channel_label=label)
        for make_part in parts or ():
            part = make_part(ctx)
            if part is not None:
                extra_parts.append(part)
        plant_overrides = dict(plant_overrides or {})
        if heartbeat_period_s is not None:
            plant_overrides["heartbeat_period_s"] = heartbeat_period_s
        plant = PlantNode(plant_bus, codec, scenario.initial_state,
                          config=PlantConfig.from_codec(codec, **plant_overrides))
        config = ControllerConfig.from_codec(codec, duration_s=duration, limits=limits,
                                             heartbeat_period_s=heartbeat_period_s,
                                             state_timeout_s=state_timeout_s)
        controller = ControllerNode(controller_bus, codec, law, scenario.reference,
                                    trigger_mode=trigger_mode, config=config,
                                    sink=ctx.sink, initial_psi_rad=scenario.initial_state[2])
        clock = MonotonicClock() if realtime else SimulatedClock()
        step = plant.config.step_s
        # the controller's stop sequence and the plant seeing it: a little past the end
        max_steps = int(round((duration + 2.0) / step))
        wall_start = time.perf_counter()
        next_progress = 0.0
        k = 0
        tail_steps = None  # plant steps still to run after the controller finished
        while k < max_steps:
            now = k * step
            if realtime:
                clock.sleep_until(now)
            plant.begin_step(now)
            if not controller.finished:
                controller.tick(now)
                if controller.mode == "fault" and controller.stop_reason is None:
                    controller.stop_reason = "fault"
                    controller.stop(now, "fault")  # latched: finish the run
            plant.end_step(now, poll=not transport_delay)
            recorder.poll(now)
            for part in extra_parts:
                part.poll(now)
            if progress is not None and now >= next_progress:
                progress(now, duration)
                next_progress += duration / 10.0
            k += 1
            if controller.finished:
                if tail_steps is None:
                    tail_steps = int(round(plant.config.status_period_s / step))
                tail_steps -= 1
                if tail_steps <= 0:
                    break
        else:
            controller.stop(k * step, "step budget exhausted")
        wall_s = time.perf_counter() - wall_start
        recorder.stop()
        write_controller_outputs(controller, run_dir)
        write_plant_outputs(plant, run_dir, None if not realtime else {"clock": "monotonic"})
        write_json(run_dir / RECORDER_SUMMARY, recorder.summary())
    finally:
        stop_parts(extra_parts)
        for bus in buses:
            bus.shutdown()
    return {
        "mode": "embedded",
        "clock": "monotonic (1x)" if realtime else "simulated",
        "scenario": scenario.name,
        "controller": controller_name,
        "trigger_mode": trigger_mode,
        "bus": bus_config,
        "duration_s": duration,
        "wall_s": wall_s,
        "plant_steps": plant.step_index,
        "transport_delay_steps": 1 if transport_delay else 0,
        "controller_fault": controller.fault_reason,
    }


def _get_scenario(get_scenario: Callable[..., Any], name: str, waypoint_speed_mps: float | None
                  ) -> Any:
    if waypoint_speed_mps is None:
        return get_scenario(name)
    try:
        return get_scenario(name, waypoint_speed_mps=waypoint_speed_mps)
    except TypeError:
        return get_scenario(name)


# ------------------------------------------------------------------ threads
def run_threads(*, scenario_name: str, controller_name: str, run_dir: Path,
                trigger_mode: str | None = None, duration_s: float | None = None,
                log_name: str = "bus.log", limits: Any = None,
                controller_overrides: dict[str, Any] | None = None, spin_s: float = 0.0,
                sink: Any = None, switch_interval_s: float | None = 0.0002,
                state_timeout_s: float | None = None, rt_priority: int = 0) -> dict[str, Any]:
    """Plant and controller as threads on the ``virtual`` bus, each on its own
    :class:`MonotonicClock` with absolute deadlines (1x real time), the
    recorder on a ``can.Notifier`` thread: the real-time loops of the process
    mode without SocketCAN (python-can's virtual bus is in-process only).
    They share one interpreter (GIL), which the timing figures include;
    ``switch_interval_s`` (``sys.setswitchinterval``, default 0.2 ms instead of
    Python's 5 ms) bounds how long one thread can keep the others waiting."""
    import threading

    import can

    from controller_app.law.reference import get_scenario
    from controller_app.loop import ControllerConfig, ControllerNode
    from controller_app.loop import run_realtime as controller_loop
    from hil_common.clock import MonotonicClock
    from hil_common.codec import Codec
    from hil_common.recorder import BusRecorder
    from plant_emulator.loop import PlantConfig, PlantNode
    from plant_emulator.loop import run_realtime as plant_loop

    run_dir.mkdir(parents=True, exist_ok=True)
    scenario = get_scenario(scenario_name)
    duration = scenario.duration_s if duration_s is None else float(duration_s)
    codec = Codec()
    law, trigger_mode = make_law(controller_name, trigger_mode, controller_overrides)
    channel = f"hil-threads-{uuid.uuid4().hex[:12]}"
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(3)]
    plant_bus, controller_bus, recorder_bus = buses
    results: dict[str, Any] = {}
    errors: list[BaseException] = []
    stop = threading.Event()
    from hil.procutil import restore_default_scheduler, set_realtime_priority

    # every thread of the run (recorder, main) under the same policy: a
    # non-real-time thread holding the GIL while preempted would stall the others
    main_scheduling = set_realtime_priority(rt_priority)
    try:
        recorder = BusRecorder(recorder_bus, run_dir / log_name, channel_label=(
            1 if log_name.lower().endswith(".blf") else "virtual0"))
        recorder.start_notifier()
        plant = PlantNode(plant_bus, codec, scenario.initial_state,
                          config=PlantConfig.from_codec(codec))
        config = ControllerConfig.from_codec(codec, duration_s=duration, limits=limits,
                                             state_timeout_s=state_timeout_s)
        controller = ControllerNode(controller_bus, codec, law, scenario.reference,
                                    trigger_mode=trigger_mode, config=config, sink=sink,
                                    initial_psi_rad=scenario.initial_state[2],
                                    wall_timestamps=True)

        def plant_main() -> None:
            results["plant_scheduling"] = set_realtime_priority(rt_priority)
            try:
                results["plant"] = plant_loop(plant, MonotonicClock(spin_s=spin_s), stop.is_set)
            except BaseException as exc:  # noqa: BLE001
                errors.append(exc)
                stop.set()

        def controller_main() -> None:
            results["controller_scheduling"] = set_realtime_priority(rt_priority)
            try:
                results["controller"] = controller_loop(controller, MonotonicClock(), stop.is_set)
            except BaseException as exc:  # noqa: BLE001
                errors.append(exc)
                stop.set()

        plant_thread = threading.Thread(target=plant_main, name="plant", daemon=True)
        controller_thread = threading.Thread(target=controller_main, name="controller",
                                             daemon=True)
        old_switch = sys.getswitchinterval()
        if switch_interval_s is not None:
            sys.setswitchinterval(switch_interval_s)
        wall_start = time.perf_counter()
        cpu_start = time.process_time()
        plant_thread.start()
        controller_thread.start()
        controller_thread.join(duration + 30.0)
        time.sleep(plant.config.status_period_s)  # the plant sees the stop sequence
        stop.set()
        plant_thread.join(10.0)
        wall_s = time.perf_counter() - wall_start
        cpu_s = time.process_time() - cpu_start
        sys.setswitchinterval(old_switch)
        recorder.stop()
        if errors:
            raise RuntimeError(f"a node thread failed: {errors[0]!r}") from errors[0]
        write_controller_outputs(controller, run_dir)
        summary = json.loads((run_dir / CONTROLLER_SUMMARY).read_text())
        summary["timing"] = results.get("controller")
        write_json(run_dir / CONTROLLER_SUMMARY, summary)
        write_plant_outputs(plant, run_dir, results.get("plant"))
        write_json(run_dir / RECORDER_SUMMARY, recorder.summary())
    finally:
        stop.set()
        for bus in buses:
            bus.shutdown()
        if rt_priority > 0:
            restore_default_scheduler()
    return {
        "mode": "threads",
        "clock": "monotonic (1x), one per thread",
        "scenario": scenario.name,
        "controller": controller_name,
        "trigger_mode": trigger_mode,
        "bus": {"interface": "virtual", "channel": channel},
        "duration_s": duration,
        "wall_s": wall_s,
        "process_cpu_s": cpu_s,
        "switch_interval_s": switch_interval_s,
        "scheduling": {"main+recorder": main_scheduling,
                       "plant": results.get("plant_scheduling"),
                       "controller": results.get("controller_scheduling")},
        "controller_fault": controller.fault_reason,
    }


# ---------------------------------------------------------------- processes
def stop_process(process: subprocess.Popen, name: str, timeout_s: float = 10.0) -> int:
    """SIGINT (the process runs its stop sequence), then SIGTERM, then SIGKILL."""
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            logger.warning("%s did not stop on SIGINT; SIGTERM", name)
            process.terminate()
            try:
                process.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                logger.error("%s did not stop on SIGTERM; SIGKILL", name)
                process.kill()
                process.wait()
    return process.returncode


def _wait_ready(path: Path, process: subprocess.Popen, name: str, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists():
            return
        if process.poll() is not None:
            raise RuntimeError(f"{name} exited with status {process.returncode} before it was "
                               f"ready (see its log in the run folder)")
        time.sleep(0.02)
    raise RuntimeError(f"{name} not ready after {timeout_s:.0f} s")


def bus_argv(bus_config: dict[str, Any]) -> list[str]:
    argv = ["--interface", str(bus_config["interface"])]
    if bus_config.get("channel") is not None:
        argv += ["--channel", str(bus_config["channel"])]
    if bus_config.get("bitrate"):
        argv += ["--bitrate", str(bus_config["bitrate"])]
    return argv


def run_processes(*, scenario_name: str, controller_name: str, run_dir: Path,
                  bus_config: dict[str, Any], trigger_mode: str | None = None,
                  duration_s: float | None = None, time_scale: float = 1.0, arm: bool = False,
                  log_name: str = "bus.log", extra_controller_args: list[str] | None = None,
                  parts: list[Callable[[RunContext], RunPart | None]] | None = None,
                  ready_timeout_s: float = 60.0, progress: Callable[[float, float], None] | None
                  = None, heartbeat_period_s: float | None = None,
                  rt_priority: int = 0) -> dict[str, Any]:
    """Recorder, plant and controller as separate processes (``hil record``,
    ``hil plant``, ``hil controller``) on one bus (SocketCAN), each on its own
    monotonic clock. Started in that order, each waited for (ready file);
    the run ends when the controller finishes its stop sequence; then the
    plant and recorder get SIGINT. Returns run info."""
    from controller_app.law.reference import get_scenario

    scenario = get_scenario(scenario_name)
    duration = scenario.duration_s if duration_s is None else float(duration_s)
    _, trigger_mode = make_law(controller_name, trigger_mode)
    run_dir.mkdir(parents=True, exist_ok=True)
    for stale in ("ready.recorder", "ready.plant", "ready.controller"):
        (run_dir / stale).unlink(missing_ok=True)
    base = [sys.executable, "-m", "hil"]
    bus = bus_argv(bus_config)
    scale = ["--time-scale", repr(time_scale)]
    procs: dict[str, subprocess.Popen] = {}
    logs = []
    ctx = RunContext(run_dir, False, bus_config, scenario.name, controller_name, trigger_mode,
                     time_scale)
    extra_parts: list[RunPart] = []

    def start(name: str, argv: list[str]) -> subprocess.Popen:
        log = open(run_dir / f"{name}.stderr.log", "w")
        logs.append(log)
        process = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT,
                                   env={**os.environ, "PYTHONUNBUFFERED": "1"})
        procs[name] = process
        return process

    wall_start = time.perf_counter()
    try:
        _wait_ready(run_dir / "ready.recorder", start("recorder", [
            *base, "record", *bus, "--out", str(run_dir / log_name),
            "--summary", str(run_dir / RECORDER_SUMMARY),
            "--ready-file", str(run_dir / "ready.recorder")]), "recorder", ready_timeout_s)
        for make_part in parts or ():
            part = make_part(ctx)
            if part is not None:
                extra_parts.append(part)
        _wait_ready(run_dir / "ready.plant", start("plant", [
            *base, "plant", *bus, *scale, "--scenario", scenario_name,
            "--summary", str(run_dir / PLANT_SUMMARY),
            "--applied", str(run_dir / "plant_applied.csv"),
            *(["--rt-priority", str(rt_priority)] if rt_priority else []),
            *([] if heartbeat_period_s is None else
              ["--heartbeat-period", repr(heartbeat_period_s)]),
            "--ready-file", str(run_dir / "ready.plant")]), "plant", ready_timeout_s)
        controller = start("controller", [
            *base, "controller", *bus, *scale, "--scenario", scenario_name,
            "--controller", controller_name, "--trigger-mode", trigger_mode,
            "--duration", repr(duration), "--out", str(run_dir),
            "--ready-file", str(run_dir / "ready.controller"),
            *([] if heartbeat_period_s is None else
              ["--heartbeat-period", repr(heartbeat_period_s)]),
            *(["--arm"] if arm else []), *(extra_controller_args or [])])
        _wait_ready(run_dir / "ready.controller", controller, "controller", ready_timeout_s)
        limit_s = duration / time_scale + ready_timeout_s
        started = time.monotonic()
        next_progress = 0.0
        while controller.poll() is None:
            elapsed = (time.monotonic() - started) * time_scale
            if progress is not None and elapsed >= next_progress:
                progress(min(elapsed, duration), duration)
                next_progress += duration / 10.0
            if time.monotonic() - started > limit_s:
                logger.error("controller still running after %.0f s: stopping it", limit_s)
                break
            for name in ("plant", "recorder"):
                if procs[name].poll() is not None:
                    raise RuntimeError(f"{name} exited early with status "
                                       f"{procs[name].returncode}")
            time.sleep(0.05)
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
    return {
        "mode": "processes",
        "clock": f"monotonic x{time_scale}",
        "scenario": scenario.name,
        "controller": controller_name,
        "trigger_mode": trigger_mode,
        "bus": {k: v for k, v in bus_config.items() if isinstance(v, (str, int, float))},
        "duration_s": duration,
        "time_scale": time_scale,
        "wall_s": wall_s,
        "exit_codes": codes,
        "controller_fault": controller_summary.get("fault"),
    }
