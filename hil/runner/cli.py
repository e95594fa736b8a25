"""Command-line options that several ``hil`` subcommands share (``hil run``,
``hil timing`` and the node processes ``hil plant``, ``hil controller``, ``hil
gateway``, ``hil car``), and the one table between their command lines and
:class:`hil.runner.options.RunOptions` (:data:`OPTION_FLAGS`,
:func:`options_from_args`): the process engine does not turn options back
into command lines (it writes each node a config file,
:mod:`hil.runner.nodeconfig`), so this is the only place where a flag meets
its field."""
from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Callable
from typing import Any

#: argparse dest of the command-limit flags -> CommandLimits field
LIMIT_FLAGS = (("traction_min", "traction_min_n"), ("traction_max", "traction_max_n"),
               ("traction_rate", "traction_rate_nps"), ("steering_max", "steering_max_rad"),
               ("steering_rate", "steering_rate_radps"))


def _overrides(items: list[str]) -> dict[str, Any]:
    return parse_overrides(items)


#: RunOptions field -> (flag, argparse dest, conversion of the parsed value or
#: None); a subcommand without the flag leaves the field at its default
OPTION_FLAGS: dict[str, tuple[str, str | None, Callable[[Any], Any] | None]] = {
    "scenario": ("--scenario", "scenario", None),
    "controller": ("--controller", "controller", None),
    "trigger_mode": ("--trigger-mode", "trigger_mode", None),
    "controller_overrides": ("--param", "param", _overrides),
    "plant_params": ("--plant-param", "plant_param", _overrides),
    "heartbeat_period_s": ("--heartbeat-period", "heartbeat_period", None),
    "heartbeat_bcm": ("--heartbeat-bcm", "heartbeat_bcm", None),
    "state_timeout_s": ("--state-timeout", "state_timeout", None),
    "rt_priority": ("--rt-priority", "rt_priority", None),
    "controller_cpus": ("--controller-cpus", "controller_cpus", None),
    "time_scale": ("--time-scale", "time_scale", None),
    "ready_timeout_s": ("--ready-timeout", "ready_timeout", None),
    "spawn": ("--spawn", "spawn", None),
    "arm": ("--arm", "arm", None),
    "realtime": ("--realtime", "realtime", None),
    "waypoint_speed_mps": ("--waypoint-speed", "waypoint_speed", None),
    "fault_seed": ("--fault-seed", "fault_seed", None),
    "car": ("--car", "car", None),
    "ins": ("--ins", "ins", None),
    # flags whose value is built from several options (see options_from_args)
    "controller_fault": ("--fault", None, None),
    "plant_fault": ("--plant-fault", None, None),
    "car_fault": ("--car-fault", None, None),
    "secoc_key": ("--secoc-key-file/--no-secoc", None, None),
    "limits": ("--traction-*/--steering-*", None, None),
    "tuning": ("--gc/--no-freeze/--mlock/--cpus/--prepare-ms", None, None),
    "engine": ("--threads", None, None),
    "parts": ("--zenoh", None, None),
    "bus_config": ("--interface/--channel", None, None),
    "car_bus_config": ("--car-interface/--car-channel", None, None),
    "adas_bus_config": ("--adas-channel", None, None),
    # what no command line sets (the library's and the tests' options)
    "transport_delay": ("transport_delay", None, None),
    "plant_overrides": ("plant overrides", None, None),
    "sink": ("a telemetry sink", None, None),
}


def option_flag(name: str) -> str:
    """The command-line spelling of a RunOptions field (for messages)."""
    return OPTION_FLAGS.get(name, (name,))[0]


def options_from_args(args: argparse.Namespace, **given: Any) -> Any:
    """The RunOptions a subcommand's parsed ``args`` describe, by
    :data:`OPTION_FLAGS`; ``given`` (fields built by the caller: the bus
    configs, the run folder, ...) win."""
    from hil.runner.options import RunOptions

    values: dict[str, Any] = {}
    missing = object()
    for name, (_, dest, convert) in OPTION_FLAGS.items():
        if dest is None:
            continue
        value = getattr(args, dest, missing)
        if value is missing or (value is None and name in ("spawn", "controller_cpus")):
            continue
        values[name] = convert(value) if convert is not None else value
    tuning = tuning_from_args(args)
    if tuning is not None and tuning != _default_tuning():
        values["tuning"] = tuning  # the defaults stay None: "each node's own"
    zenoh = zenoh_settings(args)
    if zenoh:
        values["node_options"] = {"zenoh": zenoh}
    values.update(given)
    return RunOptions(**values)


def zenoh_settings(args: argparse.Namespace) -> dict[str, Any] | None:
    """The Zenoh options of ``args`` (``--zenoh`` given), as the node processes
    take them (``RunOptions.node_options["zenoh"]``); None when Zenoh is off."""
    if not getattr(args, "zenoh", False):
        return None
    settings = {key: getattr(args, key, None) for key in (
        "prefix", "vehicle", "zenoh_mode", "zenoh_connect", "zenoh_listen", "zenoh_config")}
    if getattr(args, "car_bus_hz", None) is not None:  # the gateway's car buses live
        settings["car_bus_hz"] = float(args.car_bus_hz)
    return settings


def add_loop_arguments(parser: argparse.ArgumentParser, *, prepare: bool = True,
                       controller_cpus: bool = False) -> None:
    """The real-time loops' remedies (:class:`hil.common.rttuning.LoopTuning`):
    ``--rt-priority``, ``--gc``, ``--no-freeze``, ``--mlock``, ``--cpus``
    (``--prepare-ms``, ``--controller-cpus`` where they apply)."""
    from hil.common import cliargs

    group = parser.add_argument_group("real-time loop (hil.common.nodeloop)")
    group.add_argument("--rt-priority", type=cliargs.integer(0, 99), default=0,
                       help="the loops under SCHED_FIFO at this priority (1-99, needs "
                            "root/CAP_SYS_NICE; 0 = default scheduler)")
    group.add_argument("--gc", choices=("auto", "slack"), default="slack",
                       help="auto: Python's automatic collections; slack: the same "
                            "collections, run by the loop in its slack (before the plant's "
                            "deadline, after a cycle's or a sample's work)")
    group.add_argument("--no-freeze", action="store_true",
                       help="do not gc.freeze() the objects that exist at the start")
    group.add_argument("--mlock", action="store_true",
                       help="mlockall(MCL_CURRENT | MCL_FUTURE) (root or CAP_IPC_LOCK)")
    group.add_argument("--cpus", type=cliargs.cpu_list, default=None,
                       help="CPU affinity of the loop (the plant's, and the vehicle side's), "
                            "e.g. 1 or 0,1")
    if controller_cpus:
        group.add_argument("--controller-cpus", type=cliargs.cpu_list, default=None,
                           help="CPU affinity of the controller's loop")
    if prepare:
        group.add_argument("--prepare-ms", default=1.0,
                           type=cliargs.number(0.0, 10.0, exclusive_maximum=True, unit="ms"),
                           help="plant: integrate this long before each send instant [ms], "
                                "less than one 10 ms period (0: at it)")


def _default_tuning() -> Any:
    from hil.common.rttuning import LoopTuning

    return LoopTuning()


def tuning_from_args(args: argparse.Namespace) -> Any:
    """The LoopTuning of :func:`add_loop_arguments`'s flags (None: not given here)."""
    if not hasattr(args, "gc"):
        return None
    from hil.common.rttuning import LoopTuning

    return LoopTuning(gc=args.gc, freeze=not args.no_freeze, mlock=args.mlock, cpus=args.cpus,
                      prepare_s=getattr(args, "prepare_ms", 1.0) * 1e-3)


def add_limit_arguments(parser: argparse.ArgumentParser) -> None:
    from hil.common import cliargs
    from hil.link.safety import CommandLimits

    d, v = CommandLimits(), CommandLimits.vehicle()
    group = parser.add_argument_group(
        "command limits (saturation and rate, on every bus; default: test-bus values on "
        "virtual/vcan*, vehicle values on any other bus)")
    group.add_argument("--traction-min", type=cliargs.finite(-20000.0, 20000.0, "N"),
                       default=None,
                       help=f"[N] (test bus {d.traction_min_n:g}, vehicle {v.traction_min_n:g})")
    group.add_argument("--traction-max", type=cliargs.finite(-20000.0, 20000.0, "N"),
                       default=None,
                       help=f"[N] (test bus {d.traction_max_n:g}, vehicle {v.traction_max_n:g})")
    group.add_argument("--traction-rate", type=cliargs.positive(1.0e9, "N/s"), default=None,
                       help=f"[N/s] (test bus {d.traction_rate_nps:g}, vehicle "
                            f"{v.traction_rate_nps:g})")
    group.add_argument("--steering-max", type=cliargs.positive(1.0, "rad"), default=None,
                       help=f"|δ| [rad] (test bus {d.steering_max_rad:g}, vehicle "
                            f"{v.steering_max_rad:g})")
    group.add_argument("--steering-rate", type=cliargs.positive(1.0e6, "rad/s"), default=None,
                       help=f"[rad/s] (test bus {d.steering_rate_radps:g}, vehicle "
                            f"{v.steering_rate_radps:g})")


# the example of --help: T and δ of the DBC (a test parses it against the DBC's IDs)
FAULT_SPEC_EXAMPLE = "tx:drop=0.05@0x0C8-0x0C9,delay=2ms,busoff=2s+0.5s"


def add_fault_arguments(parser: argparse.ArgumentParser, run: bool = False,
                        car: bool = False) -> None:
    """``--fault SPEC`` (and, for ``hil run``, ``--plant-fault``) and ``--fault-seed``."""
    from hil.common import cliargs
    from hil.common.faultbus import fault_spec_type

    group = parser.add_argument_group(
        "fault injection (off by default; grammar in docs/reliability.md, e.g. "
        f"{FAULT_SPEC_EXAMPLE})")
    group.add_argument("--fault", type=fault_spec_type, default=None, metavar="SPEC",
                       help="faults on the controller's bus" if run else
                       "faults on this node's bus (what it sends: tx:, receives: rx:)")
    if run:
        group.add_argument("--plant-fault", type=fault_spec_type, default=None, metavar="SPEC",
                           help="faults on the plant's bus (with --car: the gateway's link bus)")
    if run or car:
        group.add_argument("--car-fault", type=fault_spec_type, default=None, metavar="SPEC",
                           help="with --car: faults on the gateway's car bus (opendbc bus 0: "
                                "the car port's frames out, the car's in)" if run else
                           "faults on the car bus (opendbc bus 0)")
    group.add_argument("--fault-seed", type=cliargs.integer(0, 2**31 - 1), default=0,
                       help="seed of the injected faults' draws (same seed: same faults)")


def limits_from_args(args: argparse.Namespace, test_bus: bool = True) -> Any:
    """The command limits: the explicit flags over the bus's defaults."""
    from hil.link.safety import CommandLimits

    base = CommandLimits() if test_bus else CommandLimits.vehicle()
    given = {field: getattr(args, flag) for flag, field in LIMIT_FLAGS
             if getattr(args, flag, None) is not None}
    return dataclasses.replace(base, **given)


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """``NAME=VALUE`` items: bools, ints and floats recognised, else strings."""
    overrides: dict[str, Any] = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or not name.strip():
            raise ValueError(f"--param must be NAME=VALUE, got {item!r}")
        value: Any = text
        lowered = text.strip().lower()
        if lowered in ("true", "false"):
            value = lowered == "true"
        else:
            for kind in (int, float):
                try:
                    value = kind(text)
                    break
                except ValueError:
                    pass
        overrides[name.strip()] = value
    return overrides


def add_secoc_arguments(parser: argparse.ArgumentParser, run: bool = False) -> None:
    """``--secoc-key-file`` and ``--no-secoc`` (docs/reliability.md, "Authenticated link")."""
    group = parser.add_argument_group(
        "link authentication (AUTOSAR SecOC style, AES-CMAC; on whenever a key is given)")
    group.add_argument("--secoc-key-file", default=None, metavar="FILE",
                       help="the link's AES-128 key: 32 hex digits or 16 bytes, mode 600; "
                            "default: $HIL_SECOC_KEY" + (
                                ", else a throw-away key for this run (test buses only)"
                                if run else ", else none (E2E only; no arming on a bus "
                                "that is not virtual/vcan*)"))
    group.add_argument("--no-secoc", action="store_true",
                       help="E2E only, even if a key is configured (test buses only)")


def secoc_key_from_args(args: argparse.Namespace, *, test_bus: bool,
                        throwaway: bool = False) -> Any:
    """The SecOC key the options give (None: E2E only); ValueError (one line) for a
    bad key file, or ``--no-secoc`` on a bus that is not a test bus."""
    from hil.common.secoc import SecOcKey, SecOcKeyError, load_key

    if getattr(args, "no_secoc", False):
        if not test_bus:
            raise ValueError("--no-secoc: only on a test bus (virtual or vcan*): "
                             "unauthenticated commands could move a vehicle")
        return None
    try:
        key = load_key(getattr(args, "secoc_key_file", None))
    except SecOcKeyError as exc:
        raise ValueError(str(exc)) from None
    if key is None and throwaway and test_bus:
        key = SecOcKey.generate()
    return key
