"""``hil plant``: the real-time plant emulator as its own process.

    hil plant --interface socketcan --channel vcan0 --scenario round

Integrates model (5) with RK4 in 1 ms sub-steps on an instant grid (each
command from its receive timestamp, each state frame for its nominal instant:
a late wake-up sends late, the trajectory does not change), holds the last
valid T and δ, sends the state frames at 100 Hz and PlantStatus at 10 Hz,
checks every command and heartbeat frame, and goes to its latched safe state
when the controller's heartbeat is lost or never arrives (docs/hil-runtime.md).
Runs until Ctrl-C/SIGTERM (or --duration), then writes --summary; the applied
commands stream to --applied during the run. ``--plant-param`` sets a field of
model (5) or the steering actuator's rate limit, e.g.

    hil plant --interface socketcan --channel vcan0 --plant-param steering_rate_limit_radps=0.35
"""
from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

logger = logging.getLogger(__name__)


def add_parser(subparsers) -> argparse.ArgumentParser:
    from controller_app.law.reference import scenario_choices
    from hil.cli.procutil import HelpFormatter, add_node_config, scenario
    from hil.common import cliargs
    from hil.common.bus import add_bus_arguments
    from hil.runner.cli import add_fault_arguments, add_loop_arguments

    parser = subparsers.add_parser(
        "plant", help="real-time plant emulator node (model (5) at 1 kHz on the bus)",
        description=__doc__, formatter_class=HelpFormatter)
    add_node_config(parser)
    add_bus_arguments(parser)
    parser.add_argument("--scenario", default="round", type=scenario,
                        help=f"{scenario_choices()}: sets the initial state")
    parser.add_argument("--time-scale", type=cliargs.number(0.01, 1.0), default=1.0,
                        help="simulated seconds per wall second (< 1 for slow VMs; the same "
                             "for every process of a run)")
    parser.add_argument("--duration", type=cliargs.duration(), default=None,
                        help="stop after this much simulated time [s]; by default until Ctrl-C")
    parser.add_argument("--heartbeat-period", type=cliargs.positive(1.0, "s"), default=None,
                        help="expected controller heartbeat period [s]; by default the DBC's")
    parser.add_argument("--plant-param", action="append", default=[], metavar="NAME=VALUE",
                        type=cliargs.override,
                        help="plant parameter (repeatable): a model (5) field (VehicleParams, "
                             "e.g. mass_kg=1776) or the steering actuator's rate limit "
                             "(steering_rate_limit_radps=0.35 rad/s of road wheel)")
    parser.add_argument("--spin-us", type=cliargs.non_negative(9999.0, "µs"), default=0.0,
                        help="busy-wait the last N µs before each deadline (precision vs CPU)")
    parser.add_argument("--summary", type=cliargs.writable_file, default=None,
                        help="write the summary JSON here")
    parser.add_argument("--applied", type=cliargs.writable_file, default=None,
                        help="stream every applied command (t, command, value) to this CSV")
    add_loop_arguments(parser)
    parser.add_argument("--ready-file", type=Path, default=None, help=argparse.SUPPRESS)
    add_fault_arguments(parser)
    from hil.runner.cli import add_secoc_arguments

    add_secoc_arguments(parser)
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    from hil.common.bus import BusConfigError
    from hil.runner.nodeprocess import run_config_file, run_node

    if args.node_config is not None:
        return run_config_file(args.node_config, "plant")
    try:
        config = node_config(args)
    except (BusConfigError, ValueError) as exc:  # the bus, or the SecOC key
        print(f"hil plant: {exc}", file=sys.stderr)
        return 2
    return run_node(config)


def node_config(args: argparse.Namespace):
    """The node's configuration from its flags (what ``--node-config`` holds;
    the SecOC key stays in memory, never in a file)."""
    from hil.cli.procutil import bus_options, node_secoc_key
    from hil.runner.cli import options_from_args, parse_overrides
    from hil.runner.nodeconfig import NodeConfig
    from plant_emulator.params import plant_parameters

    plant_parameters(parse_overrides(args.plant_param))  # refused before any bus is looked at
    bus = bus_options(args)
    key = node_secoc_key(args, bus)
    return NodeConfig(
        node="plant", run=options_from_args(args, secoc_key=key), bus=bus,
        files={"summary": args.summary, "applied": args.applied, "ready": args.ready_file},
        duration_s=args.duration, spin_s=args.spin_us * 1e-6,
        fault=None if args.fault is None else str(args.fault), fault_seed=args.fault_seed,
        secoc=key is not None)
