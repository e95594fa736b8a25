"""What a run is asked to do, and which engine can do what."""
from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hil.common.errors import UsageError

if TYPE_CHECKING:
    from hil.common.runparts import PartFactory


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
    # the loops' remedies (hil.common.rttuning.LoopTuning: gc policy, freeze, mlock,
    # CPUs, work ahead of the deadline) of the plant, and from it of every node
    # (hil.runner.nodes.node_tuning); None: the defaults
    tuning: Any = None
    controller_cpus: tuple[int, ...] | None = None  # the controller loop's CPU affinity
    # the engine: "embedded", "threads", "processes", or None: from the bus (the
    # virtual bus embedded, any other bus as processes; hil.runner.run.choose_engine)
    engine: str | None = None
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
    # settings every node is handed as they are (JSON values; in the node
    # processes' config files): e.g. "zenoh" (the controller's sink in its own
    # process); never a secret (the SecOC key goes by the environment)
    node_options: dict[str, Any] = field(default_factory=dict)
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
    # the embedded chain: an INS on the emulated car, (σ position [m], σ heading [rad])
    # of its fixes, one per car-side cycle, fused by the pose estimator; None: none
    ins: tuple[float, float] | None = None
    progress: Callable[[float, float], None] | None = None  # (t, duration) now and then
    should_stop: Callable[[], bool] | None = None  # a signal asked the run to stop


def _always(options: RunOptions) -> bool:
    return True


def _simulated(options: RunOptions) -> bool:
    return not options.realtime


def _without_car(options: RunOptions) -> bool:
    return not options.car


_NO_PROCESSES = "it starts no processes (the nodes run as processes on a SocketCAN or " \
                "udp_multicast bus)"
_SIMULATED = "it is on the simulated clock, as fast as the CPU allows (--realtime paces it)"
_NO_NODE_LOOPS = "its nodes are stepped in one loop, not in the real-time node loops " \
                 "(--threads or processes)"
_NO_CAR_BUS = "there is no car bus without --car"
_NO_INS = "the INS is emulated on the embedded chain's car (hil run --car)"
_NO_INS_PROCESSES = ("the INS is emulated in the embedded chain; as processes, give the "
                     "gateway's car side your INS's fixes (CarSide.pose_fix)")
_NO_PLANT = "the chain has no plant emulator: the car emulator takes the car's parameters " \
            "(its port's limits act on the steering)"

#: what each engine cannot honour: option -> (reason, when the rule applies);
#: everything else every engine wires the same way (hil.runner.nodes)
UNSUPPORTED: dict[str, dict[str, tuple[str, Callable[[RunOptions], bool]]]] = {
    "embedded": {
        "spawn": (_NO_PROCESSES, _always),
        "ready_timeout_s": (_NO_PROCESSES, _always),
        # a periodic sender's frames carry no time of the run's clock there
        "heartbeat_bcm": ("a periodic sender needs a bus on a real clock (--threads or "
                          "processes)", _always),
        "rt_priority": (_SIMULATED, _simulated),
        "time_scale": (_SIMULATED, _simulated),
        "tuning": (_NO_NODE_LOOPS, _always),
        "controller_cpus": (_NO_NODE_LOOPS, _always),
        "car": ("a run with a car is the chain (hil.runner.run.run chooses it)", _always),
        "car_fault": (_NO_CAR_BUS, _always),
        "ins": (_NO_INS, _always),
    },
    "threads": {
        "spawn": (_NO_PROCESSES, _always),
        "ready_timeout_s": (_NO_PROCESSES, _always),
        "transport_delay": ("threads have their real transport delay", _always),
        "car": ("the chain runs embedded or as processes", _always),
        "car_fault": (_NO_CAR_BUS, _always),
        "ins": (_NO_INS, _always),
    },
    "chain": {
        "spawn": (_NO_PROCESSES, _always),
        "ready_timeout_s": (_NO_PROCESSES, _always),
        "car_bus_config": ("the embedded chain is on virtual buses (other buses: processes)",
                           _always),
        "adas_bus_config": ("the embedded chain is on virtual buses (other buses: processes)",
                            _always),
        "heartbeat_bcm": ("a periodic sender needs a bus on a real clock (the chain as "
                          "processes)", _always),
        "rt_priority": (_SIMULATED, _simulated),
        "time_scale": (_SIMULATED, _simulated),
        "tuning": (_NO_NODE_LOOPS, _always),
        "controller_cpus": (_NO_NODE_LOOPS, _always),
        "transport_delay": ("the chain has its own transport delay (one 10 ms cycle)", _always),
        "plant_overrides": (_NO_PLANT, _always),
        "plant_params": (_NO_PLANT, _always),
    },
    "processes": {
        "transport_delay": ("processes have their real transport delay", _always),
        "sink": ("a sink object cannot cross into the controller's process (its own sink: "
                 "--zenoh)", _always),
        "car_fault": (_NO_CAR_BUS, _without_car),
        "ins": (_NO_INS_PROCESSES, _always),
    },
    # processes with a car: what the gateway and the car emulator processes do not take
    "processes-chain": {
        "plant_overrides": (_NO_PLANT, _always),
        "plant_params": (_NO_PLANT, _always),
    },
}

_DEFAULTS = RunOptions()


def option_flag(name: str) -> str:
    """The command-line spelling of an option (for messages)."""
    from hil.runner.cli import option_flag as flag

    return flag(name)


def refusals(engine: str, options: RunOptions) -> list[str]:
    """Every option ``engine`` cannot honour that differs from its default, as
    the messages :func:`refuse_unsupported` raises."""
    out = []
    for name, (reason, applies) in UNSUPPORTED[engine].items():
        if getattr(options, name) != getattr(_DEFAULTS, name) and applies(options):
            out.append(f"{option_flag(name)} is not supported by the {engine} run: {reason}")
    return out


def refuse_unsupported(engine: str, options: RunOptions) -> None:
    """Raise :class:`OptionRefused` for the first option ``engine`` cannot honour
    that differs from its default."""
    refused = refusals(engine, options)
    if refused:
        raise OptionRefused(refused[0])


def replace(options: RunOptions, **changes: Any) -> RunOptions:
    return dataclasses.replace(options, **changes)
