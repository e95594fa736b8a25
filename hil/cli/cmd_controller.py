"""``hil controller``: the CAN controller node as its own process.

    hil controller --interface socketcan --channel vcan0 --scenario round --out runs/x

Receives the plant's state frames, runs the same controller step object as
``hil sim`` and sends T and δ frames only at trigger instants (every sample
with --trigger-mode periodic), plus the heartbeat. On any bus other than
``virtual`` or ``vcan*`` it refuses to start without --arm. Stops at the end
of the scenario or on Ctrl-C/SIGTERM with the stop sequence (last neutral
command, heartbeat "stopping"); streams samples.csv and triggers.csv into
--out during the run and writes controller_summary.json at the end.
"""
from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

logger = logging.getLogger(__name__)


def add_parser(subparsers) -> argparse.ArgumentParser:
    from controller_app.law import CONTROLLER_NAMES
    from controller_app.law.reference import scenario_choices
    from hil.cli.procutil import HelpFormatter, add_node_config, scenario
    from hil.common import cliargs
    from hil.common.bus import add_bus_arguments
    from hil.runner.cli import add_fault_arguments, add_limit_arguments, add_loop_arguments
    from hil.telemetry.runpart import add_run_arguments

    parser = subparsers.add_parser(
        "controller", help="CAN controller node (the control law on the bus)",
        description=__doc__, formatter_class=HelpFormatter)
    add_node_config(parser)
    add_bus_arguments(parser)
    parser.add_argument("--scenario", default="round", type=scenario,
                        help=f"{scenario_choices()} (the reference)")
    parser.add_argument("--controller", default="et-acc", choices=CONTROLLER_NAMES,
                        help="control law")
    parser.add_argument("--trigger-mode", choices=("event", "periodic"), default=None,
                        help="periodic = both commands every sample (time-triggered baseline); "
                             "by default the controller's own (event for et-acc/et-dac/"
                             "et-acc-smooth/et-acc-car, periodic for rdc/stanley)")
    parser.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                        type=cliargs.override,
                        help="controller parameter override (repeatable)")
    parser.add_argument("--duration", type=cliargs.duration(), default=None,
                        help="scenario time to run [s], at most 1e6; by default the scenario's")
    parser.add_argument("--arm", action="store_true",
                        help="allow command frames on a bus that is not virtual/vcan*")
    parser.add_argument("--time-scale", type=cliargs.number(0.01, 1.0), default=1.0,
                        help="simulated seconds per wall second (same for every process)")
    parser.add_argument("--heartbeat-period", type=cliargs.positive(1.0, "s"), default=None,
                        help="heartbeat period [s]; by default the DBC's cycle time")
    parser.add_argument("--state-timeout", type=cliargs.positive(1.0, "s"), default=None,
                        help="no state sample for this long: fault [s] (default 0.05)")
    parser.add_argument("--heartbeat-bcm", action="store_true",
                        help="send the heartbeat with send_periodic (the kernel's broadcast "
                             "manager on socketcan) instead of from the loop")
    parser.add_argument("--out", type=cliargs.writable_dir, default=Path("runs/controller"),
                        help="folder for samples.csv, triggers.csv, controller_summary.json")
    add_loop_arguments(parser, prepare=False)
    parser.add_argument("--ready-file", type=Path, default=None, help=argparse.SUPPRESS)
    add_limit_arguments(parser)
    add_fault_arguments(parser)
    from hil.runner.cli import add_secoc_arguments

    add_secoc_arguments(parser)
    add_run_arguments(parser)  # --zenoh (off by default) and the session options
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    from hil.runner.nodeprocess import run_config_file, run_node

    if args.node_config is not None:
        return run_config_file(args.node_config, "controller")
    try:
        config = node_config(args)
    except ValueError as exc:  # the bus (BusConfigError) or the SecOC key
        print(f"hil controller: {exc}", file=sys.stderr)
        return 2
    return run_node(config)


def node_config(args: argparse.Namespace):
    """The node's configuration from its flags (what ``--node-config`` holds)."""
    from hil.cli.procutil import bus_options
    from hil.common.bus import is_test_bus, resolve_bus_config
    from hil.runner.cli import limits_from_args, options_from_args, secoc_key_from_args
    from hil.runner.nodeconfig import NodeConfig

    bus = bus_options(args)
    resolved = resolve_bus_config(bus)  # the limits' defaults depend on the bus
    test_bus = is_test_bus(resolved.get("interface"), resolved.get("channel"))
    limits = limits_from_args(args, test_bus)
    key = secoc_key_from_args(args, test_bus=test_bus)  # in memory, never in a file
    return NodeConfig(
        node="controller",
        run=options_from_args(args, duration_s=args.duration, limits=limits, run_dir=args.out,
                              secoc_key=key),
        bus=bus, files={"out": args.out, "ready": args.ready_file},
        fault=None if args.fault is None else str(args.fault), fault_seed=args.fault_seed,
        secoc=key is not None)
