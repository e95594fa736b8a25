"""``hil gateway``: the vehicle gateway as its own process (docs/vehicle.md).

    hil gateway --car TESLA_MODEL_3 -i socketcan -c vcan0 \\
                --car-interface socketcan --car-channel vcan1 --adas-channel vcan2

Its own bus (``-i/-c/-b``, as every command's) is the link; the car's buses
carry the ``--car-`` prefix (``--adas-channel``: the stock-ADAS side on the
same interface). ``--link-interface/--link-channel/--link-bitrate`` still work
and say they are deprecated.

Towards the controller (the link: the project's DBC) it is what the plant
emulator is: it checks every command and heartbeat frame, supervises the
controller and answers with the state frames at 100 Hz (the pose estimated
from the car's sensors). Towards the car (opendbc's car port for --car) it
sends, every 10 ms, the frames the car demands at its cadence, with its
counters, checksums and limits, and reads its CarState. The car is engaged
only while the controller is armed and the car allows it; heartbeat loss or
any fault disengages it. With --zenoh it publishes the car side live (what
``hil monitor`` and ``hil foxglove`` show). On a car bus that is not
virtual/vcan*, --arm is required, and so is a SecOC key (--secoc-key-file or
$HIL_SECOC_KEY): without an authenticated link anyone on the link bus could
drive the car. Runs until Ctrl-C/SIGTERM (or --duration), then writes --summary.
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
    from hil.common.bus import add_bus_arguments, add_named_bus_arguments
    from hil.runner.cli import add_fault_arguments, add_loop_arguments, add_secoc_arguments
    from hil.telemetry.runpart import add_run_arguments
    from hil.vehicle.cars import PROFILES

    parser = subparsers.add_parser(
        "gateway", help="vehicle gateway: the controller's link on one bus, a car on another",
        description=__doc__, formatter_class=HelpFormatter)
    add_node_config(parser)
    parser.add_argument("--car", default=None, choices=sorted(PROFILES),
                        help="opendbc platform of the car (required without --node-config)")
    # the gateway's own bus (-i/-c/-b, as every command's) is the link; --link-* deprecated
    add_bus_arguments(parser, name="link", title="the link to the controller (the project's "
                      "DBC; python-can: options, then CAN_INTERFACE/CAN_CHANNEL/CAN_BITRATE, "
                      "then can.conf)")
    add_named_bus_arguments(parser, "car", "the car (opendbc bus 0; the stock-ADAS side, "
                            "bus 2, on --adas-channel)", extra_channels=("adas",))
    parser.add_argument("--arm", action="store_true",
                        help="allow command frames on a car bus that is not virtual/vcan*")
    parser.add_argument("--scenario", default="round", type=scenario,
                        help=f"{scenario_choices()}: its initial pose is the estimator's "
                             "origin (X, Y, ψ)")
    parser.add_argument("--time-scale", type=cliargs.number(0.01, 1.0), default=1.0,
                        help="simulated seconds per wall second (the same for every process)")
    parser.add_argument("--duration", type=cliargs.duration(), default=None,
                        help="stop after this much time [s]; by default at Ctrl-C")
    parser.add_argument("--heartbeat-period", type=cliargs.positive(1.0, "s"), default=None,
                        help="expected controller heartbeat period [s]; by default the DBC's")
    parser.add_argument("--summary", type=cliargs.writable_file, default=None,
                        help="write the summary JSON here")
    parser.add_argument("--applied", type=cliargs.writable_file, default=None,
                        help="stream every applied command (t, command, value) to this CSV")
    parser.add_argument("--car-commands", type=cliargs.writable_file, default=None,
                        help="stream the car side's commands every 10 ms cycle (held, "
                             "requested, sent by the port, clamped; with the CLOCK_MONOTONIC "
                             "instant of each cycle) to this CSV (a run folder's "
                             "car_commands.csv)")
    add_loop_arguments(parser, prepare=False)
    parser.add_argument("--ready-file", type=Path, default=None, help=argparse.SUPPRESS)
    add_fault_arguments(parser, car=True)  # --fault on the link bus, --car-fault on bus 0
    add_secoc_arguments(parser)
    # --zenoh: the car side live (car/commands, car_bus/<Message>, adas_bus/<Message>)
    add_run_arguments(parser, car_side=True, zenoh_help=(
        "publish the car side on Zenoh: car/commands every cycle, the car buses decoded "
        "with the car's DBC (car_bus/<Message>, adas_bus/<Message>), gateway/stats; "
        "default off"))
    parser.set_defaults(func=run, node_parser=parser)
    return parser


def run(args: argparse.Namespace) -> int:
    from hil.common.bus import BusConfigError
    from hil.runner.nodeprocess import run_config_file, run_node

    if args.node_config is not None:
        return run_config_file(args.node_config, "gateway")
    if args.car is None:  # required unless the config file names the car
        args.node_parser.error("the following arguments are required: --car")
    try:
        config = node_config(args)
    except (BusConfigError, KeyError, ValueError) as exc:
        print(f"hil gateway: {exc.args[0] if isinstance(exc, KeyError) else exc}",
              file=sys.stderr)
        return 2
    return run_node(config)


def node_config(args: argparse.Namespace):
    """The node's configuration from its flags (what ``--node-config`` holds;
    the SecOC key stays in memory, never in a file)."""
    from hil.common.bus import car_bus_configs, is_test_bus, named_bus_config
    from hil.runner.cli import options_from_args, secoc_key_from_args
    from hil.runner.nodeconfig import NodeConfig
    from hil.vehicle.cars import get_profile

    profile = get_profile(args.car)
    link = named_bus_config(args, "link")
    channels = car_bus_configs(args, args.car, profile.car_bus, profile.adas_bus)
    test_buses = all(is_test_bus(c["interface"], c["channel"]) for c in [link, *channels.values()])
    key = secoc_key_from_args(args, test_bus=test_buses)
    return NodeConfig(
        node="gateway", run=options_from_args(args, secoc_key=key), bus=link,
        car_buses=channels,
        files={"summary": args.summary, "applied": args.applied,
               "car_commands": args.car_commands, "ready": args.ready_file},
        duration_s=args.duration, fault=None if args.fault is None else str(args.fault),
        fault_seed=args.fault_seed,
        car_fault=None if args.car_fault is None else str(args.car_fault),
        car_fault_seed=args.fault_seed + 1, secoc=key is not None)
