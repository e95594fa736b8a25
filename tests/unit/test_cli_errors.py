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
