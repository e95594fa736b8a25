"""The ``hil`` command imports only the module of the subcommand it runs."""
from __future__ import annotations

import subprocess
import sys

import pytest

from hil.cli import SUBCOMMANDS, _selected_subcommand, build_parser


def test_selected_subcommand_is_the_first_command_word() -> None:
    assert _selected_subcommand(["-v", "record", "--duration", "1"]) == "record"
    assert _selected_subcommand(["--help"]) is None
    assert _selected_subcommand(["nonsense", "plant"]) is None
    assert _selected_subcommand([]) is None


def test_full_parser_lists_every_subcommand() -> None:
    parser = build_parser()
    choices = next(a for a in parser._actions if a.dest == "command").choices
    assert set(choices) == set(SUBCOMMANDS)


@pytest.mark.parametrize("command", ["record", "busload"])
def test_a_process_does_not_import_the_others_heavy_modules(command: str) -> None:
    code = ("import sys; from hil.cli import build_parser; "
            f"build_parser(only={command!r}).parse_args([{command!r}, '--help'])")
    probe = subprocess.run([sys.executable, "-c", code + "\n"], capture_output=True, text=True)
    assert probe.returncode == 0, probe.stderr  # --help exits 0
    code = ("import sys; from hil.cli import build_parser; build_parser(only=%r); "
            "print(sorted(m for m in ('zenoh', 'numba', 'matplotlib') if m in sys.modules))"
            % command)
    probe = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert probe.returncode == 0, probe.stderr
    assert probe.stdout.strip() == "[]"
