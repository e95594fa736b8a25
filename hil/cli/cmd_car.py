"""``hil car``: a car emulator as its own process: the car's motion
(opendbc's single-track model with the car's parameters) behind emulated
EPS/ACC units that speak the car's CAN (its frames at its rates, counters,
checksums; command checks, cadence, limits, faults reported as the real
units do). For the gateway's tests and demos (docs/vehicle.md).

    hil car --car TESLA_MODEL_3 -i socketcan -c vcan1 --adas-channel vcan2 \\
            --scenario round-smooth --truth runs/x/truth.csv

Its own bus (``-i/-c/-b``, as every command's) is the car's; ``--adas-channel``
the stock-ADAS side on the same interface. ``--car-interface/--car-channel/
--car-bitrate`` still work and say they are deprecated.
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
    from hil.runner.cli import add_loop_arguments
    from hil.vehicle.cars import PROFILES

    parser = subparsers.add_parser(
        "car", help="car emulator: the car's motion behind its own CAN (opendbc)",
        description=__doc__, formatter_class=HelpFormatter)
    add_node_config(parser)
    parser.add_argument("--car", default=None, choices=sorted(PROFILES),
                        help="opendbc platform of the car (required without --node-config)")
    # the emulator's own bus (-i/-c/-b, as every command's) is the car's; --car-* deprecated
    add_bus_arguments(parser, name="car", title="the car's bus (opendbc bus 0; python-can: "
                      "options, then CAN_INTERFACE/CAN_CHANNEL/CAN_BITRATE, then can.conf)")
    parser.add_argument("--adas-channel", default=None, metavar="CHANNEL",
                        help="the stock-ADAS side (opendbc bus 2) on the same interface")
    parser.add_argument("--scenario", default="round", type=scenario,
                        help=f"{scenario_choices()}: its initial state is the car's")
    parser.add_argument("--time-scale", type=cliargs.number(0.01, 1.0), default=1.0,
                        help="simulated seconds per wall second (the same for every process)")
    parser.add_argument("--duration", type=cliargs.duration(), default=None,
                        help="stop after this much time [s]; by default at Ctrl-C")
    parser.add_argument("--summary", type=cliargs.writable_file, default=None,
                        help="write the summary JSON here")
    parser.add_argument("--truth", type=cliargs.writable_file, default=None,
                        help="stream the ground truth every 10 ms (its own clock, with the "
                             "CLOCK_MONOTONIC instant of each step) to this CSV")
    add_loop_arguments(parser, prepare=False)
    parser.add_argument("--ready-file", type=Path, default=None, help=argparse.SUPPRESS)
    parser.set_defaults(func=run, node_parser=parser)
    return parser


def run(args: argparse.Namespace) -> int:
    from hil.common.bus import BusConfigError
    from hil.runner.nodeprocess import run_config_file, run_node

    if args.node_config is not None:
        return run_config_file(args.node_config, "car")
    if args.car is None:  # required unless the config file names the car
        args.node_parser.error("the following arguments are required: --car")
    try:
        config = node_config(args)
    except (BusConfigError, KeyError, ValueError) as exc:
        print(f"hil car: {exc.args[0] if isinstance(exc, KeyError) else exc}", file=sys.stderr)
        return 2
    return run_node(config)


def node_config(args: argparse.Namespace):
    """The node's configuration from its flags (what ``--node-config`` holds)."""
    from hil.common.bus import car_bus_configs
    from hil.runner.cli import options_from_args
    from hil.runner.nodeconfig import NodeConfig
    from hil.vehicle.cars import get_profile

    profile = get_profile(args.car)
    return NodeConfig(
        node="car", run=options_from_args(args),
        car_buses=car_bus_configs(args, args.car, profile.car_bus, profile.adas_bus),
        files={"summary": args.summary, "truth": args.truth, "ready": args.ready_file},
        duration_s=args.duration)
