"""``hil record``: record the bus with python-can's logger until Ctrl-C.

    hil record --interface socketcan --channel vcan0 --out runs/x/bus.log

The format follows the suffix (``.log`` candump -l, ``.blf``, ``.asc``,
``.mf4``, ``.csv``...) or ``--log-format`` (``--out`` then defaults to
``bus.<format>``); ``can.LogReader`` reads it back. MF4 (ASAM MDF 4) needs
the asammdf package. Listens only, never sends.
"""
from __future__ import annotations

import argparse
import sys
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
    from hil.cli.procutil import HelpFormatter, add_node_config
    from hil.common.bus import add_bus_arguments

    parser = subparsers.add_parser(
        "record", help="record the bus to a log file (candump .log, .blf, ...)",
        description=__doc__, formatter_class=HelpFormatter)
    add_node_config(parser)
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
    from hil.cli.procutil import bus_options
    from hil.runner.nodeconfig import NodeConfig
    from hil.runner.nodeprocess import run_config_file, run_node

    if args.node_config is not None:
        return run_config_file(args.node_config, "recorder")
    try:
        out = log_path(args.out, args.log_format)
    except ValueError as exc:
        print(f"hil record: {exc}", file=sys.stderr)
        return 2
    return run_node(NodeConfig(
        node="recorder", bus=bus_options(args), duration_s=args.duration,
        files={"log": out, "summary": args.summary, "ready": args.ready_file}))
