"""``hil gateway``: the vehicle gateway as its own process (docs/vehicle.md).

    hil gateway --car TESLA_MODEL_3 --link-interface socketcan --link-channel vcan0 \\
                --car-interface socketcan --car-channel vcan1 --adas-channel vcan2

Towards the controller (the link: the project's DBC) it is what the plant
emulator is: it checks every command and heartbeat frame, supervises the
controller and answers with the state frames at 100 Hz (the pose estimated
from the car's sensors). Towards the car (opendbc's car port for --car) it
sends, every 10 ms, the frames the car demands at its cadence, with its
counters, checksums and limits, and reads its CarState. The car is engaged
only while the controller is armed and the car allows it; heartbeat loss or
any fault disengages it. On a car bus that is not virtual/vcan*, --arm is
required, and so is a SecOC key (--secoc-key-file or $HIL_SECOC_KEY): without
an authenticated link anyone on the link bus could drive the car. Runs until Ctrl-C/SIGTERM (or --duration), then writes --summary.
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
    from hil.common.bus import add_named_bus_arguments
    from hil.vehicle.cars import PROFILES

    parser = subparsers.add_parser(
        "gateway", help="vehicle gateway: the controller's link on one bus, a car on another",
        description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--car", required=True, choices=sorted(PROFILES),
                        help="opendbc platform of the car")
    add_named_bus_arguments(parser, "link", "the link to the controller (the project's DBC)")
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
    cliargs.add_rt_priority(parser)
    parser.add_argument("--ready-file", type=Path, default=None, help=argparse.SUPPRESS)
    from hil.runner.cli import add_fault_arguments, add_secoc_arguments

    add_fault_arguments(parser, car=True)  # --fault on the link bus, --car-fault on bus 0
    add_secoc_arguments(parser)
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    from hil.common.bus import (BusConfigError, car_bus_configs, is_test_bus, named_bus_config,
                                open_bus)
    from hil.common.clock import MonotonicClock
    from hil.common.codec import Codec
    from hil.common.process import StopFlag, set_realtime_priority, touch_ready
    from hil.common.runfolder import CsvAppliedRecord, CsvCarCommandRecord, write_json
    from hil.link.safety import ArmingRefused
    from hil.runner.setup import get_scenario
    from hil.vehicle.cars import get_profile
    from hil.vehicle.gateway import GatewayConfig, GatewayNode, open_car_side, run_realtime

    stop = StopFlag()
    buses = []
    try:
        profile = get_profile(args.car)
        link_config = named_bus_config(args, "link")
        channels = car_bus_configs(args, args.car, profile.car_bus, profile.adas_bus)
        real_car = False
        for config in channels.values():
            if not is_test_bus(config["interface"], config["channel"]):
                real_car = True
            if not args.arm and not is_test_bus(config["interface"], config["channel"]):
                raise ArmingRefused(
                    f"refusing to send {args.car}'s command frames on {config['interface']}:"
                    f"{config['channel']}: not a test bus (virtual or vcan*); this could move "
                    "a real car. Pass --arm (and read docs/vehicle.md first).")
        from hil.runner.cli import secoc_key_from_args

        test_buses = not real_car and is_test_bus(link_config["interface"],
                                                  link_config["channel"])
        secoc_key = secoc_key_from_args(args, test_bus=test_buses)
        if secoc_key is None and not test_buses:
            raise ArmingRefused(
                "refusing to drive a car on a bus that is not a test bus without a SecOC key: "
                "anyone on the link bus could. Give --secoc-key-file FILE or $HIL_SECOC_KEY "
                "(the controller's key).")
        scenario = get_scenario(args.scenario)
        clock = MonotonicClock(time_scale=args.time_scale)
        from hil.runner.cli import with_faults

        link_bus = with_faults(open_bus(link_config), args, clock)
        buses.append(link_bus)
        car_buses = {}
        for number, config in channels.items():
            car_buses[number] = open_bus(config)
            if number == profile.car_bus and args.car_fault is not None:
                from hil.common.faultbus import FaultInjectingBus

                car_buses[number] = FaultInjectingBus(car_buses[number], args.car_fault, clock,
                                                      seed=args.fault_seed + 1)
            buses.append(car_buses[number])
    except ArmingRefused as exc:
        print(f"hil gateway: {exc}", file=sys.stderr)
        for bus in buses:
            bus.shutdown()
        return 3
    except (BusConfigError, KeyError, ValueError, OSError) as exc:
        print(f"hil gateway: {exc}", file=sys.stderr)
        for bus in buses:
            bus.shutdown()
        return 2
    applied = CsvAppliedRecord(args.applied) if args.applied else None
    car_commands = (CsvCarCommandRecord(args.car_commands, monotonic=True)
                    if args.car_commands else None)
    try:
        codec = Codec()
        side = open_car_side(args.car, car_buses, scenario.initial_state)
        node = GatewayNode(link_bus, codec, side,
                           GatewayConfig.from_codec(codec,
                                                    heartbeat_period_s=args.heartbeat_period,
                                                    secoc_key=secoc_key),
                           on_applied=applied)

        def step(now_s: float) -> None:
            node.step(now_s)
            if car_commands is not None:
                car_commands.write(now_s, side.command_sample(), clock.wall_deadline(now_s))

        logger.info("gateway loop scheduling: %s", set_realtime_priority(args.rt_priority))
        touch_ready(args.ready_file)
        timing = run_realtime(step, clock, node.config.link.state_period_s, stop,
                              duration_s=args.duration)
    finally:
        for bus in buses:
            bus.shutdown()
        for stream in (applied, car_commands):
            if stream is not None:
                stream.close()
    summary = {**node.summary(), "timing": timing}
    if args.summary:
        write_json(args.summary, summary)
    sup = node.supervisor
    print(f"gateway: {node.step_index} cycles, {node.state_samples} state samples, car "
          f"engagements {side.engagements}, supervision {sup.state} ({sup.fault})",
          file=sys.stderr)
    return 0
