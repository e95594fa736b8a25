"""What the ``hil`` subcommands share that is about the command line itself
(the generic ``type=`` validators are in :mod:`hil.common.cliargs`)."""
from __future__ import annotations

import argparse
from pathlib import Path

from hil.common.cliargs import DefaultsOnceFormatter


class HelpFormatter(DefaultsOnceFormatter):
    """Each option's default shown once in --help
    (:class:`hil.common.cliargs.DefaultsOnceFormatter`)."""


def scenario(text: str) -> str:
    """``--scenario``: a built-in name or a CSV trajectory that reads (parsed
    here once, so a bad file is refused before anything starts). Returned
    unchanged. Imports the pure reference module only when called."""
    from controller_app.law.reference import get_scenario

    try:
        get_scenario(text)
    except UnicodeDecodeError as exc:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a text CSV file (byte {exc.start} is not UTF-8)") from None
    except (ValueError, OSError) as exc:  # ScenarioError is a ValueError
        raise argparse.ArgumentTypeError(str(exc).splitlines()[0] if str(exc) else
                                         f"cannot read scenario {text!r}") from None
    return text


scenario.__name__ = "scenario"


def add_node_config(parser: argparse.ArgumentParser) -> None:
    """``--node-config FILE``: a node process's whole configuration, as the
    process engine of ``hil run`` writes it (hil.runner.nodeconfig); the
    other options are then not read."""
    parser.add_argument("--node-config", type=Path, default=None, metavar="FILE",
                        help="run the node from this configuration file (written by hil run "
                             "into its run folder); the other options are ignored")


def bus_options(args: argparse.Namespace) -> dict:
    """The bus options of ``args`` as given (``--interface``, ``--channel``,
    ``--bitrate``, ... and python-can's ``--bus-kwargs``), for
    :func:`hil.common.bus.resolve_bus_config` in the node's process."""
    keys = ("interface", "channel", "bitrate", "fd", "data_bitrate", "timing", "can_filters",
            "bus_kwargs")
    return {key: getattr(args, key) for key in keys if getattr(args, key, None) is not None}


def node_secoc_key(args: argparse.Namespace, bus: dict) -> object:
    """A node command's SecOC key from ``--secoc-key-file``/``$HIL_SECOC_KEY``/
    ``--no-secoc`` (None: E2E only), judged on its (link) bus ``bus`` (as given,
    resolved here: ``--no-secoc`` only on a test bus); ValueError in one line."""
    from hil.common.bus import is_test_bus, resolve_bus_config
    from hil.runner.cli import secoc_key_from_args

    resolved = resolve_bus_config(bus)
    return secoc_key_from_args(args, test_bus=is_test_bus(resolved.get("interface"),
                                                          resolved.get("channel")))
