"""What a run is asked to do, and which engine can do what."""
from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from hil.common.runparts import PartFactory
from hil.common.errors import UsageError


class OptionRefused(UsageError):
    """An option the chosen engine cannot honour (never silently dropped)."""


@dataclass(frozen=True)
class RunOptions:
    scenario: str = "round"  # a name of controller_app.law.reference.SCENARIOS | FILE.csv
    controller: str = "et-acc"  # a name of controller_app.law.CONTROLLER_NAMES
    run_dir: Path = Path("runs/hil")
    trigger_mode: str | None = None  # None: the controller's default
    duration_s: float | None = None  # scenario time [s]; None: the scenario's
    log_name: str = "bus.log"  # the bus log's name; its suffix picks the format
    controller_overrides: dict[str, Any] = field(default_factory=dict)  # law parameters
    limits: Any = None  # hil.link.safety.CommandLimits; None: the test-bus defaults
    heartbeat_period_s: float | None = None  # None: the DBC's [s]
    heartbeat_bcm: bool = False  # processes: heartbeat by send_periodic (the kernel's BCM)
    state_timeout_s: float | None = None  # controller state timeout [s]
    rt_priority: int = 0  # SCHED_FIFO priority of the loops (0: default scheduler)
    time_scale: float = 1.0  # simulated seconds per wall second (processes)
    ready_timeout_s: float = 60.0  # processes: how long each node may take to start [s]
    # processes: "fork" (each node forked from this process, which imported what the
    # nodes import) or "exec" (each node a new interpreter)
    spawn: str = "fork" if hasattr(os, "fork") else "exec"
    arm: bool = False  # allow command frames on a bus that is not a test bus
    realtime: bool = False  # embedded: pace the simulated clock at 1x wall time
    transport_delay: bool = False  # embedded: commands act one plant step late
    plant_overrides: dict[str, Any] = field(default_factory=dict)  # PlantConfig fields
    # --plant-param: model (5) and steering-actuator fields by name
    # (plant_emulator.params; e.g. steering_rate_limit_radps=0.35)
    plant_params: dict[str, Any] = field(default_factory=dict)
    waypoint_speed_mps: float | None = None  # CSV waypoint scenarios [m/s]
    parts: tuple[PartFactory, ...] = ()  # extra parts (the Zenoh bridge, ...)
    sink: Any = None  # embedded: the controller's telemetry sink
    controller_argv: tuple[str, ...] = ()  # processes: extra ``hil controller`` options
    bus_config: dict[str, Any] = field(default_factory=dict)  # processes: python-can config
    # fault injection (hil.common.faultbus spec strings) on the controller's and
    # the plant's bus, and the seed of their draws
    controller_fault: str | None = None
    plant_fault: str | None = None  # with a car: the gateway's link bus
    car_fault: str | None = None  # the chain: the gateway's car bus (opendbc bus 0)
    fault_seed: int = 0
    # the SecOC key of the link (hil.common.secoc.SecOcKey); None: E2E only
    secoc_key: Any = None
    # the chain (hil run --car): an opendbc platform, and (processes) the car's buses
    car: str | None = None
    car_bus_config: dict[str, Any] = field(default_factory=dict)  # opendbc bus 0
    adas_bus_config: dict[str, Any] = field(default_factory=dict)  # bus 2 (stock-ADAS side)
    progress: Callable[[float, float], None] | None = None  # (t, duration) now and then
    should_stop: Callable[[], bool] | None = None  # a signal asked the run to stop


#: what each engine cannot honour, with the reason shown to the user
UNSUPPORTED: dict[str, dict[str, str]] = {
    "embedded": {
        "spawn": "the embedded run starts no processes",
        "ready_timeout_s": "the embedded run starts no processes",
        "heartbeat_bcm": "the broadcast manager needs SocketCAN (processes mode)",
        "rt_priority": "the embedded run has no real-time loops (use --threads or processes)",
        "time_scale": "the embedded run is on the simulated clock (use --realtime for 1x)",
        "controller_argv": "the embedded run has no controller process",
        "car": "the chain has its own engine (hil.runner.chain.run_chain)",
        "car_fault": "there is no car bus without --car",
    },
    "threads": {
        "spawn": "threads start no processes",
        "ready_timeout_s": "threads start no processes",
        "realtime": "threads always run at 1x",
        "transport_delay": "threads have their real transport delay",
        "heartbeat_bcm": "the broadcast manager needs SocketCAN (processes mode)",
        "time_scale": "threads run at 1x",
        "parts": "extra parts (--zenoh) are polled by the embedded loop or run as processes; "
                 "use the embedded run (--realtime) or processes on vcan",
        "sink": "a telemetry sink needs the embedded run or processes",
        "plant_overrides": "plant overrides are only wired into the embedded run",
        "plant_params": "plant parameters are wired into the embedded run and processes "
                        "(hil plant --plant-param), not the threads run",
        "controller_argv": "threads have no controller process",
        "controller_fault": "fault injection is wired into the embedded and processes runs",
        "plant_fault": "fault injection is wired into the embedded and processes runs",
        "car_fault": "there is no car bus without --car",
        "car": "the chain runs embedded or as processes",
    },
    "chain": {
        "spawn": "the embedded chain starts no processes",
        "ready_timeout_s": "the embedded chain starts no processes",
        "car_bus_config": "the embedded chain is on virtual buses (SocketCAN: processes)",
        "adas_bus_config": "the embedded chain is on virtual buses (SocketCAN: processes)",
        "heartbeat_bcm": "the broadcast manager needs SocketCAN (hil gateway as a process)",
        "rt_priority": "the embedded chain has no real-time loops",
        "time_scale": "the embedded chain is on the simulated clock",
        "controller_argv": "the embedded chain has no controller process",
        "realtime": "the embedded chain runs on the simulated clock only",
        "transport_delay": "the chain has its own transport delay (one 10 ms cycle)",
        "plant_overrides": "the car emulator takes the car's parameters",
        "plant_params": "the chain has no plant emulator: the car emulator takes the car's "
                        "parameters (its port's limits act on the steering)",
    },
    "processes": {
        "realtime": "processes always run on monotonic clocks (use --time-scale)",
        "transport_delay": "processes have their real transport delay",
        "plant_overrides": "plant overrides are only wired into the embedded run",
        "sink": "the controller process opens its own sink (--zenoh)",
        "waypoint_speed_mps": "the node processes take the scenario's default waypoint speed",
    },
    # processes with a car: what the gateway and the car emulator processes do not take
    "processes-chain": {
        "plant_params": "the chain has no plant emulator: the car emulator takes the car's "
                        "parameters (its port's limits act on the steering)",
    },
}

_DEFAULTS = RunOptions()


def option_flag(name: str) -> str:
    """The command-line spelling of an option (for messages)."""
    return {"heartbeat_bcm": "--heartbeat-bcm", "rt_priority": "--rt-priority",
            "time_scale": "--time-scale", "ready_timeout_s": "--ready-timeout",
            "spawn": "--spawn",
            "realtime": "--realtime", "parts": "--zenoh",
            "transport_delay": "transport_delay", "plant_overrides": "plant overrides",
            "sink": "a telemetry sink", "controller_argv": "controller process options",
            "waypoint_speed_mps": "--waypoint-speed", "controller_fault": "--fault",
            "plant_fault": "--plant-fault", "car_fault": "--car-fault",
            "plant_params": "--plant-param", "car": "--car",
            "car_bus_config": "--car-interface/--car-channel",
            "adas_bus_config": "--adas-channel"}.get(name, name)


def refuse_unsupported(engine: str, options: RunOptions) -> None:
    """Raise :class:`OptionRefused` for the first option ``engine`` cannot honour
    that differs from its default."""
    for name, reason in UNSUPPORTED[engine].items():
        if getattr(options, name) != getattr(_DEFAULTS, name):
            raise OptionRefused(f"{option_flag(name)} is not supported by the {engine} run: "
                                f"{reason}")


def replace(options: RunOptions, **changes: Any) -> RunOptions:
    return dataclasses.replace(options, **changes)
