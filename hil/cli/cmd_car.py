"""``hil car``: a car emulator as its own process: the car's motion
(opendbc's single-track model with the car's parameters) behind emulated
EPS/ACC units that speak the car's CAN (its frames at its rates, counters,
checksums; command checks, cadence, limits, faults reported as the real
units do). For the gateway's tests and demos (docs/vehicle.md).

    hil car --car TESLA_MODEL_3 --car-interface socketcan --car-channel vcan1 \\
            --adas-channel vcan2 --scenario round-smooth --truth runs/x/truth.csv
"""
from __future__ import annotations

import argparse
import csv
import logging
import sys
from pathlib import Path

logger = logging.getLogger(__name__)


def add_parser(subparsers) -> argparse.ArgumentParser:
    from controller_app.law.reference import scenario_choices
    from hil.cli.procutil import HelpFormatter, scenario
    from hil.common import cliargs
    from hil.common.bus import add_named_bus_arguments
    from hil.vehicle.cars import PROFILES

    parser = subparsers.add_parser(
        "car", help="car emulator: the car's motion behind its own CAN (opendbc)",
        description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--car", required=True, choices=sorted(PROFILES),
                        help="opendbc platform of the car")
    add_named_bus_arguments(parser, "car", "the car's bus (opendbc bus 0; bus 2 on "
                            "--adas-channel)", extra_channels=("adas",))
    parser.add_argument("--scenario", default="round", type=scenario,
                        help=f"{scenario_choices()}: its initial state is the car's")
    parser.add_argument("--time-scale", type=cliargs.number(0.01, 1.0), default=1.0,
                        help="simulated seconds per wall second (the same for every process)")
    parser.add_argument("--duration", type=cliargs.duration(), default=None,
                        help="stop after this much time [s]; by default at Ctrl-C")
    parser.add_argument("--summary", type=cliargs.writable_file, default=None,
                        help="write the summary JSON here")
    parser.add_argument("--truth", type=cliargs.writable_file, default=None,
                        help="stream the ground truth every 10 ms (its own clock, with the CLOCK_MONOTONIC "
                        "instant of each step) to this CSV")
    cliargs.add_rt_priority(parser)
    parser.add_argument("--ready-file", type=Path, default=None, help=argparse.SUPPRESS)
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    from hil.common.bus import BusConfigError, car_bus_configs, is_test_bus, open_bus
    from hil.common.clock import MonotonicClock
    from hil.common.process import StopFlag, set_realtime_priority, touch_ready
    from hil.common.runfolder import TRUTH_COLUMNS, write_json
    from hil.runner.setup import get_scenario
    from hil.vehicle.car_emulator import CarEmulator, CarEmulatorNode, EmulatorConfig
    from hil.vehicle.cars import get_profile
    from hil.vehicle.gateway import run_realtime

    stop = StopFlag()
    buses = []
    try:
        profile = get_profile(args.car)
        configs = car_bus_configs(args, args.car, profile.car_bus, profile.adas_bus)
        for config in configs.values():  # an emulator belongs on a test bus only
            if not is_test_bus(config["interface"], config["channel"]):
                raise BusConfigError(f"the car emulator runs on test buses only (virtual or "
                                     f"vcan*), not {config['interface']}:{config['channel']}")
        scenario = get_scenario(args.scenario)
        clock = MonotonicClock(time_scale=args.time_scale)
        car_buses = {}
        for number, config in configs.items():
            car_buses[number] = open_bus(config)
            buses.append(car_buses[number])
    except (BusConfigError, KeyError, ValueError, OSError) as exc:
        print(f"hil car: {exc}", file=sys.stderr)
        for bus in buses:
            bus.shutdown()
        return 2
    truth_file = open(args.truth, "w", newline="") if args.truth else None
    writer = csv.writer(truth_file) if truth_file else None
    if writer:  # the run folder's truth columns, and the step's CLOCK_MONOTONIC instant
        writer.writerow((*TRUTH_COLUMNS, "monotonic_s"))
    try:
        emulator = CarEmulator(args.car, scenario.initial_state, config=EmulatorConfig())
        node = CarEmulatorNode(emulator, car_buses)

        def step(now_s: float) -> None:
            node.step(now_s)
            if writer and emulator.truth is not None:
                writer.writerow((*emulator.truth[:9], int(emulator.car.eps_active),
                                 clock.wall_deadline(now_s)))

        logger.info("car emulator loop scheduling: %s", set_realtime_priority(args.rt_priority))
        touch_ready(args.ready_file)
        timing = run_realtime(step, clock, 0.01, stop, duration_s=args.duration)
    finally:
        for bus in buses:
            bus.shutdown()
        if truth_file:
            truth_file.close()
    summary = {"node": "car", "car": args.car, **node.status(), "timing": timing}
    if args.summary:
        write_json(args.summary, summary)
    print(f"car: {args.car}, {timing['cycles']} cycles", file=sys.stderr)
    return 0
