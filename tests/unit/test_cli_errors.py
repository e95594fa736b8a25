"""The one error contract of ``hil``: an error is one line on stderr and its
class's exit status; any other exception one line too, and ``--debug`` gives
the traceback instead; ``-v`` works before and after the subcommand."""
from __future__ import annotations

import logging

import pytest

import hil.cli.app as cli
from hil.common.errors import EXIT_FAILED, EXIT_REFUSED, EXIT_USAGE

FAKE = '''
import logging
from hil.common.errors import RefusedError, UsageError


def add_parser(subparsers):
    parser = subparsers.add_parser("fake", help="raises what it is told")
    parser.add_argument("what")
    parser.set_defaults(func=run)
    return parser


def run(args):
    logging.getLogger("fake").info("level %d", logging.getLogger().getEffectiveLevel())
    if args.what == "refused":
        raise RefusedError("commands on can0 need --arm\\n(second line)")
    if args.what == "usage":
        raise UsageError("--rate must be > 0")
    if args.what == "bug":
        raise KeyError("surprise")
    if args.what == "interrupt":
        raise KeyboardInterrupt
    if args.what == "interrupt-in-class":  # as Python reports a Ctrl-C inside __set_name__
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as exc:
            raise RuntimeError("Error calling __set_name__ on 'Field' instance") from exc
    return 0
'''


@pytest.fixture
def fake(tmp_path, monkeypatch):
    (tmp_path / "fake_cmd.py").write_text(FAKE)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(cli.SUBCOMMANDS, "fake", "fake_cmd")


@pytest.mark.parametrize("what, status, line", [
    ("refused", EXIT_REFUSED, "hil fake: commands on can0 need --arm (second line)"),
    ("usage", EXIT_USAGE, "hil fake: --rate must be > 0"),
    ("bug", EXIT_FAILED,
     "hil fake: internal error: KeyError: 'surprise' (run with --debug for the traceback)"),
    ("interrupt", 130, "hil fake: interrupted"),
    ("interrupt-in-class", 130, "hil fake: interrupted"),
])
def test_an_error_is_one_line_and_its_exit_status(fake, capsys, what, status, line):
    assert cli.main(["fake", what]) == status
    assert capsys.readouterr().err.splitlines() == [line]


@pytest.mark.parametrize("argv", [["--debug", "fake", "bug"], ["fake", "bug", "--debug"]])
def test_debug_gives_the_traceback(fake, argv):
    with pytest.raises(KeyError, match="surprise"):
        cli.main(argv)


@pytest.mark.parametrize("argv, level", [
    (["fake", "ok"], logging.WARNING),
    (["-v", "fake", "ok"], logging.INFO),
    (["fake", "ok", "-v"], logging.INFO),
    (["fake", "-vv", "ok"], logging.DEBUG),
    (["-v", "fake", "ok", "-v"], logging.DEBUG),
])
def test_verbose_before_or_after_the_subcommand(fake, monkeypatch, argv, level):
    seen = {}
    monkeypatch.setattr(logging, "basicConfig", lambda **kw: seen.update(kw))
    assert cli.main(argv) == 0
    assert seen["level"] == level


def test_a_caught_ctrl_c_exits_with_130_not_by_sigint(tmp_path):
    """CPython 3.11 remembers a KeyboardInterrupt that left code run through
    the C API (PyRun_*) even when Python code caught it further out, and a
    ``python -m`` program then ends by sending itself SIGINT (status -2: hil
    sweep interrupted while its local cluster started, one run in ten); once
    handled, the CLI clears that memory (hil.common.process.forget_caught_interrupt)."""
    import ctypes
    import os
    import subprocess
    import sys

    try:
        ctypes.c_int.in_dll(ctypes.pythonapi, "_Py_UnhandledKeyboardInterrupt")
    except ValueError:
        pytest.skip("this interpreter has no such flag")
    (tmp_path / "interrupted_probe.py").write_text(
        "import ctypes, sys\n"
        "from hil.common.process import forget_caught_interrupt\n"
        "run = ctypes.pythonapi.PyRun_String\n"
        "run.restype = ctypes.py_object\n"
        "run.argtypes = [ctypes.c_char_p, ctypes.c_int, ctypes.py_object, ctypes.py_object]\n"
        "try:\n    run(b'raise KeyboardInterrupt', 257, {}, {})\n"
        "except KeyboardInterrupt:\n"
        "    if sys.argv[1] == 'forget':\n        forget_caught_interrupt()\n"
        "sys.exit(130)\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), os.getcwd()])}

    def status(how: str) -> int:
        return subprocess.run([sys.executable, "-m", "interrupted_probe", how], env=env,
                              timeout=60).returncode

    assert status("keep") == -2  # the interpreter's defect, shown
    assert status("forget") == 130
