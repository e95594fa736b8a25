"""The single ``hil`` command.

Each subcommand lives in its own small module that exposes
``add_parser(subparsers) -> argparse.ArgumentParser`` and sets
``func=callable(args) -> int`` on the parser it adds.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import sys

# subcommand name -> module that adds it (in --help order)
SUBCOMMANDS: dict[str, str] = {
    "sim": "hil.cmd_sim",
    "run": "hil.cmd_run",
    "plant": "hil.cmd_plant",
    "controller": "hil.cmd_controller",
    "record": "hil.cmd_record",
    "busload": "hil.cmd_busload",
    "bridge": "hil.cmd_bridge",
    "monitor": "hil.cmd_monitor",
    "router": "hil.cmd_router",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hil",
        description="HIL stack over CAN for the event-triggered adaptive neural "
        "tracking controller (ET-ACC): offline simulation, plant emulator, "
        "controller, bus-load reports and Zenoh telemetry.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="more logging (-v info, -vv debug)")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, module_name in SUBCOMMANDS.items():
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name == module_name:  # subcommand not built (yet)
                continue
            raise
        module.add_parser(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
