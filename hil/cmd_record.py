"""``hil record``: record the bus with python-can's logger until Ctrl-C.

    hil record --interface socketcan --channel vcan0 --out runs/x/bus.log

The format follows the suffix (``.log`` candump -l, ``.blf``, ``.asc``,
``.csv``...); ``can.LogReader`` reads it back. Listens only, never sends.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from hil_common import cliargs


def add_parser(subparsers) -> argparse.ArgumentParser:
    from hil.procutil import HelpFormatter
    from hil_common.bus import add_bus_arguments

    parser = subparsers.add_parser(
        "record", help="record the bus to a log file (candump .log, .blf, ...)",
        description=__doc__, formatter_class=HelpFormatter)
    add_bus_arguments(parser)
    parser.add_argument("--out", type=cliargs.writable_file, default=Path("bus.log"),
                        help="log file")
    parser.add_argument("--duration", type=cliargs.duration(), default=None,
                        help="stop after this many seconds, at most 1e6 (default: until "
                        "Ctrl-C)")
    parser.add_argument("--summary", type=cliargs.writable_file, default=None,
                        help="write counts JSON here")
    parser.add_argument("--ready-file", type=Path, default=None, help=argparse.SUPPRESS)
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    from hil_common.process import StopFlag, touch_ready
    from hil_common.bus import BusConfigError, create_bus
    from hil_common.recorder import BusRecorder

    stop = StopFlag()
    try:
        bus = create_bus(args)
    except BusConfigError as exc:
        print(f"hil record: {exc}", file=sys.stderr)
        return 2
    end = None if args.duration is None else time.monotonic() + args.duration
    try:
        try:
            recorder = BusRecorder(bus, args.out)
        except (OSError, ValueError) as exc:  # e.g. unwritable, or a suffix no writer has
            print(f"hil record: cannot write {args.out}: {exc}", file=sys.stderr)
            return 1
        recorder.start_notifier()
        touch_ready(args.ready_file)
        while not stop() and (end is None or time.monotonic() < end):
            time.sleep(0.05)
        recorder.stop()
    finally:
        bus.shutdown()
    summary = recorder.summary()
    if args.summary:
        try:
            args.summary.write_text(json.dumps(summary, indent=2) + "\n")
        except OSError as exc:
            print(f"hil record: cannot write {args.summary}: {exc.strerror or exc}",
                  file=sys.stderr)
            return 1
    print(f"recorded {summary['frames']} frames to {args.out}", file=sys.stderr)
    return 0
