"""One CLI grammar: every subcommand's parser walked and checked.

* a command that opens a bus has python-can's options for it, the same set
  everywhere: ``-i/--interface``, ``-c/--channel``, ``-b/--bitrate``, ``--fd``,
  ``--data-bitrate``, ``--bit-timing``, ``--bus-kwargs`` (and the
  environment/can.conf chain behind them); a second bus carries a prefix
  (``--car-*``, ``--adas-channel``); nothing else looks like a bus option;
* an option name means one thing: across commands the same spelling has the
  same action, arguments, choices and destination (``--mode`` is Zenoh's,
  ``-l/--listen`` Zenoh's endpoints, ``--timing`` is no longer python-can's bit
  timing next to ``hil timing``);
* ``-v``/``--debug`` on every subcommand;
* the examples in every ``--help`` render on their own lines and parse with
  their command's parser, in the current spelling (no deprecation line);
* the old spellings are hidden and say once that they are deprecated.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import re
import shlex

import pytest

from hil.cli.app import build_parser

#: the subcommands that open a CAN bus (hil export, sim, sweep, monitor, ... do not)
BUS_COMMANDS = {"run", "plant", "controller", "gateway", "car", "record", "busload", "bridge",
                "timing"}
BUS_OPTIONS = {("-i", "--interface"), ("-c", "--channel"), ("-b", "--bitrate"), ("--fd",),
               ("--data-bitrate",), ("--bit-timing",), ("--bus-kwargs",)}
#: the prefixes of a second bus (the car's, behind the link)
SECOND_BUS = ("--car-", "--adas-")
#: options whose name speaks of a bus without being one, and why
NOT_A_BUS = {
    "--busload-bitrate": "hil bridge: the bitrate its load windows assume (a virtual bus has none)",
    "--log-channel": "hil busload: the channel a log recorded, to analyse one bus of several",
}
#: the same spelling with more choices somewhere, and why
WIDER_CHOICES = {"--controller": "hil sim also takes 'all' (the laws side by side)"}
BUSLIKE = re.compile(r"interface|channel|bitrate|timing")


@pytest.fixture(scope="module")
def commands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def _visible(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    return [a for a in parser._actions if a.option_strings and a.help != argparse.SUPPRESS]


def test_every_bus_is_spelled_the_same(commands) -> None:
    assert BUS_COMMANDS <= set(commands)
    for name, parser in commands.items():
        options = {tuple(a.option_strings) for a in _visible(parser)}
        buslike = {o for a in _visible(parser) for o in a.option_strings if BUSLIKE.search(o)}
        if name in BUS_COMMANDS:
            assert BUS_OPTIONS <= options, (name, BUS_OPTIONS - options)
        own = {o for group in BUS_OPTIONS for o in group}
        rest = {o for o in buslike - own if o not in NOT_A_BUS}
        if name in BUS_COMMANDS:
            assert all(o.startswith(SECOND_BUS) for o in rest), (name, rest)
        else:  # no bus: no bus options, but a report's bitrate is -b/--bitrate
            assert rest == set() and buslike - own - set(NOT_A_BUS) <= set(), (name, buslike)
        for long, short in (("--interface", "-i"), ("--channel", "-c"), ("--bitrate", "-b")):
            for action in _visible(parser):
                if long in action.option_strings:
                    assert short in action.option_strings, (name, action.option_strings)


def test_an_option_name_means_one_thing(commands) -> None:
    meaning: dict[str, tuple] = {}
    where: dict[str, str] = {}
    for name, parser in commands.items():
        for action in _visible(parser):
            signature = (type(action).__name__, action.nargs, action.dest)
            choices = set(action.choices) if action.choices else None
            for option in action.option_strings:
                if option in ("-h", "--help"):
                    continue
                if option not in meaning:
                    meaning[option], where[option] = (signature, choices), name
                    continue
                other_signature, other_choices = meaning[option]
                assert signature == other_signature, (option, name, where[option])
                if choices != other_choices:
                    assert option in WIDER_CHOICES, (option, name, where[option])
                    assert choices <= other_choices or other_choices <= choices
    # the names python-can and zenoh give their own options are theirs alone
    assert "--timing" not in meaning  # python-can's bit timing: --bit-timing
    assert meaning["--mode"][1] == {"client", "peer", "router"}  # a Zenoh session's mode
    assert meaning["-l"][0][2] == "zenoh_listen" and meaning["-l"] == meaning["--listen"]


def test_verbose_and_debug_everywhere(commands) -> None:
    for name, parser in commands.items():
        options = {o for a in parser._actions for o in a.option_strings}
        assert {"-v", "--verbose", "--debug"} <= options, name


def _examples(parser: argparse.ArgumentParser) -> list[str]:
    """The example command lines of a --help (indented ``hil ...`` lines, a
    trailing backslash joining the next line), comments removed."""
    lines = parser.format_help().splitlines()
    examples, k = [], 0
    while k < len(lines):
        line = lines[k]
        if re.match(r"^ {2,}hil \w", line):
            text = line.strip()
            while text.endswith("\\") and k + 1 < len(lines):
                k += 1
                text = text[:-1] + " " + lines[k].strip()
            examples.append(text.split(" #")[0].strip())
        k += 1
    return examples


def test_help_examples_render_and_parse(commands) -> None:
    parser = build_parser()
    checked = 0
    for name, command in commands.items():
        help_text = command.format_help()
        for line in help_text.splitlines():  # a lost line break joins two lines of options
            assert not re.search(r"\S {4,}--?\w", line.split(" #")[0]) or \
                not line.lstrip().startswith("hil "), (name, line)
        for example in _examples(command):
            words = shlex.split(example)
            if words[1] != name:
                continue  # another command named in this one's help
            err = io.StringIO()
            try:
                with contextlib.redirect_stderr(err):
                    parser.parse_args(words[1:])
            except SystemExit as exc:  # only an input file that is not here may fail
                assert "does not exist" in err.getvalue(), (example, exc.code, err.getvalue())
            else:
                assert err.getvalue() == "", (example, err.getvalue())  # no old spelling
            checked += 1
    assert checked >= 30


@pytest.mark.parametrize("argv, old, new", [
    (["gateway", "--car", "TESLA_MODEL_3", "--link-channel", "vcan0"], "--link-channel",
     "--channel"),
    (["gateway", "--car", "TESLA_MODEL_3", "--link-interface", "socketcan"], "--link-interface",
     "--interface"),
    (["car", "--car", "TESLA_MODEL_3", "--car-channel", "vcan1"], "--car-channel", "--channel"),
    (["busload", "--listen", "vcan0"], "--listen", "--live --channel"),
    (["busload", "--live", "--seconds", "3"], "--seconds", "--duration"),
    (["busload", "x.log", "--mode", "worst"], "--mode", "--frame-length"),
    (["busload", "x.log", "--interface-name", "can0"], "--interface-name", "--log-channel"),
    (["plant", "--timing", "f_clock=8000000", "brp=1", "tseg1=5", "tseg2=2", "sjw=1",
      "nof_samples=1"],
     "--timing", "--bit-timing"),
])
def test_old_spellings_are_hidden_and_say_once_they_are_deprecated(commands, argv, old,
                                                                    new) -> None:
    parser = build_parser(only=argv[0])
    command = commands[argv[0]]
    assert old not in command.format_usage()  # hidden (the description may name it)
    assert all(old not in a.option_strings for a in _visible(command))
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        args = parser.parse_args(argv)
    assert err.getvalue() == f"hil {argv[0]}: {old} is deprecated, use {new.split()[-1]}\n"
    new_args = parser.parse_args([part for w in argv for part in (new.split() if w == old
                                                                  else [w])])
    assert vars(args) == vars(new_args)  # the same meaning
