"""What the ``hil`` subcommands share that is about the command line itself
(the generic ``type=`` validators are in :mod:`hil.common.cliargs`)."""
from __future__ import annotations

import argparse


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Each option's default shown once in --help: appended as "(default: X)"
    unless the help text already speaks of its default, and never for options
    whose default means "not given" (None, False, an empty list). The
    description is kept as written (its example commands stay on their own
    lines)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if "%(default)" in text or "default" in text.lower() or default is argparse.SUPPRESS \
                or default is None or default is False or default == [] \
                or action.option_strings == [] or isinstance(action, argparse._HelpAction):
            return text
        return f"{text} (default: %(default)s)"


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
    except (ValueError, OSError) as exc:  # ReferenceError is a ValueError
        raise argparse.ArgumentTypeError(str(exc).splitlines()[0] if str(exc) else
                                         f"cannot read scenario {text!r}") from None
    return text


scenario.__name__ = "scenario"
