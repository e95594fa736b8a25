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
    from hil.cli.procutil import HelpFormatter, scenario
    from hil.common import cliargs
    from hil.common.bus import add_bus_arguments
    from hil.runner.cli import add_fault_arguments

    parser = subparsers.add_parser(
        "plant", help="real-time plant emulator node (model (5) at 1 kHz on the bus)",
        description=__doc__, formatter_class=HelpFormatter)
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
    cliargs.add_rt_priority(parser)
    parser.add_argument("--ready-file", type=Path, default=None, help=argparse.SUPPRESS)
    add_fault_arguments(parser)
    from hil.runner.cli import add_secoc_arguments

    add_secoc_arguments(parser)
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    from hil.common.bus import BusConfigError, create_bus
    from hil.common.clock import MonotonicClock
    from hil.common.codec import Codec
    from hil.common.process import StopFlag, set_realtime_priority, touch_ready
    from hil.common.runfolder import CsvAppliedRecord, write_json
    from plant_emulator.loop import PlantConfig, PlantNode, run_realtime
    from plant_emulator.params import plant_parameters
    from hil.common.bus import is_test_bus, resolve_bus_config
    from hil.runner.cli import parse_overrides, secoc_key_from_args, with_faults
    from hil.runner.setup import check_duration, get_scenario

    stop = StopFlag()
    try:
        check_duration(args.duration)
        scenario = get_scenario(args.scenario)
        vehicle, actuator = plant_parameters(parse_overrides(args.plant_param))
        bus_config = resolve_bus_config(args)
        secoc_key = secoc_key_from_args(args, test_bus=is_test_bus(bus_config.get("interface"),
                                                                  bus_config.get("channel")))
        clock = MonotonicClock(time_scale=args.time_scale, spin_s=args.spin_us * 1e-6)
        bus = with_faults(create_bus(args), args, clock)
    except (BusConfigError, ValueError, OSError) as exc:
        print(f"hil plant: {exc}", file=sys.stderr)
        return 2
    applied = CsvAppliedRecord(args.applied) if args.applied else None
    try:
        codec = Codec()
        node = PlantNode(bus, codec, scenario.initial_state, params=vehicle,
                         config=PlantConfig.from_codec(
                             codec, heartbeat_period_s=args.heartbeat_period, actuator=actuator,
                             secoc_key=secoc_key),
                         start_s=0.0, on_applied=applied)
        logger.info("plant loop scheduling: %s", set_realtime_priority(args.rt_priority))
        touch_ready(args.ready_file)
        logger.info("plant running on %s (scenario %s, time scale %s)", bus.channel_info,
                    scenario.name, args.time_scale)
        timing = run_realtime(node, clock, stop, duration_s=args.duration)
    finally:
        bus.shutdown()
        if applied is not None:
            applied.close()
    summary = {**node.summary(), "timing": timing}
    if args.summary:
        write_json(args.summary, summary)
    sup = node.supervisor
    print(f"plant: {node.step_index} steps, sent {summary['frames_sent']}, rejected "
          f"{summary['rejected_total']}, overruns {timing['overruns']}, period p99 "
          f"{timing['period_ms']['p99']:.3f} ms, supervision {sup.state} ({sup.fault})",
          file=sys.stderr)
    return 0
