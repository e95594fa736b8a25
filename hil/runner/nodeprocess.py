"""The one process shell of the node subcommands (``hil plant``, ``hil
controller``, ``hil gateway``, ``hil car``, and ``hil record``), from a
:class:`hil.runner.nodeconfig.NodeConfig` (read from ``--config FILE``, the
process engine's way, or made from the subcommand's flags).

The same for every node, in order: SIGINT/SIGTERM set a stop flag (the loop
polls it and runs the node's stop sequence: no KeyboardInterrupt in the
middle of a cycle); the run's setup (:func:`hil.runner.setup.prepare`) and
the node from the same builders as the in-process engines
(:mod:`hil.runner.nodes`: parameters, faults, the resolved car); the buses
opened (the arming rule first); the ready file once the node listens; the
node's loop (:mod:`hil.common.nodeloop`); the summary JSON; one line on
stderr; the buses and streams closed whatever happened.

Exit status: 0 done (the controller: and no fault), 1 the controller ended
in a fault or the node failed while running, 2 a bad configuration (nothing
ran), 3 the arming rule refused the bus.
"""
from __future__ import annotations

import argparse
import csv
import logging
import sys
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path
from typing import Any

from hil.runner.nodeconfig import NodeConfig, NodeConfigError
from hil.runner.nodes import CAR, CONTROLLER, GATEWAY, PLANT, RECORDER, node_tuning

logger = logging.getLogger(__name__)

#: the subcommand of each role (its messages start with "hil <subcommand>: ")
COMMANDS = {PLANT: "plant", CONTROLLER: "controller", GATEWAY: "gateway", CAR: "car",
            RECORDER: "record"}


class ConfigRefused(Exception):
    """Nothing ran: ``status`` 2 (bad configuration) or 3 (arming refused)."""

    def __init__(self, message: str, status: int = 2) -> None:
        super().__init__(message)
        self.status = status


def run_node(config: NodeConfig, stop: Callable[[], bool] | None = None) -> int:
    """Run the node ``config`` describes in this process; its exit status."""
    from hil.common.process import StopFlag

    role = config.node
    if role not in COMMANDS:
        print(f"hil: unknown node {role!r} in its config (one of {', '.join(COMMANDS)})",
              file=sys.stderr)
        return 2
    label = f"hil {COMMANDS[role]}"
    stop = stop or StopFlag()
    with ExitStack() as resources:
        try:
            node = _NODES[role](config, stop, resources)
        except ConfigRefused as exc:
            print(f"{label}: {exc}", file=sys.stderr)
            return exc.status
        return node()


def run_config_file(path: Path, expected: str) -> int:
    """``hil <node> --config FILE``: the file's node must be the subcommand's."""
    label = f"hil {COMMANDS.get(expected, expected)}"
    try:
        config = NodeConfig.load(path)
    except NodeConfigError as exc:
        print(f"{label}: {exc}", file=sys.stderr)
        return 2
    if config.node != expected:
        print(f"{label}: {path} configures the node {config.node!r}, not {expected!r}",
              file=sys.stderr)
        return 2
    return run_node(config)


# ------------------------------------------------------------------ helpers
def _refusals() -> tuple[type[Exception], ...]:
    from hil.common.bus import BusConfigError

    return (BusConfigError, KeyError, ValueError, OSError)


def _setup(options: Any, car: Any = None) -> Any:
    """The run's setup (a car resolved here is given: opendbc is asked once)."""
    from hil.runner.setup import prepare

    try:
        return prepare(options, car=car)
    except _refusals() as exc:
        raise ConfigRefused(_one_line(exc)) from exc


def _one_line(exc: BaseException) -> str:
    text = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
    return str(text).splitlines()[0] if str(text) else type(exc).__name__


def _keyed(config: NodeConfig) -> Any:
    """The run's options with the link's SecOC key: the one given in memory (the
    node's own flags), or, when the config says the link is authenticated, the
    one in ``$HIL_SECOC_KEY`` (how the engine hands it over); None: E2E only."""
    import dataclasses

    from hil.common.secoc import KEY_ENV, SecOcKey, SecOcKeyError

    options = config.run
    if options.secoc_key is not None or not config.secoc:
        return options
    try:
        key = SecOcKey.from_env()
    except SecOcKeyError as exc:
        raise ConfigRefused(_one_line(exc)) from exc
    if key is None:
        raise ConfigRefused(f"the link is authenticated (secoc in the config) but ${KEY_ENV} "
                            "holds no key")
    return dataclasses.replace(options, secoc_key=key)


def _clock(config: NodeConfig) -> Any:
    from hil.common.clock import MonotonicClock

    try:
        return MonotonicClock(time_scale=config.run.time_scale, spin_s=config.spin_s)
    except ValueError as exc:
        raise ConfigRefused(_one_line(exc)) from exc


def _open(config: dict[str, Any], resources: ExitStack) -> Any:
    from hil.common.bus import BusConfigError, open_bus, resolve_bus_config

    try:
        bus = open_bus(resolve_bus_config(config))
    except BusConfigError as exc:
        raise ConfigRefused(_one_line(exc)) from exc
    resources.callback(bus.shutdown)
    return bus


def _faulty(bus: Any, spec: str | None, seed: int, clock: Any, resources: ExitStack) -> Any:
    """``bus`` through the fault injector when ``spec`` is given (shut down with
    the node: it stops its periodic tasks and closes the bus it wraps)."""
    from hil.runner.nodes import with_fault

    wrapped = with_fault(bus, spec, seed, clock)
    if wrapped is not bus:
        resources.callback(wrapped.shutdown)
    return wrapped


def _tuning(config: NodeConfig) -> Any:
    return config.tuning if config.tuning is not None else node_tuning(config.run, config.node)


def _ready(config: NodeConfig) -> None:
    from hil.common.process import touch_ready

    touch_ready(config.file("ready"))


def _summary(config: NodeConfig, summary: dict[str, Any]) -> None:
    from hil.common.runfolder import write_json

    path = config.file("summary")
    if path is not None:
        write_json(path, summary)


def _check_duration(config: NodeConfig) -> None:
    from hil.runner.setup import check_duration

    try:
        check_duration(config.duration_s)
    except ValueError as exc:
        raise ConfigRefused(_one_line(exc)) from exc


def _car(config: NodeConfig) -> Any:
    from hil.runner.nodes import resolved_car

    if not config.run.car:
        raise ConfigRefused("no car given (--car)")
    try:
        return resolved_car(config.run)
    except (KeyError, ValueError, ImportError) as exc:
        raise ConfigRefused(_one_line(exc)) from exc


def _car_buses(config: NodeConfig, car: Any) -> dict[int, dict[str, Any]]:
    profile = car.profile
    numbers = {profile.car_bus, profile.adas_bus}
    missing = numbers - set(config.car_buses)
    if missing:
        hint = "--adas-channel" if profile.adas_bus in missing else "--car-channel"
        raise ConfigRefused(f"{car.platform} has an opendbc bus {min(missing)} with no "
                            f"bus configured: give {hint}")
    return {number: dict(config.car_buses[number]) for number in sorted(numbers)}


# ------------------------------------------------------------------ the nodes
def _plant(config: NodeConfig, stop: Any, resources: ExitStack) -> Callable[[], int]:
    from hil.common.runfolder import CsvAppliedRecord
    from hil.runner.nodes import build_plant
    from plant_emulator.loop import run_realtime

    _check_duration(config)
    options = _keyed(config)
    setup = _setup(options)
    clock = _clock(config)
    bus = _faulty(_open(config.bus, resources), config.fault, config.fault_seed, clock, resources)
    applied = None
    applied_path = config.file("applied")
    if applied_path is not None:
        applied = resources.enter_context(_Closing(CsvAppliedRecord(applied_path)))
    node = build_plant(setup, options, bus, applied)

    def run() -> int:
        logger.info("plant running on %s (scenario %s, time scale %s)", bus.channel_info,
                    setup.scenario.name, config.run.time_scale)
        timing = run_realtime(node, clock, stop, duration_s=config.duration_s,
                              tuning=_tuning(config), on_ready=lambda: _ready(config))
        summary = {**node.summary(), "timing": timing, **_faults(bus)}
        _summary(config, summary)
        sup = node.supervisor
        print(f"plant: {node.step_index} steps, sent {summary['frames_sent']}, rejected "
              f"{summary['rejected_total']}, overruns {timing['overruns']}, period p99 "
              f"{timing['period_ms']['p99']:.3f} ms, supervision {sup.state} ({sup.fault}); "
              f"{timing['tuning'].get('scheduling')}", file=sys.stderr)
        return 0
    return run


def _controller(config: NodeConfig, stop: Any, resources: ExitStack) -> Callable[[], int]:
    from controller_app.loop import run_realtime
    from hil.common.runfolder import CONTROLLER_SUMMARY, CsvControllerRecord, write_json
    from hil.link.safety import ArmingRefused, check_arming
    from hil.runner.nodes import build_controller
    from hil.runner.setup import write_law_outputs

    options = _keyed(config)
    if options.secoc_key is not None and options.heartbeat_bcm:
        raise ConfigRefused("--heartbeat-bcm repeats 16 fixed frames: they cannot carry fresh "
                            "SecOC MACs (use the loop's heartbeat, or --no-secoc on a test bus)")
    try:
        from hil.common.bus import resolve_bus_config

        bus_config = resolve_bus_config(config.bus)
        check_arming(bus_config.get("interface"), bus_config.get("channel"), options.arm,
                     authenticated=options.secoc_key is not None)
    except ArmingRefused as exc:
        raise ConfigRefused(_one_line(exc), status=3) from exc
    except _refusals() as exc:
        raise ConfigRefused(_one_line(exc)) from exc
    setup = _setup(options)
    clock = _clock(config)
    bus = _faulty(_open(bus_config, resources), config.fault, config.fault_seed, clock,
                  resources)
    out = config.file("out") or options.run_dir
    try:
        out.mkdir(parents=True, exist_ok=True)
        record = resources.enter_context(_Closing(CsvControllerRecord(out)))
    except OSError as exc:
        raise ConfigRefused(f"cannot write {out}: {exc.strerror or exc}") from exc
    sink = _zenoh_sink(options, setup)
    if sink is not None:
        resources.callback(sink.close)
    node = build_controller(setup, options, bus, record, sink=sink, realtime=True,
                            bus_config=bus_config)
    resources.callback(node.close)
    write_law_outputs(node.law, out)  # the re-timed reference of a governed law
    duration = setup.duration_s

    def run() -> int:
        timing = run_realtime(node, clock, stop, tuning=_tuning(config), progress=lambda t: print(
            f"controller: t = {t:5.1f} / {duration:.0f} s", file=sys.stderr),
            on_ready=lambda: _ready(config))
        node.close()
        # the clock's origin on CLOCK_MONOTONIC: maps sample times onto other processes'
        summary = {**node.summary(), "timing": timing,
                   "clock_origin_monotonic_s": clock.wall_deadline(0.0), **_faults(bus)}
        write_json(out / CONTROLLER_SUMMARY, summary)
        print(f"controller: {summary['samples']} samples, triggers {summary['triggers']}, "
              f"fault {summary['fault']}, latency p99 {summary['latency_ms']['p99']:.3f} ms; "
              f"{timing['tuning'].get('scheduling')}", file=sys.stderr)
        return 0 if node.fault_reason is None else 1
    return run


def _gateway(config: NodeConfig, stop: Any, resources: ExitStack) -> Callable[[], int]:
    from hil.common.bus import is_test_bus
    from hil.common.runfolder import CsvAppliedRecord, CsvCarCommandRecord
    from hil.runner.carlive import open_gateway_telemetry
    from hil.runner.nodes import build_gateway
    from hil.vehicle.gateway import run_realtime

    options = _keyed(config)
    car = _car(config)
    channels = _car_buses(config, car)
    for bus_config in channels.values():
        if not options.arm and not is_test_bus(bus_config.get("interface"),
                                               bus_config.get("channel")):
            raise ConfigRefused(
                f"refusing to send {car.platform}'s command frames on "
                f"{bus_config.get('interface')}:{bus_config.get('channel')}: not a test bus "
                "(virtual or vcan*); this could move a real car. Pass --arm (and read "
                "docs/vehicle.md first).", status=3)
    test_buses = all(is_test_bus(c.get("interface"), c.get("channel"))
                     for c in [config.bus, *channels.values()])
    if options.secoc_key is None and not test_buses:
        raise ConfigRefused(
            "refusing to drive a car on a bus that is not a test bus without a SecOC key: "
            "anyone on the link bus could. Give --secoc-key-file FILE or $HIL_SECOC_KEY "
            "(the controller's key).", status=3)
    _check_duration(config)
    setup = _setup(options, car)
    clock = _clock(config)
    link_bus = _faulty(_open(config.bus, resources), config.fault, config.fault_seed, clock,
                       resources)
    car_buses = {number: _open(bus_config, resources) for number, bus_config in channels.items()}
    # the car bus (opendbc bus 0) through its own fault injector
    car_buses[car.profile.car_bus] = _faulty(car_buses[car.profile.car_bus], config.car_fault,
                                             config.car_fault_seed, clock, resources)
    applied = None
    applied_path = config.file("applied")
    if applied_path is not None:
        applied = resources.enter_context(_Closing(CsvAppliedRecord(applied_path)))
    car_commands = None
    car_commands_path = config.file("car_commands")
    if car_commands_path is not None:  # with the CLOCK_MONOTONIC instant of a cycle
        car_commands = resources.enter_context(_Closing(CsvCarCommandRecord(
            car_commands_path, monotonic=True)))
    try:
        node = build_gateway(setup, options, link_bus, car, car_buses, applied)
    except ValueError as exc:
        raise ConfigRefused(_one_line(exc)) from exc
    # --zenoh: the car side live, read from an end of its own on each car bus
    telemetry = open_gateway_telemetry(
        (options.node_options or {}).get("zenoh"), car.profile.dbc,
        {number: _open(bus_config, resources) for number, bus_config in channels.items()}
        if (options.node_options or {}).get("zenoh") else {})
    if telemetry is not None:
        resources.callback(telemetry.close)

    def record(now_s: float) -> None:
        if car_commands is not None or telemetry is not None:
            sample = node.car.command_sample()
            if car_commands is not None:
                car_commands.write(now_s, sample, clock.wall_deadline(now_s))
            if telemetry is not None:
                telemetry.cycle(now_s, sample, node.state_samples)

    def run() -> int:
        timing = run_realtime(node, clock, stop, duration_s=config.duration_s,
                              tuning=_tuning(config), on_step=record,
                              on_ready=lambda: _ready(config))
        car_faults = _faults(car_buses[car.profile.car_bus])
        _summary(config, {**node.summary(), "timing": timing, **_faults(link_bus),
                          **({"car_fault_injection": car_faults["fault_injection"]}
                             if car_faults else {}),
                          **({"telemetry": telemetry.close()} if telemetry is not None
                             else {})})
        sup = node.supervisor
        print(f"gateway: {node.step_index} cycles, {node.state_samples} state samples, car "
              f"engagements {node.car.engagements}, supervision {sup.state} ({sup.fault}); "
              f"{timing['tuning'].get('scheduling')}", file=sys.stderr)
        return 0
    return run


def _car_emulator(config: NodeConfig, stop: Any, resources: ExitStack) -> Callable[[], int]:
    from hil.common.bus import is_test_bus
    from hil.common.runfolder import TRUTH_COLUMNS
    from hil.runner.nodes import build_car_emulator
    from hil.vehicle.car_emulator import run_realtime

    car = _car(config)
    channels = _car_buses(config, car)
    for bus_config in channels.values():  # an emulator belongs on a test bus only
        if not is_test_bus(bus_config.get("interface"), bus_config.get("channel")):
            raise ConfigRefused(f"the car emulator runs on test buses only (virtual or "
                                f"vcan*), not {bus_config.get('interface')}:"
                                f"{bus_config.get('channel')}")
    _check_duration(config)
    setup = _setup(config.run, car)
    clock = _clock(config)
    car_buses = {number: _open(bus_config, resources) for number, bus_config in channels.items()}
    node = build_car_emulator(setup, car, car_buses)
    emulator = node.emulator
    writer = None
    truth_path = config.file("truth")
    if truth_path is not None:
        try:
            handle = resources.enter_context(open(truth_path, "w", newline=""))
        except OSError as exc:
            raise ConfigRefused(f"cannot write {truth_path}: {exc.strerror or exc}") from exc
        writer = csv.writer(handle)
        # the run folder's truth columns, and the step's CLOCK_MONOTONIC instant
        writer.writerow((*TRUTH_COLUMNS, "monotonic_s"))

    def truth(now_s: float) -> None:
        if writer is not None and emulator.truth is not None:
            writer.writerow((*emulator.truth[:9], int(emulator.car.eps_active),
                             clock.wall_deadline(now_s)))

    def run() -> int:
        timing = run_realtime(node, clock, stop, duration_s=config.duration_s,
                              tuning=_tuning(config), on_step=truth,
                              on_ready=lambda: _ready(config))
        _summary(config, {"node": "car", "car": car.platform, **node.status(),
                          "timing": timing})
        print(f"car: {car.platform}, {timing['cycles']} cycles; "
              f"{timing['tuning'].get('scheduling')}", file=sys.stderr)
        return 0
    return run


def _recorder(config: NodeConfig, stop: Any, resources: ExitStack) -> Callable[[], int]:
    import json
    import time

    from hil.common.recorder import BusRecorder, LogFormatError

    _check_duration(config)
    out = config.file("log")
    if out is None:
        raise ConfigRefused("no log file given")
    bus = _open(config.bus, resources)
    try:
        recorder = BusRecorder(bus, out)
    except LogFormatError as exc:
        raise ConfigRefused(_one_line(exc)) from exc
    except (OSError, ValueError) as exc:  # e.g. unwritable
        raise ConfigRefused(f"cannot write {out}: {exc}", status=1) from exc

    def run() -> int:
        end = None if config.duration_s is None else time.monotonic() + config.duration_s
        recorder.start_notifier()
        _ready(config)
        while not stop() and (end is None or time.monotonic() < end):
            time.sleep(0.05)
        recorder.stop()
        summary = recorder.summary()
        path = config.file("summary")
        if path is not None:
            try:
                path.write_text(json.dumps(summary, indent=2) + "\n")
            except OSError as exc:
                print(f"hil record: cannot write {path}: {exc.strerror or exc}",
                      file=sys.stderr)
                return 1
        print(f"recorded {summary['frames']} frames to {out}", file=sys.stderr)
        return 0
    return run


_NODES = {PLANT: _plant, CONTROLLER: _controller, GATEWAY: _gateway, CAR: _car_emulator,
          RECORDER: _recorder}


class _Closing:
    """A record (``close()``) as a context manager."""

    def __init__(self, thing: Any) -> None:
        self.thing = thing

    def __enter__(self) -> Any:
        return self.thing

    def __exit__(self, *exc: Any) -> None:
        self.thing.close()


def _faults(bus: Any) -> dict[str, Any]:
    """The fault injector's summary when the node's bus has one."""
    summary = getattr(bus, "summary", None)
    return {"fault_injection": summary()} if callable(summary) and hasattr(bus, "wrapped") else {}


def _zenoh_sink(options: Any, setup: Any) -> Any:
    """The controller's own Zenoh sink (``node_options["zenoh"]``), or None."""
    settings = (options.node_options or {}).get("zenoh")
    if not settings:
        return None
    from hil.telemetry.runpart import sink_from_args

    return sink_from_args(argparse.Namespace(
        zenoh=True, **settings, scenario=options.scenario, controller=options.controller,
        trigger_mode=setup.trigger_mode, time_scale=options.time_scale))
