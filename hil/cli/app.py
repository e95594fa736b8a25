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
from typing import Any

from hil import __version__
from hil.common.cliargs import OneLineErrorParser
from hil.common.errors import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_USAGE, HilError, interrupted

logger = logging.getLogger(__name__)

# subcommand name -> module that adds it (in --help order)
SUBCOMMANDS: dict[str, str] = {
    "sim": "hil.cli.cmd_sim",
    "sweep": "hil.cli.cmd_sweep",
    "run": "hil.cli.cmd_run",
    "plant": "hil.cli.cmd_plant",
    "controller": "hil.cli.cmd_controller",
    "gateway": "hil.cli.cmd_gateway",
    "car": "hil.cli.cmd_car",
    "record": "hil.cli.cmd_record",
    "busload": "hil.cli.cmd_busload",
    "bridge": "hil.cli.cmd_bridge",
    "monitor": "hil.cli.cmd_monitor",
    "router": "hil.cli.cmd_router",
    "export": "hil.cli.cmd_export",
    "foxglove": "hil.cli.cmd_foxglove",
    "timing": "hil.cli.cmd_timing",
    "study": "hil.cli.cmd_study",
}


def _selected_subcommand(argv: list[str] | None) -> str | None:
    """The subcommand named on the command line (the first word that is one),
    so that only its module is imported: each process (plant, controller,
    recorder) starts without the imports of the others (numba, zenoh,
    matplotlib), which matters in the slow test VM."""
    for word in sys.argv[1:] if argv is None else argv:
        if word in SUBCOMMANDS:
            return word
        if not word.startswith("-"):
            return None
    return None


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The parser with every subcommand, or with ``only`` that one."""
    # a usage error is one line (the subparsers inherit the class)
    parser = OneLineErrorParser(
        prog="hil",
        description="HIL stack over CAN for the event-triggered adaptive neural "
        "tracking controller (ET-ACC): offline simulation, plant emulator, "
        "controller, bus-load reports and Zenoh telemetry.",
    )
    _add_common_options(parser, default=0)
    parser.add_argument("--version", action="version",
                        version=f"hil {__version__} (hil-can-stack)")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, module_name in SUBCOMMANDS.items():
        if only is not None and name != only:
            continue
        try:
            module = importlib.import_module(module_name)
            module.add_parser(subparsers)
            # -v and --debug after the subcommand too (hil run -v)
            _add_common_options(subparsers.choices[name], default=argparse.SUPPRESS)
        except Exception as exc:  # noqa: BLE001 - listed with its error, as cantools does
            logger.debug("subcommand %s unavailable", name, exc_info=True)
            _forget_subparser(subparsers, name)  # one add_parser may have got that far
            broken = subparsers.add_parser(
                name, help=f"(unavailable: {type(exc).__name__}: {exc})",
                description=f"hil {name} cannot run here: it failed to load "
                            f"({type(exc).__name__}: {exc}). Run with -vv for the traceback.")
            broken.set_defaults(func=_unavailable(name, exc))
    return parser


def _add_common_options(parser: argparse.ArgumentParser, default: Any) -> None:
    """``-v``/``--debug`` on the top-level parser (``default=0``/False) and on
    each subcommand's (``SUPPRESS``: given there, it adds to what came before
    the subcommand; not given, it leaves it alone)."""
    parser.add_argument("-v", "--verbose", action="count", default=default,
                        dest="verbose" if default is not argparse.SUPPRESS else "verbose_after",
                        help="more logging (-v info, -vv debug)")
    parser.add_argument("--debug", action="store_true",
                        default=False if default is not argparse.SUPPRESS else default,
                        help="on an error, the traceback instead of one line")


def _forget_subparser(subparsers: Any, name: str) -> None:
    """Undo a partial ``add_parser(name)`` (argparse has no public way)."""
    subparsers.choices.pop(name, None)
    subparsers._choices_actions[:] = [action for action in subparsers._choices_actions
                                      if action.dest != name]


def _unavailable(name: str, error: Exception):
    def run(args: argparse.Namespace) -> int:
        print(f"hil {name}: unavailable: {type(error).__name__}: {error}", file=sys.stderr)
        return 2
    return run


# nodes (and the sweep, whose runs log no MF4) that never read or write MF4:
# python-can's ``import can`` imports asammdf (and pandas) for its MF4
# reader/writer when it is installed, a third of a node's start-up (a minute
# per process in the test VM); without it python-can just has no MF4 support
# in that process
_WITHOUT_MF4 = frozenset({"plant", "controller", "gateway", "car", "sweep"})
# commands that touch MF4 only when a word of their command line names it
# (``--log-format mf4``, ``--out bus.mf4``)
_MF4_WHEN_NAMED = frozenset({"record", "run"})


def _needs_mf4(selected: str | None, argv: list[str] | None) -> bool:
    if selected in _WITHOUT_MF4:
        return False
    if selected in _MF4_WHEN_NAMED:
        words = list(sys.argv[1:] if argv is None else argv)
        return any(word.lower() == "mf4" or word.lower().endswith((".mf4", "=mf4"))
                   for word in words + _node_config_words(words))
    return True


def _node_config_words(words: list[str]) -> list[str]:
    """The strings of a ``--node-config FILE`` (a recorder's log file name)."""
    import json

    if "--node-config" not in words or words.index("--node-config") + 1 >= len(words):
        return []
    try:
        files = json.loads(open(words[words.index("--node-config") + 1]).read()).get("files")
        return [str(value) for value in (files or {}).values()]
    except (OSError, ValueError, AttributeError):
        return []  # the subcommand says what is wrong with the file


def main(argv: list[str] | None = None) -> int:
    selected = _selected_subcommand(argv)
    if not _needs_mf4(selected, argv):
        # an import of it raises ImportError (None in sys.modules is the documented
        # import blocker; typeshed types the values as modules only)
        sys.modules.setdefault("asammdf", None)  # type: ignore[arg-type]
    parser = build_parser(only=selected)
    args = parser.parse_args(argv)
    verbose = args.verbose + getattr(args, "verbose_after", 0)
    level = logging.WARNING - 10 * min(verbose, 2)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_USAGE
    name = f"hil {args.command}"
    try:
        return int(args.func(args) or 0)
    except HilError as exc:
        if args.debug:
            raise
        print(f"{name}: {_one_line(exc)}", file=sys.stderr)
        return exc.exit_status
    except BaseException as exc:
        if args.debug or isinstance(exc, (SystemExit, GeneratorExit)):
            raise
        if interrupted(exc):
            from hil.common.process import forget_caught_interrupt

            forget_caught_interrupt()
            print(f"{name}: interrupted", file=sys.stderr)
            return EXIT_INTERRUPTED
        if not isinstance(exc, Exception):
            raise
        logger.debug("%s failed", name, exc_info=True)
        print(f"{name}: internal error: {type(exc).__name__}: {_one_line(exc)} "
              f"(run with --debug for the traceback)", file=sys.stderr)
        return EXIT_FAILED


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


if __name__ == "__main__":
    sys.exit(main())
