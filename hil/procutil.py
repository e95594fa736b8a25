"""What the ``hil`` subcommands share that is about the command line itself."""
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
