"""``hil monitor``: live terminal view of benches through Zenoh."""
from __future__ import annotations

import argparse
import sys

from hil.common import cliargs
from hil.telemetry.config import ZenohConfigError, add_zenoh_arguments, options_from_args
from hil.telemetry.keys import DEFAULT_PREFIX, check_chunks


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    from hil.cli.procutil import HelpFormatter
    parser = subparsers.add_parser(
        "monitor", help="live terminal monitor of one or all benches (Zenoh)",
        description="Subscribes to <prefix>/<vehicle>/** and shows tracking errors, last "
        "T and δ with their age, trigger counts and rate, bus load, heartbeat and fault "
        "state. Starts before or after the bench and survives either going away. Every "
        "sample is checked against the telemetry schema (numbers finite and bounded); "
        "invalid ones are counted per reason, shown next to their bench and skipped. "
        "Example from another machine: hil monitor --connect tcp/HOST:7447",
        formatter_class=HelpFormatter)
    add_zenoh_arguments(parser, default_mode="client")
    parser.add_argument("--prefix", default=DEFAULT_PREFIX, help="key prefix")
    parser.add_argument("--vehicle", default=None,
                        help="bench / vehicle id to show (default: every vehicle)")
    parser.add_argument("--refresh", type=cliargs.number(0.01, 3600.0, unit="s"), default=0.5,
                        metavar="S", help="redraw period, 0.01 to 3600")
    parser.add_argument("--duration", type=cliargs.duration(), default=None, metavar="S",
                        help="exit after S seconds, at most 1e6 (default: until Ctrl-C); "
                        "exit 1 if zenoh was never reached")
    parser.add_argument("--once", action="store_true",
                        help="print one snapshot from a get of the latest values and exit "
                        "(exit 1 if no bench answered)")
    parser.add_argument("--plain", action="store_true",
                        help="no ANSI screen clearing (append snapshots; for logs)")
    # every sample is validated now; the option stays accepted for old scripts
    parser.add_argument("--validate", action="store_true", help=argparse.SUPPRESS)
    parser.set_defaults(func=main)
    return parser


def main(args: argparse.Namespace) -> int:
    from hil.telemetry import monitor

    try:
        check_chunks(args.prefix, "prefix", allow_slash=True)
        if args.vehicle is not None:
            check_chunks(args.vehicle, "vehicle id", allow_slash=False)
        return monitor.run(options_from_args(args), args.prefix, args.vehicle,
                           refresh_s=args.refresh, duration_s=args.duration, once=args.once,
                           plain=args.plain or not sys.stdout.isatty())
    except (ZenohConfigError, ValueError) as exc:
        print(f"hil monitor: {exc}", file=sys.stderr)
        return 2
