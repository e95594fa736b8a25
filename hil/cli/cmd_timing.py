"""``hil timing``: does this machine qualify as a HIL bench?

    hil timing                                   # 30 s, threads on the virtual bus
    hil timing --duration 600 --rt-priority 50   # 10 minutes under SCHED_FIFO (root)
    hil timing -i socketcan -c vcan0             # the node processes on vcan0

Runs the plant and the controller (round scenario, ET-ACC) for --duration
seconds at 1x on the chosen bus (python-can's virtual bus: the threads
engine; SocketCAN vcan*: the node processes), after a short run on the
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

    parser = subparsers.add_parser(
        "timing", help="timing check of this machine: send-time error, stalls, latency "
                       "against the bench targets",
        description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--duration", type=cliargs.duration(), default=30.0,
                        help="length of the 1x run [s], at most 1e6")
    parser.add_argument("--out", type=cliargs.writable_dir, default=Path("runs/timing"),
                        help="folder for timing.json, timing.png and the run folders")
    parser.add_argument("--rt-priority", type=cliargs.integer(0, 99), default=0,
                        help="plant and controller loops under SCHED_FIFO at this priority "
                             "(1-99, needs root/CAP_SYS_NICE; 0 = default scheduler)")
    parser.add_argument("--state-timeout", type=cliargs.positive(1.0, "s"), default=1.0,
                        help="controller state timeout during the check [s], at most 1: long, "
                             "so that a stall is measured rather than ending the run")
    parser.add_argument("--simulated-duration", type=cliargs.duration(), default=5.0,
                        help="scenario time of the simulated-clock run [s], at most 1e6")
    tuning = parser.add_argument_group("plant loop remedies (threads engine)")
    tuning.add_argument("--gc", choices=("auto", "slack"), default="slack",
                        help="auto: Python's automatic collections; slack: the same "
                             "collections, run by the loop before each deadline")
    tuning.add_argument("--no-freeze", action="store_true",
                        help="do not gc.freeze() the objects that exist at the start")
    tuning.add_argument("--mlock", action="store_true",
                        help="mlockall(MCL_CURRENT | MCL_FUTURE) (root or CAP_IPC_LOCK)")
    tuning.add_argument("--cpus", type=_cpu_list, default=None,
                        help="CPU affinity of the plant thread, e.g. 1 or 0,1 (CPUs this "
                             "process may run on)")
    tuning.add_argument("--controller-cpus", type=_cpu_list, default=None,
                        help="CPU affinity of the controller thread")
    tuning.add_argument("--prepare-ms", default=1.0,
                        type=cliargs.number(0.0, 10.0, exclusive_maximum=True, unit="ms"),
                        help="integrate this long before each send instant [ms], less than "
                             "one 10 ms period (0: at it)")
    add_bus_arguments(parser)
    parser.set_defaults(func=run)
    return parser


def _cpu_list(text: str) -> tuple[int, ...]:
    import os

    try:
        cpus = tuple(int(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"CPU list like 1 or 0,1 expected, got {text!r}")
    if not cpus or any(cpu < 0 for cpu in cpus):
        raise argparse.ArgumentTypeError(f"CPU numbers must be >= 0, got {text!r}")
    # an affinity outside this mask is refused by sched_setaffinity only once the
    # 1x run has started, and then merely noted in the report
    allowed = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    if allowed is not None and not set(cpus) <= allowed:
        outside = ",".join(str(cpu) for cpu in sorted(set(cpus) - allowed))
        raise argparse.ArgumentTypeError(
            f"CPU {outside} is not one this process may run on "
            f"({','.join(str(cpu) for cpu in sorted(allowed))}), got {text!r}")
    return cpus


def run(args: argparse.Namespace) -> int:
    from hil.common.bus import BusConfigError, resolve_bus_config
    from hil.common.process import StopFlag
    from hil.common.rttuning import LoopTuning
    from hil.runner.options import OptionRefused
    from hil.runner.timing import (TimingOptions, check_options, evaluate, format_report,
                               main_progress, measure, plot, qualifies, write_report)

    stop = StopFlag()
    try:
        bus_config = resolve_bus_config(args, default_interface="virtual")
        tuning = LoopTuning(gc=args.gc, freeze=not args.no_freeze, mlock=args.mlock,
                            cpus=args.cpus, prepare_s=args.prepare_ms * 1e-3)
        options = TimingOptions(run_dir=args.out, duration_s=args.duration,
                                bus_config=bus_config, rt_priority=args.rt_priority,
                                tuning=tuning, controller_cpus=args.controller_cpus,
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
