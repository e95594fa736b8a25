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
    from controller_app.law.reference import scenario_choices
    from controller_app.law import CONTROLLER_NAMES
    from hil.cli.procutil import HelpFormatter, scenario
    from hil.common import cliargs
    from hil.common.bus import add_bus_arguments
    from hil.runner.cli import add_fault_arguments, add_limit_arguments
    from hil.telemetry.runpart import add_run_arguments

    parser = subparsers.add_parser(
        "controller", help="CAN controller node (the control law on the bus)",
        description=__doc__, formatter_class=HelpFormatter)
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
    cliargs.add_rt_priority(parser)
    parser.add_argument("--ready-file", type=Path, default=None, help=argparse.SUPPRESS)
    add_limit_arguments(parser)
    add_fault_arguments(parser)
    from hil.runner.cli import add_secoc_arguments

    add_secoc_arguments(parser)
    add_run_arguments(parser)  # --zenoh (off by default) and the session options
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    from controller_app.loop import ControllerNode, run_realtime
    from hil.common.bus import BusConfigError, create_bus, is_test_bus, resolve_bus_config
    from hil.common.clock import MonotonicClock
    from hil.common.process import StopFlag, set_realtime_priority, touch_ready
    from hil.common.runfolder import CONTROLLER_SUMMARY, CsvControllerRecord, write_json
    from hil.link.safety import ArmingRefused, check_arming
    from hil.runner.cli import (limits_from_args, parse_overrides, secoc_key_from_args,
                                with_faults)
    from hil.runner.options import RunOptions
    from hil.runner.setup import prepare, write_law_outputs
    from hil.telemetry.runpart import sink_from_args

    stop = StopFlag()
    try:
        config_dict = resolve_bus_config(args)
        test_bus = is_test_bus(config_dict.get("interface"), config_dict.get("channel"))
        secoc_key = secoc_key_from_args(args, test_bus=test_bus)
        if secoc_key is not None and args.heartbeat_bcm:
            raise ValueError("--heartbeat-bcm repeats 16 fixed frames: they cannot carry fresh "
                             "SecOC MACs (use the loop's heartbeat, or --no-secoc on a test bus)")
        check_arming(config_dict.get("interface"), config_dict.get("channel"), args.arm,
                     authenticated=secoc_key is not None)
        limits = limits_from_args(args, is_test_bus(config_dict.get("interface"),
                                                    config_dict.get("channel")))
        setup = prepare(RunOptions(
            scenario=args.scenario, controller=args.controller, trigger_mode=args.trigger_mode,
            duration_s=args.duration, controller_overrides=parse_overrides(args.param),
            limits=limits, heartbeat_period_s=args.heartbeat_period,
            state_timeout_s=args.state_timeout, secoc_key=secoc_key))
        clock = MonotonicClock(time_scale=args.time_scale)
        bus = with_faults(create_bus(args), args, clock)
    except ArmingRefused as exc:
        print(f"hil controller: {exc}", file=sys.stderr)
        return 3
    except (BusConfigError, ValueError, OSError) as exc:
        print(f"hil controller: {exc}", file=sys.stderr)
        return 2
    sink = node = None
    record = CsvControllerRecord(args.out)
    try:
        sink = sink_from_args(args)
        law = setup.make_law()
        write_law_outputs(law, args.out)  # the re-timed reference of a governed law
        node = ControllerNode(bus, setup.codec, law, setup.scenario.reference,
                              trigger_mode=setup.trigger_mode, config=setup.controller_config,
                              arm=args.arm, sink=sink, record=record,
                              initial_psi_rad=setup.scenario.initial_state[2],
                              bus_interface=config_dict.get("interface"),
                              bus_channel=config_dict.get("channel"),
                              wall_timestamps=True, heartbeat_bcm=args.heartbeat_bcm,
                              time_scale=args.time_scale)
        logger.info("controller loop scheduling: %s", set_realtime_priority(args.rt_priority))
        touch_ready(args.ready_file)
        duration = setup.duration_s
        timing = run_realtime(node, clock, stop, progress=lambda t: print(
            f"controller: t = {t:5.1f} / {duration:.0f} s", file=sys.stderr))
    finally:
        if node is not None:
            node.close()
        record.close()
        bus.shutdown()
        if sink is not None:
            sink.close()
    # the clock's origin on CLOCK_MONOTONIC: maps sample times onto other processes'
    summary = {**node.summary(), "timing": timing,
               "clock_origin_monotonic_s": clock.wall_deadline(0.0)}
    write_json(args.out / CONTROLLER_SUMMARY, summary)
    print(f"controller: {summary['samples']} samples, triggers {summary['triggers']}, "
          f"fault {summary['fault']}, latency p99 {summary['latency_ms']['p99']:.3f} ms",
          file=sys.stderr)
    return 0 if node.fault_reason is None else 1
