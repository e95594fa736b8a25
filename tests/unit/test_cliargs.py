"""hil/common/cliargs.py: the type= validators and the one-line parser."""
from __future__ import annotations

import argparse
import os

import pytest

from hil.common import cliargs


def refused(parse, text: str) -> str:
    with pytest.raises(argparse.ArgumentTypeError) as exc:
        parse(text)
    return str(exc.value)


def test_duration_bounds_and_non_finite_values() -> None:
    parse = cliargs.duration()
    assert parse("0.001") == 0.001 and parse("1e6") == 1e6 and parse(" 5 ") == 5.0
    assert refused(parse, "0") == "must be in (0, 1000000] s, got 0"
    assert refused(parse, "-1") == "must be in (0, 1000000] s, got -1"
    assert refused(parse, "1000000.5") == "must be in (0, 1000000] s, got 1000000.5"
    for text in ("nan", "inf", "-inf", "1e400", "NaN"):
        assert refused(parse, text) == f"must be a finite number [s], got {text!r}"
    assert refused(parse, "ten") == "must be a number [s], got 'ten'"
    assert cliargs.duration(cliargs.MAX_SIM_DURATION_S)("3600") == 3600.0


def test_integers_and_bitrates() -> None:
    assert cliargs.bitrate("500000") == 500000
    assert refused(cliargs.bitrate, "0") == "must be in [1, 1000000] bit/s, got 0"
    assert refused(cliargs.bitrate, "5e5") == "must be an integer [bit/s], got '5e5'"
    assert refused(cliargs.bitrate, "1000001").startswith("must be in [1, 1000000]")
    assert cliargs.data_bitrate("8000000") == 8_000_000
    assert refused(cliargs.integer(0, 99), "100") == "must be in [0, 99], got 100"
    assert refused(cliargs.integer(1), "0") == "must be >= 1, got 0"
    assert refused(cliargs.finite(maximum=3.0), "4") == "must be <= 3, got 4"


def test_non_negative_and_positive() -> None:
    assert cliargs.non_negative(10.0)("0") == 0.0
    assert refused(cliargs.non_negative(10.0), "-0.1") == "must be in [0, 10], got -0.1"
    assert refused(cliargs.positive(unit="m/s"), "0") == "must be > 0 m/s, got 0"


def test_overrides() -> None:
    assert cliargs.override("k_r=5") == "k_r=5"
    assert cliargs.override("flag=true") == "flag=true"
    assert cliargs.override("name=round") == "name=round"  # not a number: the command decides
    assert refused(cliargs.override, "k_r=nan") == "k_r must be a finite number, got 'nan'"
    assert refused(cliargs.override, "k_r=1e400") == "k_r must be a finite number, got '1e400'"
    for bad in ("k_r", "=1", "1x=2", "a b=1"):
        assert refused(cliargs.override, bad).startswith("must be NAME=VALUE")


def test_writable_paths(tmp_path) -> None:
    regular = tmp_path / "file.txt"
    regular.write_text("x")
    assert cliargs.writable_file(str(regular)) == regular
    assert cliargs.writable_file(str(tmp_path / "new" / "deeper" / "x.json")).name == "x.json"
    assert cliargs.writable_dir(str(tmp_path / "a" / "b")).name == "b"
    assert not (tmp_path / "a").exists()  # nothing is created by the check
    assert "is not a directory" in refused(cliargs.writable_dir, str(regular / "sub"))
    assert "is not a directory" in refused(cliargs.writable_file, str(regular / "x.json"))
    assert "is a directory" in refused(cliargs.writable_file, str(tmp_path))
    assert "exists and is not a directory" in refused(cliargs.writable_dir, str(regular))
    assert "no file can be created in '/proc'" in refused(cliargs.writable_dir, "/proc/hil")
    assert list(tmp_path.glob(".hil-write-test-*")) == []  # the probe file is removed


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_folder_is_refused(tmp_path) -> None:
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        assert "Permission denied" in refused(cliargs.writable_file, str(locked / "x.json"))
    finally:
        locked.chmod(0o700)


def test_readable_file(tmp_path) -> None:
    assert "does not exist" in refused(cliargs.readable_file, str(tmp_path / "no.log"))
    assert "is not a regular file" in refused(cliargs.readable_file, str(tmp_path))


def test_one_line_error_parser(capsys) -> None:
    parser = cliargs.OneLineErrorParser(prog="hil x")
    parser.add_argument("--duration", type=cliargs.duration())
    with pytest.raises(SystemExit) as exc:
        parser.parse_args(["--duration", "-1"])
    assert exc.value.code == 2
    assert capsys.readouterr().err == ("hil x: error: argument --duration: must be in "
                                       "(0, 1000000] s, got -1 (see hil x --help)\n")


def test_set_type_replaces_a_foreign_option_type() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--bitrate", type=int)
    cliargs.set_type(parser, "bitrate", cliargs.bitrate)
    with pytest.raises(SystemExit):
        parser.parse_args(["--bitrate", "-5"])
    with pytest.raises(KeyError):
        cliargs.set_type(parser, "nothing", cliargs.bitrate)
