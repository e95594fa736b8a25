"""``hil record``: record the bus with python-can's logger until Ctrl-C.

    hil record --interface socketcan --channel vcan0 --out runs/x/bus.log

The format follows the suffix (``.log`` candump -l, ``.blf``, ``.asc``,
``.mf4``, ``.csv``...) or ``--log-format`` (``--out`` then defaults to
``bus.<format>``); ``can.LogReader`` reads it back. MF4 (ASAM MDF 4) needs
the asammdf package. Listens only, never sends.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from hil.common import cliargs

LOG_FORMATS = ("log", "blf", "asc", "mf4")


def log_path(out: Path | None, log_format: str | None) -> Path:
    """The file to write: ``--out`` (checked against ``--log-format``) or ``bus.<format>``."""
    if out is None:
        return Path(f"bus.{log_format or 'log'}")
    if log_format is not None and out.suffix.lower() != f".{log_format}":
        raise ValueError(f"--out {out} does not end in .{log_format} (--log-format "
                         f"{log_format}); name the file {out.with_suffix('.' + log_format)}")
    return out


def add_parser(subparsers) -> argparse.ArgumentParser:
    from hil.cli.procutil import HelpFormatter
    from hil.common.bus import add_bus_arguments

    parser = subparsers.add_parser(
        "record", help="record the bus to a log file (candump .log, .blf, ...)",
        description=__doc__, formatter_class=HelpFormatter)
    add_bus_arguments(parser)
    parser.add_argument("--out", type=cliargs.writable_file, default=None,
                        help="log file; by default bus.log, or bus.<format> with --log-format")
    parser.add_argument("--log-format", choices=LOG_FORMATS, default=None,
                        help="log format; by default from the suffix of --out")
    parser.add_argument("--duration", type=cliargs.duration(), default=None,
                        help="stop after this many seconds, at most 1e6; by default at Ctrl-C")
    parser.add_argument("--summary", type=cliargs.writable_file, default=None,
                        help="write counts JSON here")
    parser.add_argument("--ready-file", type=Path, default=None, help=argparse.SUPPRESS)
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    from hil.common.process import StopFlag, touch_ready
    from hil.common.bus import BusConfigError, create_bus
    from hil.common.recorder import BusRecorder, LogFormatError

    try:
        out = log_path(args.out, args.log_format)
    except ValueError as exc:
        print(f"hil record: {exc}", file=sys.stderr)
        return 2
    stop = StopFlag()
    try:
        bus = create_bus(args)
    except BusConfigError as exc:
        print(f"hil record: {exc}", file=sys.stderr)
        return 2
    end = None if args.duration is None else time.monotonic() + args.duration
    try:
        try:
            recorder = BusRecorder(bus, out)
        except LogFormatError as exc:
            print(f"hil record: {exc}", file=sys.stderr)
            return 2
        except (OSError, ValueError) as exc:  # e.g. unwritable
            print(f"hil record: cannot write {out}: {exc}", file=sys.stderr)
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
    print(f"recorded {summary['frames']} frames to {out}", file=sys.stderr)
    return 0
