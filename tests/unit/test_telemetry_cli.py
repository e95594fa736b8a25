"""hil bridge / monitor / router: bad input is a clear error (exit 2) before
any Zenoh session is opened (from argparse's type= checks or the command)."""
from __future__ import annotations

import pytest

from hil.cli import main


@pytest.mark.parametrize("argv, message", [
    (["bridge", "-i", "socketcan", "--duration", "1"], "needs --channel"),
    (["bridge", "-i", "udp_multicast", "-c", "239.0.0.1", "--duration", "1"], "refused"),
    (["bridge", "--replay", "/nonexistent/bus.log"], "does not exist"),
    (["bridge", "--vehicle", "a/b"], "not a plain zenoh key"),
    (["bridge", "--listen", "tcp/0.0.0.0:7447"], "every network interface"),
    (["bridge", "--config", "/nonexistent.json5"], "does not exist"),
    (["router", "--listen", "tcp/[::]:7447"], "every network interface"),
    (["router", "--config", "/nonexistent.json5"], "does not exist"),
    (["router", "--mode", "client"], "must be router"),
    (["monitor", "--prefix", "hil/*", "--once"], "not a plain zenoh key"),
])
def test_bad_input_exits_2_with_a_clear_message(argv, message, capsys) -> None:
    try:
        status = main(argv)
    except SystemExit as exc:  # refused while parsing
        status = exc.code
    assert status == 2
    captured = capsys.readouterr()
    assert message in captured.out + captured.err


@pytest.mark.parametrize("command", ["bridge", "monitor", "router"])
def test_help_shows_defaults(command, capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main([command, "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "--connect" in out and "--listen" in out and "--config" in out
    assert "(default:" in out
