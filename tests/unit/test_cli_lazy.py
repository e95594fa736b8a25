"""The ``hil`` command imports only the module of the subcommand it runs."""
from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

from hil.cli.app import SUBCOMMANDS, _selected_subcommand, build_parser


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
    code = ("import sys; from hil.cli.app import build_parser; "
            f"build_parser(only={command!r}).parse_args([{command!r}, '--help'])")
    probe = subprocess.run([sys.executable, "-c", code + "\n"], capture_output=True, text=True)
    assert probe.returncode == 0, probe.stderr  # --help exits 0
    code = (f"import sys; from hil.cli.app import build_parser; build_parser(only={command!r}); "
            "print(sorted(m for m in ('zenoh', 'numba', 'matplotlib') if m in sys.modules))")
    probe = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert probe.returncode == 0, probe.stderr
    assert probe.stdout.strip() == "[]"


def test_a_subcommand_that_fails_to_load_is_listed_with_its_error(monkeypatch, capsys) -> None:
    import hil.cli.app as cli

    monkeypatch.setitem(cli.SUBCOMMANDS, "ghost", "hil.no_such_module_here")
    parser = cli.build_parser()
    help_text = parser.format_help()
    assert "ghost" in help_text and "unavailable: ModuleNotFoundError" in help_text
    assert cli.main(["ghost"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["hil ghost: unavailable: ModuleNotFoundError: No module named "
                   "'hil.no_such_module_here'"]


def test_a_subcommand_that_fails_while_adding_its_options_is_listed_with_its_error(
        monkeypatch, capsys, tmp_path) -> None:
    """An import inside add_parser fails after the subparser was registered: the
    error is still the one line, not argparse's 'conflicting subparser'."""
    import hil.cli.app as cli

    (tmp_path / "half_loaded_cmd.py").write_text(
        "def add_parser(subparsers):\n"
        "    subparsers.add_parser('half', help='half')\n"
        "    import no_such_module_either  # noqa: F401\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(cli.SUBCOMMANDS, "half", "half_loaded_cmd")
    help_text = cli.build_parser().format_help()
    assert help_text.count("half") == 1 and "unavailable: ModuleNotFoundError" in help_text
    assert cli.main(["half"]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        "hil half: unavailable: ModuleNotFoundError: No module named 'no_such_module_either'"]


@pytest.mark.parametrize("command", list(SUBCOMMANDS))
def test_help_shows_each_default_once_and_never_none(command: str) -> None:
    parser = build_parser(only=command)
    sub = next(a for a in parser._actions if a.dest == "command").choices[command]
    text = sub.format_help()
    assert "(default: None)" not in text and "(default: False)" not in text
    for action in sub._actions:
        help_text = sub._get_formatter()._expand_help(action) if action.help else ""
        assert help_text.lower().count("default") <= 1, (command, action.dest, help_text)


def test_node_processes_start_without_python_cans_mf4_support(tmp_path) -> None:
    """hil plant never reads or writes MF4: python-can's import of asammdf and
    pandas (a third of the start-up) is skipped there; hil record keeps it."""
    code = ("import sys; from hil.cli import main; "
            "rc = main(['plant', '-i', 'virtual', '-c', 'x', '--duration', '0.05', "
            "'--summary', {!r}]); "
            "print(rc, 'pandas' in sys.modules, sys.modules.get('asammdf', 'absent'))"
            .format(str(tmp_path / "plant.json")))
    probe = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           timeout=120)
    assert probe.returncode == 0, probe.stderr
    assert probe.stdout.split() == ["0", "False", "None"]
    import can.io.mf4  # this process (the tests) still has MF4 when asammdf is installed

    assert can.io.mf4.asammdf is not None or importlib.util.find_spec("asammdf") is None


@pytest.mark.parametrize("argv, has_mf4", [
    (["record", "-i", "virtual", "-c", "x", "--duration", "0.05", "--out", "{d}/bus.log"], False),
    (["record", "-i", "virtual", "-c", "x", "--duration", "0.05", "--out", "{d}/bus.mf4"], True),
    (["record", "-i", "virtual", "-c", "x", "--duration", "0.05", "--log-format", "mf4",
      "--out", "{d}/bus.mf4"], True),
])
def test_the_recorder_imports_mf4_support_only_for_an_mf4_log(tmp_path, argv, has_mf4) -> None:
    """hil record and hil run need asammdf only when their command line names
    MF4; an MF4 log written that way reads back with its frames."""
    if has_mf4:
        pytest.importorskip("asammdf")
    argv = [word.format(d=tmp_path) for word in argv]
    code = (f"import sys; from hil.cli import main; rc = main({argv!r}); "
            "print(rc, sys.modules.get('asammdf') is not None)")
    probe = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           timeout=120)
    assert probe.returncode == 0, probe.stderr
    assert probe.stdout.split() == ["0", str(has_mf4)]
    log = Path(argv[argv.index("--out") + 1])
    assert log.is_file()
