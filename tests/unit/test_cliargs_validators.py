"""hil/common/cliargs.py: the validators for probabilities, seeds, TCP ports
and worker counts, and the open upper end of a range."""
from __future__ import annotations

import argparse
import os

import pytest

from hil.common import cliargs


def refused(parse, text: str) -> str:
    with pytest.raises(argparse.ArgumentTypeError) as exc:
        parse(text)
    return str(exc.value)


def test_an_open_upper_end() -> None:
    parse = cliargs.number(0.0, 10.0, exclusive_maximum=True, unit="ms")
    assert parse("0") == 0.0 and parse("9.999") == 9.999
    assert refused(parse, "10") == "must be in [0, 10) ms, got 10"
    assert refused(parse, "-0.5") == "must be in [0, 10) ms, got -0.5"
    assert refused(cliargs.number(maximum=1.0, exclusive_maximum=True), "1") == \
        "must be < 1, got 1"
    assert refused(cliargs.number(0.0, 1.0, exclusive_minimum=True, exclusive_maximum=True),
                   "0") == "must be in (0, 1), got 0"


def test_probability() -> None:
    parse = cliargs.probability()
    assert parse("0") == 0.0 and parse("0.2") == 0.2 and parse("0.999999") == 0.999999
    assert refused(parse, "1") == "must be in [0, 1), got 1"  # every frame lost: no link
    assert refused(parse, "1.0") == "must be in [0, 1), got 1.0"
    assert refused(parse, "-0.01") == "must be in [0, 1), got -0.01"
    for text in ("nan", "inf", "1e400"):
        assert refused(parse, text) == f"must be a finite number, got {text!r}"
    assert refused(parse, "5%") == "must be a number, got '5%'"


def test_seed() -> None:
    assert cliargs.seed("0") == 0 and cliargs.seed(str(cliargs.MAX_SEED)) == 2**31 - 1
    assert refused(cliargs.seed, "-1") == "must be in [0, 2147483647], got -1"
    assert refused(cliargs.seed, "2147483648") == "must be in [0, 2147483647], got 2147483648"
    assert refused(cliargs.seed, "1.5") == "must be an integer, got '1.5'"
    assert refused(cliargs.seed, "1e3") == "must be an integer, got '1e3'"


def test_ports() -> None:
    connect = cliargs.port()
    listen = cliargs.port(allow_any=True)
    assert connect("1") == 1 and connect("65535") == 65535
    assert refused(connect, "0") == "must be in [1, 65535], got 0"
    assert listen("0") == 0 and listen("8765") == 8765  # 0: any free port
    assert refused(listen, "65536") == "must be in [0, 65535], got 65536"
    assert refused(listen, "-1") == "must be in [0, 65535], got -1"
    assert refused(listen, "http") == "must be an integer, got 'http'"


def test_workers_are_bounded_by_the_usable_cpus() -> None:
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    assert cliargs.usable_cpus() == cpus
    most = cliargs.max_workers()
    assert most == cliargs.WORKERS_PER_CPU * cpus
    parse = cliargs.workers()
    assert parse("1") == 1 and parse(str(most)) == most
    assert refused(parse, "0") == f"must be in [1, {most}], got 0"
    assert refused(parse, str(most + 1)) == f"must be in [1, {most}], got {most + 1}"
    assert refused(parse, "2.5") == "must be an integer, got '2.5'"


def test_every_number_validator_is_marked_numeric() -> None:
    """What the CLI test finds numeric options by."""
    for parse in (cliargs.duration(), cliargs.positive(), cliargs.integer(0, 9), cliargs.seed,
                  cliargs.bitrate, cliargs.probability(), cliargs.port(), cliargs.workers()):
        assert parse.numeric is True
    assert not getattr(cliargs.writable_dir, "numeric", False)
    assert not getattr(cliargs.override, "numeric", False)
