"""Command-line options that several ``hil`` subcommands share (``hil run``,
``hil controller``): the command limits and law parameter overrides."""
from __future__ import annotations

import argparse
import dataclasses
from typing import Any

LIMIT_FLAGS = (("traction_min", "traction_min_n"), ("traction_max", "traction_max_n"),
               ("traction_rate", "traction_rate_nps"), ("steering_max", "steering_max_rad"),
               ("steering_rate", "steering_rate_radps"))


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


def add_fault_arguments(parser: argparse.ArgumentParser, run: bool = False,
                        car: bool = False) -> None:
    """``--fault SPEC`` (and, for ``hil run``, ``--plant-fault``) and ``--fault-seed``."""
    from hil.common import cliargs
    from hil.common.faultbus import fault_spec_type

    group = parser.add_argument_group(
        "fault injection (off by default; grammar in docs/reliability.md, e.g. "
        "tx:drop=0.05@0x0C8-0x0C9,delay=2ms,busoff=2s+0.5s)")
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


def with_faults(bus: Any, args: argparse.Namespace, clock: Any) -> Any:
    """The node's bus, through the fault injector when ``--fault`` was given."""
    if getattr(args, "fault", None) is None:
        return bus
    from hil.common.faultbus import FaultInjectingBus

    return FaultInjectingBus(bus, args.fault, clock, seed=args.fault_seed)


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
