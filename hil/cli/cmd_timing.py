"""``hil timing``: does this machine qualify as a HIL bench?

    hil timing                                   # 30 s, threads on the virtual bus
    hil timing --duration 600 --rt-priority 50   # 10 minutes under SCHED_FIFO (root)
    hil timing -i socketcan -c vcan0             # the node processes on vcan0
    hil timing --netns -i udp_multicast          # the node processes, no kernel CAN needed

Runs the plant and the controller (round scenario, ET-ACC) for --duration
seconds at 1x on the chosen bus (python-can's virtual bus: the threads
engine; SocketCAN vcan*, or udp_multicast inside a private network namespace
(--netns): the node processes), after a short run on the
simulated clock, and prints against the targets: the state-frame send-time
error against the nominal 10 ms grid (p99 < 0.3 ms), the longest stall (no
state frame later than 10 ms), the command application time error (0 on the
simulated clock, at most one sub-step on the real one) and the controller's
latency (p99 < 1 ms), with the stalls' causes. Writes DIR/timing.json,
DIR/timing.png (the distributions) and the two run folders. Exit status 0:
the machine qualifies; 1: it does not; 2: bad options.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_parser(subparsers) -> argparse.ArgumentParser:
    from hil.cli.procutil import HelpFormatter
    from hil.common import cliargs
    from hil.common.bus import add_bus_arguments
    from hil.runner.cli import add_loop_arguments

    parser = subparsers.add_parser(
        "timing", help="timing check of this machine: send-time error, stalls, latency "
                       "against the bench targets",
        description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--duration", type=cliargs.duration(), default=30.0,
                        help="length of the 1x run [s], at most 1e6")
    parser.add_argument("--out", type=cliargs.writable_dir, default=Path("runs/timing"),
                        help="folder for timing.json, timing.png and the run folders")
    parser.add_argument("--state-timeout", type=cliargs.positive(1.0, "s"), default=1.0,
                        help="controller state timeout during the check [s], at most 1: long, "
                             "so that a stall is measured rather than ending the run")
    parser.add_argument("--simulated-duration", type=cliargs.duration(), default=5.0,
                        help="scenario time of the simulated-clock run [s], at most 1e6")
    parser.add_argument("--netns", action="store_true",
                        help="run in a private network namespace of its own (only lo; root, "
                             "or a user namespace): with --interface udp_multicast the node "
                             "processes on a host without the kernel's CAN")
    add_loop_arguments(parser, controller_cpus=True)
    add_bus_arguments(parser)
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    from hil.common.bus import BusConfigError, resolve_bus_config
    from hil.common.process import StopFlag
    from hil.runner.cli import tuning_from_args
    from hil.runner.options import OptionRefused
    from hil.runner.timing import (
        TimingOptions,
        check_options,
        evaluate,
        format_report,
        main_progress,
        measure,
        plot,
        qualifies,
        write_report,
    )

    if args.netns:
        from hil.common.netns import NetnsError, enter_private_network

        try:
            enter_private_network()
        except NetnsError as exc:
            print(f"hil timing: --netns: {exc}", file=sys.stderr)
            return 2
    stop = StopFlag()
    try:
        bus_config = resolve_bus_config(args, default_interface="virtual")
        options = TimingOptions(run_dir=args.out, duration_s=args.duration,
                                bus_config=bus_config, rt_priority=args.rt_priority,
                                tuning=tuning_from_args(args),
                                controller_cpus=args.controller_cpus,
                                state_timeout_s=args.state_timeout,
                                simulated_duration_s=args.simulated_duration,
                                progress=main_progress("hil timing"), should_stop=stop)
        check_options(options)
        print(f"hil timing: {args.simulated_duration:g} s on the simulated clock, then "
              f"{args.duration:g} s at 1x ...", file=sys.stderr, flush=True)
        report = measure(options)
    except (BusConfigError, OptionRefused, ValueError) as exc:
        print(f"hil timing: {exc}", file=sys.stderr)
        return 2
    except (RuntimeError, OSError) as exc:
        print(f"hil timing: the run failed: {exc}", file=sys.stderr)
        return 1
    rows = evaluate(report)
    write_report(report, rows, args.out / "timing.json")
    figure = plot(report, args.out / "timing.png")
    print(format_report(report, rows))
    print(f"wrote {args.out / 'timing.json'}, {figure}")
    return 0 if qualifies(rows) else 1
