"""``hil router``: run a Zenoh router (zenoh-python, router mode)."""
from __future__ import annotations

import argparse
import sys

from hil.common import cliargs
from hil.telemetry.config import ZenohConfigError, add_zenoh_arguments, options_from_args


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    from hil.cli.procutil import HelpFormatter
    parser = subparsers.add_parser(
        "router", help="run a Zenoh router that benches and monitors connect to",
        description="A zenoh-python session in router mode. Listens on tcp/127.0.0.1:7447 "
        "unless --listen/--config say otherwise; multicast scouting is always off; "
        "wildcard listen addresses are refused. See deploy/zenoh/router.json5 "
        "(and the TLS / user-password / access-control variants).",
        formatter_class=HelpFormatter)
    add_zenoh_arguments(parser, default_mode="router")
    parser.add_argument("--duration", type=cliargs.duration(), default=None, metavar="S",
                        help="stop after S seconds, at most 1e6 (default: until Ctrl-C / "
                        "SIGTERM)")
    parser.set_defaults(func=main)
    return parser


def main(args: argparse.Namespace) -> int:
    from hil.telemetry import router

    options = options_from_args(args)
    if options.mode not in (None, "router"):
        print("hil router: --mode must be router", file=sys.stderr, flush=True)
        return 2
    try:
        return router.run(options, duration_s=args.duration)
    except (ZenohConfigError, ValueError) as exc:
        print(f"hil router: {exc}", file=sys.stderr)
        return 2
