"""The README's commands, statically (the fast tier; ``scripts/readme_check.py``
runs them, in CI): every fenced command is either run by the check or tagged
with a reason it cannot be, and every ``hil`` command in it parses with
today's CLI, in the current spelling (no deprecation line)."""
from __future__ import annotations

import contextlib
import importlib.util
import io
import re
import shlex
import sys
from pathlib import Path

from hil.cli.app import build_parser

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("readme_check", ROOT / "scripts" / "readme_check.py")
readme_check = importlib.util.module_from_spec(_spec)
sys.modules["readme_check"] = readme_check  # its dataclasses look their module up
_spec.loader.exec_module(readme_check)


def _hil_invocations(text: str) -> list[list[str]]:
    """The ``hil ...`` commands of one shell line (``a && b`` has two)."""
    found = []
    for part in re.split(r"&&|;|\|", text):
        words = shlex.split(part)
        while words and "=" in words[0] and not words[0].startswith("-"):  # VAR=value
            words = words[1:]
        if words and Path(words[0]).name == "hil":
            found.append(words[1:])
    return found


def test_every_readme_command_is_run_or_says_why_not() -> None:
    commands = readme_check.read_commands(ROOT / "README.md")
    assert len(commands) >= 40
    known = set(readme_check.SKIP_TAGS)
    for command in commands:
        for tag in command.tags:
            assert tag in known or re.fullmatch(r"exit \d+.*", tag), (command.line, tag)
    ran = [c for c in commands if c.skip_reason is None]
    assert len(ran) >= 25
    # the main job is the first command, and it is run
    assert commands[0].skip_reason is None and "--compare-periodic" in commands[0].text
    # the live sequence is started together, its servers with a duration
    together = [c for c in commands if c.together is not None]
    assert {c.text.split()[1] for c in together} >= {"router", "run", "monitor", "foxglove"}
    assert all("--duration" in c.argv_text() for c in together)


def test_every_hil_command_in_the_readme_parses_in_the_current_spelling() -> None:
    parser = build_parser()
    checked = 0
    for command in readme_check.read_commands(ROOT / "README.md"):
        for argv in _hil_invocations(command.text):
            err = io.StringIO()
            try:
                with contextlib.redirect_stderr(err):
                    parser.parse_args(argv)
            except SystemExit:  # only an input an earlier command (or the user) makes
                assert re.search(r"does not exist|cannot read .*No such file", err.getvalue()), \
                    (command.line, command.text, err.getvalue())
            else:
                assert err.getvalue() == "", (command.line, command.text, err.getvalue())
            checked += 1
    assert checked >= 25


def test_the_comment_split_and_the_tags() -> None:
    assert readme_check.split_comment('hil run --out "a #b"  # c [long]') == (
        'hil run --out "a #b"', "c [long]")
    readme = ROOT / "build" / "readme-test.md"
    readme.parent.mkdir(exist_ok=True)
    readme.write_text("text\n\n<!-- readme-check: together -->\n```sh\nhil router  # t1\n"
                      "hil run --zenoh \\\n    --out runs/x  # [exit 1] why\n```\n\n```sh\n"
                      "# a comment\nsudo x  # [hardware]\n```\n")
    first, second, third = readme_check.read_commands(readme)
    assert (first.line, first.argv_text(), first.together) == (
        5, f"hil router --duration {readme_check.SERVER_S:g}", 1)
    assert (second.text, second.expected_status, second.together) == (
        "hil run --zenoh --out runs/x", 1, 1)
    assert third.skip_reason.startswith("[hardware]") and third.together is None
