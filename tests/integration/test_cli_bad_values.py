"""Every bad value on the command line of every ``hil`` subcommand: one line on
stderr and a nonzero exit, never a traceback (issue 9, item 8).

Exit 2: refused while parsing (hil/common/cliargs.py ``type=``) or a bad
configuration; exit 1: the input (a log) or an output failed. The table is
checked against the parsers: every numeric option of every subcommand has at
least one case here, and none is left with a bare ``float``/``int`` type.
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import random
import subprocess
import sys
from pathlib import Path

import can
import pytest
from zenoh_testutil import free_port

from hil.cli.app import build_parser, main

pytestmark = pytest.mark.timeout(300)

N_FRAMES = 400


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, str]:
    d = tmp_path_factory.mktemp("bad")
    msgs = [can.Message(timestamp=1000.0 + 0.001 * k, arbitration_id=0x100 + k % 3,
                        is_extended_id=False, data=bytes([k % 256] * 8), channel="vcan0")
            for k in range(N_FRAMES)]
    out = {"d": str(d)}
    rng = random.Random(9)
    for kind in ("log", "asc", "blf"):
        good = d / f"good.{kind}"
        with can.Logger(str(good)) as writer:
            for msg in msgs:
                writer.on_message_received(msg)
        data = good.read_bytes()
        (d / f"trunc.{kind}").write_bytes(data[:len(data) * 2 // 3 + 7])
        (d / f"rand.{kind}").write_bytes(bytes(rng.getrandbits(8) for _ in range(4000)))
        out[kind] = str(good)
    writer = can.BLFWriter(str(d / "live.blf"))
    for k in range(20000):
        writer.on_message_received(msgs[k % N_FRAMES])
    writer.file.flush()
    (d / "killed.blf").write_bytes((d / "live.blf").read_bytes())  # before the header rewrite
    writer.stop()
    lines = (d / "good.log").read_bytes().splitlines(keepends=True)
    lines[50] = b"(1000.05) vcan0 1G3#00\n"
    (d / "damaged.log").write_bytes(b"".join(lines))
    (d / "afile").write_text("a regular file\n")  # paths under it cannot be created
    (d / "nan.csv").write_text("t,x,y\n0,0,0\n1,nan,0\n2,1,1\n")
    (d / "inf.csv").write_text("t,x,y\n0,0,0\n1,1e400,0\n")
    (d / "sweep.toml").write_text('scenarios = ["round"]\ncontrollers = ["et-acc"]\n')
    out["closed"] = f"tcp/127.0.0.1:{free_port()}"
    return out


def run_main(argv: list[str], capsys) -> tuple[int, list[str]]:
    try:
        status = main(argv)
    except SystemExit as exc:  # refused while parsing
        status = exc.code
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return int(status), [line for line in err.splitlines() if line.strip()]


D = "{d}"
# (argv, exit status, text in the one stderr line); {d} = the fixture's folder
CASES: list[tuple[list[str], int, str]] = [
    # ---- hil sim
    (["sim", "--duration", "0"], 2, "--duration: must be in (0, 3600] s, got 0"),
    (["sim", "--duration", "-5"], 2, "must be in (0, 3600] s"),
    (["sim", "--duration", "nan"], 2, "must be a finite number [s], got 'nan'"),
    (["sim", "--duration", "1e400"], 2, "finite"),  # float('1e400') is inf
    (["sim", "--duration", "3601"], 2, "(0, 3600]"),  # every sample is kept in memory
    (["sim", "--plant-dt", "0"], 2, "--plant-dt: must be in (0, 0.01] s"),
    (["sim", "--waypoint-speed", "-1"], 2, "--waypoint-speed: must be in (0, 100] m/s"),
    (["sim", "--param", "k_r=nan"], 2, "k_r must be a finite number"),
    (["sim", "--model-param", "m_kg=inf"], 2, "m_kg must be a finite number"),
    (["sim", "--param", "=3"], 2, "must be NAME=VALUE"),
    (["sim", "--scenario", f"{D}/rand.log"], 2, "is not a text CSV file (byte 1 is not UTF-8)"),
    (["sim", "--scenario", f"{D}/nan.csv"], 2, "nan.csv:3: NaN or infinite value"),
    (["sim", "--scenario", "spiral"], 2, "unknown scenario 'spiral'"),
    (["sim", "--out", f"{D}/afile/sub"], 2, "is not a directory"),
    (["sim", "--out", "/proc/hil-sim"], 2, "no file can be created in '/proc'"),
    (["sim", "--drop", "1"], 2, "--drop: must be in [0, 1), got 1"),  # a link that loses all
    (["sim", "--drop", "-0.1"], 2, "[0, 1)"),
    (["sim", "--drop", "nan"], 2, "--drop: must be a finite number, got 'nan'"),
    (["sim", "--drop", "5%"], 2, "--drop: must be a number, got '5%'"),
    (["sim", "--seed", "-1"], 2, "--seed: must be in [0, 2147483647], got -1"),
    (["sim", "--seed", "2147483648"], 2, "[0, 2147483647]"),
    (["sim", "--seed", "1.5"], 2, "--seed: must be an integer, got '1.5'"),
    (["sim", "--delay", "1e400"], 2, "--delay: must be a time in [0, 1] s, got '1e400'"),
    (["sim", "--delay", "2s"], 2, "--delay: must be a time in [0, 1] s"),
    (["sim", "--delay=-1ms"], 2, "--delay: not a duration: '-1ms'"),
    (["sim", "--jitter", "nan"], 2, "--jitter: not a duration: 'nan'"),
    (["sim", "--jitter", "1e9us"], 2, "--jitter: must be a time in [0, 1] s, got '1e9us'"),
    # ---- hil sweep (refused before the file is read or a cluster starts)
    (["sweep", f"{D}/sweep.toml", "--workers", "0"], 2, "--workers: must be in [1, "),
    (["sweep", f"{D}/sweep.toml", "--workers", "-2"], 2, "--workers: must be in [1, "),
    (["sweep", f"{D}/sweep.toml", "--workers", "100000"], 2, "--workers: must be in [1, "),
    (["sweep", f"{D}/sweep.toml", "--workers", "2.5"], 2, "--workers: must be an integer"),
    (["sweep", f"{D}/sweep.toml", "--connect-timeout", "0"], 2,
     "--connect-timeout: must be in (0, 3600] s, got 0"),
    (["sweep", f"{D}/sweep.toml", "--connect-timeout", "inf"], 2, "finite"),
    (["sweep", f"{D}/sweep.toml", "--perturbations", "0"], 2,
     "--perturbations: must be in [1, 1000], got 0"),
    (["sweep", f"{D}/sweep.toml", "--perturbations", "1000000000"], 2, "[1, 1000]"),
    (["sweep", f"{D}/sweep.toml", "--perturbations", "3.5"], 2, "must be an integer"),
    (["sweep", f"{D}/sweep.toml", "--batch", "0"], 2, "--batch: must be in [1, 1000]"),
    (["sweep", f"{D}/sweep.toml", "--batch", "1e9"], 2, "--batch: must be"),
    (["sweep", f"{D}/sweep.toml", "--batch", "2.5"], 2, "--batch: must be an integer"),
    (["sweep", f"{D}/sweep.toml", "--duration", "nan"], 2,
     "--duration: must be a finite number [s], got 'nan'"),
    (["sweep", f"{D}/sweep.toml", "--duration", "1e9"], 2, "(0, 3600] s"),  # samples in memory
    (["sweep", f"{D}/sweep.toml", "--duration", "-1"], 2, "(0, 3600] s"),
    (["sweep", f"{D}/sweep.toml", "--duration", "3", "--serial"], 2,
     "--duration must be > 5 s (the indices of (72) start at 5 s), got 3"),  # the spec's rule
    (["sweep", f"{D}/sweep.toml", "--out", f"{D}/afile/o"], 2, "is not a directory"),
    (["sweep", f"{D}/sweep.toml", "--out", "/proc/hil-sweep"], 2, "no file can be created"),
    # ---- hil run (the embedded run; nothing starts)
    (["run", "--duration", "0"], 2, "--duration: must be in (0, 1000000] s, got 0"),
    (["run", "--duration", "-1"], 2, "(0, 1000000] s"),
    (["run", "--duration", "nan"], 2, "finite"),
    (["run", "--duration", "inf"], 2, "finite"),
    (["run", "--duration", "1e9"], 2, "(0, 1000000] s, got 1e9"),  # absurdly long
    (["run", "--car-bus-hz", "-1"], 2, "--car-bus-hz: must be in [0, 1000] Hz, got -1"),
    (["run", "--car-bus-hz", "nan"], 2, "finite"),
    (["run", "--bitrate", "-5"], 2, "--bitrate: must be in [1, 1000000] bit/s, got -5"),
    (["run", "-b", "0"], 2, "must be in [1, 1000000] bit/s"),
    (["run", "--bitrate", "5e5"], 2, "must be an integer [bit/s], got '5e5'"),
    (["run", "--data-bitrate", "0"], 2, "--data-bitrate: must be in [1, 16000000]"),
    (["run", "--time-scale", "0"], 2, "--time-scale: must be in [0.01, 1]"),
    (["run", "--time-scale", "2"], 2, "[0.01, 1]"),
    (["run", "--heartbeat-period", "0"], 2, "--heartbeat-period: must be in (0, 1] s"),
    (["run", "--heartbeat-period", "nan"], 2, "finite"),
    (["run", "--heartbeat-period", "5"], 2, "(0, 1] s"),  # would blunt the loss detection
    (["run", "--state-timeout", "-1"], 2, "--state-timeout: must be in (0, 1] s"),
    (["run", "--rt-priority", "-3"], 2, "--rt-priority: must be in [0, 99]"),
    (["run", "--rt-priority", "100"], 2, "[0, 99]"),
    (["run", "--prepare-ms", "10"], 2, "--prepare-ms: must be in [0, 10) ms, got 10"),
    (["run", "--cpus", "one"], 2, "--cpus: CPU list like 1 or 0,1 expected"),
    (["run", "--spawn", "vfork"], 2, "invalid choice: 'vfork'"),
    (["run", "--spawn", "exec"], 2, "--spawn is not supported by the embedded run"),
    (["run", "--fault-seed", "-1"], 2, "--fault-seed: must be in [0, 2147483647]"),
    (["run", "--fault", "drop=2"], 2, "--fault: bad fault item 'drop=2'"),
    (["run", "--plant-fault", "busoff=x"], 2, "--plant-fault: "),
    (["run", "--traction-min", "nan"], 2, "--traction-min: must be a finite number [N]"),
    (["run", "--traction-max", "1e9"], 2, "--traction-max: must be in [-20000, 20000] N"),
    (["run", "--traction-rate", "0"], 2, "--traction-rate: must be in (0, 1000000000] N/s"),
    (["run", "--steering-max", "2"], 2, "--steering-max: must be in (0, 1] rad"),
    (["run", "--steering-rate", "-1"], 2, "--steering-rate: must be in (0, 1000000] rad/s"),
    (["run", "--param", "k_r=inf"], 2, "k_r must be a finite number"),
    (["run", "--plant-param", "steering_rate_limit_radps=nan"], 2, "must be a finite number"),
    (["run", "--ready-timeout", "0"], 2, "--ready-timeout: must be in (0, 3600] s"),
    (["run", "--ready-timeout", "nan"], 2, "--ready-timeout: must be a finite number [s]"),
    (["run", "--plant-param", "steering_rate_limit_radps=0"], 2,
     "steering_rate_limit_radps must be > 0 rad/s"),
    (["run", "--scenario", f"{D}/inf.csv"], 2, "inf.csv:3: NaN or infinite value"),
    (["run", "--scenario", f"{D}/missing.csv"], 2, "--scenario: "),
    (["run", "--out", f"{D}/afile/run"], 2, "is not a directory"),
    (["run", "--out", "/proc/hil-run"], 2, "no file can be created"),
    (["run", "--car-bitrate", "0"], 2, "--car-bitrate: must be in [1, 1000000] bit/s"),
    (["run", "--ins", "0.01"], 2, "--ins: must be POS_M,HEADING_RAD (two numbers"),
    (["run", "--ins", "0,0.003"], 2, "--ins: must be in (0, 10] m, got 0"),
    (["run", "--ins", "0.01,nan"], 2, "--ins: must be a finite number [rad], got 'nan'"),
    (["run", "--ins", "0.01,2"], 2, "--ins: must be in (0, 1] rad, got 2"),
    (["run", "--ins", "0.01,0.003"], 2,
     "--ins is not supported by the embedded run: the INS is emulated on the embedded "
     "chain's car (hil run --car)"),
    (["run", "--ins", "0.01,0.003", "--car", "TESLA_MODEL_3", "-i", "socketcan", "-c", "vcan0",
      "--car-interface", "socketcan", "--car-channel", "vcan1", "--adas-channel", "vcan2"], 2,
     "--ins is not supported by the processes run: the INS is emulated in the embedded chain"),
    # ---- hil plant / controller / record (each refused before any bus is opened)
    (["plant", "--time-scale", "0"], 2, "--time-scale: must be in [0.01, 1]"),
    (["plant", "--duration", "-1"], 2, "--duration: must be in (0, 1000000] s"),
    (["plant", "--heartbeat-period", "0"], 2, "--heartbeat-period: must be in (0, 1] s"),
    (["plant", "--spin-us", "-5"], 2, "--spin-us: must be in [0, 9999] µs"),
    (["plant", "--spin-us", "20000"], 2, "[0, 9999] µs"),
    (["plant", "--rt-priority", "200"], 2, "[0, 99]"),
    (["plant", "--fault-seed", "1.5"], 2, "--fault-seed: "),
    (["plant", "--prepare-ms", "-1"], 2, "--prepare-ms: must be in [0, 10) ms"),
    (["plant", "--node-config", "{d}/afile"], 2, "is not JSON"),
    (["plant", "--node-config", "{d}/no-such.json"], 2, "cannot read"),
    (["plant", "--bitrate", "-1"], 2, "[1, 1000000] bit/s"),
    (["plant", "--data-bitrate", "0"], 2, "[1, 16000000] bit/s"),
    (["plant", "--scenario", f"{D}/rand.log"], 2, "is not a text CSV file"),
    (["plant", "--summary", f"{D}/afile/s.json"], 2, "is not a directory"),
    (["plant", "--applied", "/proc/applied.csv"], 2, "no file can be created"),
    (["plant", "--plant-param", "wheels=4"], 2, "unknown plant parameter 'wheels'"),
    (["controller", "--duration", "0"], 2, "--duration: must be in (0, 1000000] s"),
    (["controller", "--time-scale", "5"], 2, "[0.01, 1]"),
    (["controller", "--heartbeat-period", "-1"], 2, "(0, 1] s"),
    (["controller", "--state-timeout", "0"], 2, "--state-timeout: must be in (0, 1] s"),
    (["controller", "--rt-priority", "-1"], 2, "[0, 99]"),
    (["gateway", "--car", "TESLA_MODEL_3", "--rt-priority", "100"], 2, "[0, 99]"),
    (["gateway", "--car", "TESLA_MODEL_3", "--fault-seed", "-3"], 2, "--fault-seed: "),
    (["gateway", "--car", "TESLA_MODEL_3", "--car-bus-hz", "-1"], 2,
     "--car-bus-hz: must be in [0, 1000] Hz, got -1"),
    (["gateway", "--car", "TESLA_MODEL_3", "--vehicle", "a b"], 2,
     "--vehicle: vehicle id 'a b' is not a plain zenoh key"),
    (["controller", "--prefix", "x/*"], 2, "--prefix: prefix 'x/*' is not a plain zenoh key"),
    (["run", "--vehicle", "car/1"], 2, "--vehicle: vehicle id 'car/1' is not a plain zenoh key"),
    (["car", "--car", "TESLA_MODEL_3", "--rt-priority", "-2"], 2, "[0, 99]"),
    (["gateway", "--car", "TESLA_MODEL_3", "--fault-seed", "-1"], 2, "--fault-seed: "),
    (["controller", "--fault-seed", "x"], 2, "--fault-seed: "),
    (["controller", "--traction-rate", "nan"], 2, "finite"),
    (["controller", "--traction-min=-3e4"], 2, "[-20000, 20000] N, got -3e4"),
    (["controller", "--traction-max", "inf"], 2, "finite"),
    (["controller", "--steering-rate", "0"], 2, "(0, 1000000] rad/s"),
    (["controller", "--steering-max", "0"], 2, "(0, 1] rad"),
    (["controller", "--param", "k_r=nan"], 2, "finite"),
    (["controller", "--bitrate", "0"], 2, "[1, 1000000] bit/s"),
    (["controller", "--scenario", f"{D}/nan.csv"], 2, "NaN or infinite value"),
    (["controller", "--data-bitrate", "-2"], 2, "[1, 16000000]"),
    (["controller", "--out", f"{D}/afile/c"], 2, "is not a directory"),
    (["controller", "--out", "/proc/hil-controller"], 2, "no file can be created"),
    (["record", "--duration", "-1"], 2, "--duration: must be in (0, 1000000] s"),
    (["record", "--bitrate", "-1"], 2, "[1, 1000000] bit/s"),
    (["record", "--data-bitrate", "99999999"], 2, "[1, 16000000] bit/s"),
    (["record", "--out", f"{D}/afile/bus.log"], 2, "is not a directory"),
    (["record", "--summary", "/proc/s.json"], 2, "no file can be created"),
    # ---- hil busload: options
    (["busload", "{log}", "--bitrate", "0"], 2, "--bitrate: must be in [1, 1000000] bit/s"),
    (["busload", "{log}", "--bitrate", "-5"], 2, "[1, 1000000] bit/s, got -5"),
    (["busload", "{log}", "--duration", "0"], 2, "--duration: must be in (0, 1000000000] s"),
    (["busload", "{log}", "--duration", "nan"], 2, "finite"),
    (["busload", "{log}", "--json", f"{D}/afile/x.json"], 2, "is not a directory"),
    (["busload", "{log}", "--json", "/proc/x.json"], 2, "no file can be created"),
    (["busload", "{log}", "--out", f"{D}/afile/report"], 2, "is not a directory"),
    (["busload", "{log}", "--canbusload", f"{D}/missing.txt"], 2, "does not exist"),
    (["busload", "--live", "-c", "vcan0", "--duration", "-5"], 2,
     "--duration: must be in (0, 1000000000] s, got -5"),
    (["busload", "--live", "-c", "vcan0", "--duration", "2e6"], 2,
     "--duration of --live: must be in (0, 1000000] s, got 2e+06"),
    (["busload", "--live", "-c", "vcan0", "--window", "0"], 2, "--window: must be in [0.01, 3600]"),
    (["busload", "--live", "-c", "vcan0", "--jsonl", f"{D}/afile/w.jsonl"], 2, "not a directory"),
    (["busload", "--live", "-i", "udp_multicast"], 2, "udp_multicast"),
    (["busload", "{log}", "--live"], 2, "give either LOG files or --live, not both"),
    (["busload", "{log}", "--data-bitrate", "0"], 2, "--data-bitrate: must be in"),
    # ---- hil busload: logs that are cut, random or damaged
    (["busload", f"{D}/trunc.log"], 1, "truncated: line"),
    (["busload", f"{D}/trunc.asc"], 1, "truncated: no 'End TriggerBlock'"),
    (["busload", f"{D}/trunc.blf"], 1, "truncated: the BLF header says"),
    (["busload", f"{D}/killed.blf"], 1, "truncated: the BLF writer never closed the file"),
    (["busload", "{log}", f"{D}/trunc.blf"], 1, "trunc.blf: truncated"),  # the second log
    (["busload", f"{D}/rand.log"], 1, "not a candump log"),
    (["busload", f"{D}/rand.asc"], 1, "not an ASC log"),
    (["busload", f"{D}/rand.blf"], 1, "not a BLF file"),
    (["busload", f"{D}/damaged.log"], 1, "damaged.log:51: not a candump -L line"),
    (["busload", f"{D}/missing.log"], 1, "bus log not found"),
    (["busload", D], 1, "bus log not found"),  # a folder
    # ---- hil bridge
    (["bridge", "--replay", f"{D}/trunc.log"], 1, "truncated: line"),
    (["bridge", "--replay", f"{D}/trunc.asc"], 1, "truncated: no 'End TriggerBlock'"),
    (["bridge", "--replay", f"{D}/trunc.blf"], 1, "truncated"),
    (["bridge", "--replay", f"{D}/killed.blf"], 1, "never closed"),
    (["bridge", "--replay", f"{D}/rand.log"], 1, "not a candump log"),
    (["bridge", "--replay", f"{D}/rand.asc"], 1, "not an ASC log"),
    (["bridge", "--replay", f"{D}/rand.blf"], 1, "not a BLF file"),
    (["bridge", "--replay", f"{D}/damaged.log", "--replay-speed", "0", "--connect",
      "{closed}"], 1, "damaged.log: not a valid candump log at frame 50"),
    (["bridge", "--replay", f"{D}/missing.log"], 2, "--replay: '"),
    (["bridge", "--replay", "{log}", "--replay-speed", "-1"], 2,
     "--replay-speed: must be in [0, 1000000]"),
    (["bridge", "--replay", "{log}", "--replay-speed", "nan"], 2, "finite"),
    (["bridge", "--queue-size", "0"], 2, "--queue-size: must be in [1, 1000000]"),
    (["bridge", "--queue-size", "2000000"], 2, "[1, 1000000]"),
    (["bridge", "--queue-size", "1.5"], 2, "must be an integer"),
    (["bridge", "--stats-period", "0"], 2, "--stats-period: must be in [0.01, 3600] s"),
    (["bridge", "--busload-bitrate", "-1"], 2, "--busload-bitrate: must be in [1, 1000000]"),
    (["bridge", "--busload-windows", "0.1", "0"], 2, "--busload-windows: must be in [0.01"),
    (["bridge", "--wait-subscriber", "-1"], 2, "--wait-subscriber: must be in [0, 3600] s"),
    (["bridge", "--duration", "0"], 2, "--duration: must be in (0, 1000000] s"),
    (["bridge", "--bitrate", "0"], 2, "[1, 1000000] bit/s"),
    (["bridge", "--data-bitrate", "-1"], 2, "[1, 16000000] bit/s"),
    (["bridge", "--summary", f"{D}/afile/s.json"], 2, "is not a directory"),
    # ---- hil monitor / router (Zenoh)
    (["monitor", "--refresh", "0"], 2, "--refresh: must be in [0.01, 3600] s, got 0"),
    (["monitor", "--refresh", "-1"], 2, "[0.01, 3600]"),
    (["monitor", "--refresh", "nan"], 2, "finite"),
    (["monitor", "--duration", "-5"], 2, "--duration: must be in (0, 1000000] s"),
    (["monitor", "--connect", "tcp/127.0.0.1:99999"], 2, "port '99999' is not a number in 0.."),
    (["monitor", "--connect", "tcp/127.0.0.1:0"], 2, "port 0 cannot be connected to"),
    (["monitor", "--connect", "tcp127.0.0.1:7447"], 2, "malformed zenoh endpoint"),
    (["monitor", "--connect", "foo/1.2.3.4:7447"], 2, "unknown protocol 'foo'"),
    (["monitor", "--connect", "tcp/300.1.1.1:7447"], 2, "not an IPv4 address"),
    (["monitor", "--connect", "udp/224.0.0.224:7447"], 2, "multicast"),
    (["monitor", "--connect", "{closed}", "--once"], 1, "hil monitor: cannot reach zenoh"),
    (["monitor", "--listen", "tcp/0:7447"], 2, "binds every network interface"),
    (["monitor", "--vehicle", "a*"], 2, "not a plain zenoh key"),
    (["router", "--duration", "-1"], 2, "--duration: must be in (0, 1000000] s"),
    (["router", "--listen", "tcp/[::ffff:0.0.0.0]:7447"], 2, "binds every network interface"),
    (["router", "--listen", "tcp/00.0.0.0:7447"], 2, "binds every network interface"),
    (["router", "--listen", "tcp/127.0.0.1:70000"], 2, "0..65535"),
    # ---- hil export / foxglove
    (["export", D, "--mcap", f"{D}/x.mcap", "--bitrate", "0"], 2,
     "--bitrate: must be in [1, 1000000] bit/s, got 0"),
    (["export", D, "--mcap", f"{D}/x.mcap", "--bitrate", "-500000"], 2, "[1, 1000000] bit/s"),
    (["export", D, "--mcap", f"{D}/x.mcap", "--bitrate", "5e5"], 2, "must be an integer"),
    (["foxglove", "--port", "99999"], 2, "--port: must be in [0, 65535], got 99999"),
    (["foxglove", "--port", "-1"], 2, "[0, 65535]"),
    (["foxglove", "--port", "http"], 2, "--port: must be an integer, got 'http'"),
    (["foxglove", "--backlog", "0"], 2, "--backlog: must be in [1, 1000000], got 0"),
    (["foxglove", "--backlog", "1e9"], 2, "must be an integer"),
    (["foxglove", "--backlog", "2000000"], 2, "[1, 1000000]"),
    (["foxglove", "--duration", "0"], 2, "--duration: must be in (0, 1000000] s"),
    (["foxglove", "--duration", "nan"], 2, "finite"),
    # ---- hil timing (refused before the simulated-clock run starts)
    (["timing", "--duration", "0"], 2, "--duration: must be in (0, 1000000] s, got 0"),
    (["timing", "--duration", "nan"], 2, "--duration: must be a finite number [s], got 'nan'"),
    (["timing", "--duration", "-1"], 2, "(0, 1000000] s"),
    (["timing", "--duration", "1e9"], 2, "(0, 1000000] s"),
    (["timing", "--simulated-duration", "inf"], 2, "--simulated-duration: must be a finite"),
    (["timing", "--simulated-duration", "0"], 2, "(0, 1000000] s"),
    (["timing", "--rt-priority", "120"], 2, "--rt-priority: must be in [0, 99], got 120"),
    (["timing", "--rt-priority", "-1"], 2, "[0, 99]"),
    (["timing", "--state-timeout", "0"], 2, "--state-timeout: must be in (0, 1] s, got 0"),
    (["timing", "--state-timeout", "5"], 2, "(0, 1] s"),
    (["timing", "--state-timeout", "nan"], 2, "finite"),
    (["timing", "--prepare-ms", "10"], 2, "--prepare-ms: must be in [0, 10) ms, got 10"),
    (["timing", "--prepare-ms", "-1"], 2, "[0, 10) ms"),
    (["timing", "--prepare-ms", "nan"], 2, "finite"),
    (["timing", "-b", "0"], 2, "--bitrate: must be in [1, 1000000] bit/s"),
    (["timing", "--data-bitrate", "-1"], 2, "[1, 16000000] bit/s"),
    (["timing", "--cpus", "9999"], 2, "--cpus: CPU 9999 is not one this process may run on"),
    (["timing", "--controller-cpus", "0,-1"], 2, "--controller-cpus: CPU numbers must be >= 0"),
    (["timing", "--cpus", "one"], 2, "--cpus: CPU list like 1 or 0,1 expected"),
    (["timing", "--out", f"{D}/afile/t"], 2, "is not a directory"),
    (["timing", "--out", "/proc/hil-timing"], 2, "no file can be created"),
    (["timing", "-i", "socketcan", "-c", "can0", "--out", f"{D}/timing"], 2,
     "hil timing runs on a test bus only"),
]

# hil gateway / hil car: opendbc's car ports (the 'car' extra); every case is
# refused before a bus is opened
_TEST_BUSES = ["-i", "virtual", "-c", "link", "--car-interface", "virtual", "--car-channel", "car"]
CAR_CASES: list[tuple[list[str], int, str]] = [
    (["gateway"], 2, "the following arguments are required: --car"),
    (["gateway", "--car", "NO_SUCH_CAR"], 2, "--car: invalid choice: 'NO_SUCH_CAR'"),
    (["gateway", "--car", "TESLA_MODEL_3", "--time-scale", "0"], 2,
     "--time-scale: must be in [0.01, 1], got 0"),
    (["gateway", "--car", "TESLA_MODEL_3", "--duration", "nan"], 2, "--duration: must be a finite"),
    (["gateway", "--car", "TESLA_MODEL_3", "--duration", "1e9"], 2, "(0, 1000000] s"),
    (["gateway", "--car", "TESLA_MODEL_3", "--heartbeat-period", "0"], 2,
     "--heartbeat-period: must be in (0, 1] s"),
    (["gateway", "--car", "TESLA_MODEL_3", "-b", "0"], 2,
     "-b/--bitrate: must be in [1, 1000000] bit/s"),
    (["gateway", "--car", "TESLA_MODEL_3", "--data-bitrate", "0"], 2,
     "--data-bitrate: must be in [1, 16000000] bit/s"),
    (["car", "--car", "FORD_ESCAPE_MK4", "--data-bitrate", "2e7"], 2, "must be an integer"),
    (["gateway", "--car", "TESLA_MODEL_3", "--car-bitrate", "-500000"], 2,
     "--car-bitrate: must be in [1, 1000000] bit/s"),
    (["gateway", "--car", "TESLA_MODEL_3", "--summary", "/proc/g.json"], 2,
     "no file can be created"),
    (["gateway", "--car", "TESLA_MODEL_3", "--applied", f"{D}/afile/a.csv"], 2,
     "is not a directory"),
    (["gateway", "--car", "TESLA_MODEL_3", "--scenario", f"{D}/nan.csv"], 2,
     "NaN or infinite value"),
    (["gateway", "--car", "TESLA_MODEL_3", "--car-interface", "virtual"], 2,
     "hil gateway: -c/--channel is needed"),
    (["gateway", "--car", "TESLA_MODEL_3", *_TEST_BUSES], 2,
     "TESLA_MODEL_3 has an opendbc bus 2 (the stock-ADAS side): give --adas-channel"),
    (["gateway", "--car", "TESLA_MODEL_3", "-i", "virtual", "-c", "l",
      "--car-interface", "socketcan", "--car-channel", "can0", "--adas-channel", "can1"], 3,
     "hil gateway: refusing to send TESLA_MODEL_3's command frames on socketcan:can0"),
    (["car"], 2, "the following arguments are required: --car"),
    (["car", "--car", "no_such_car"], 2, "--car: invalid choice: 'no_such_car'"),
    (["car", "--car", "FORD_ESCAPE_MK4", "--time-scale", "5"], 2, "--time-scale: must be in"),
    (["car", "--car", "FORD_ESCAPE_MK4", "--duration", "0"], 2,
     "--duration: must be in (0, 1000000] s, got 0"),
    (["car", "--car", "FORD_ESCAPE_MK4", "-b", "1e6"], 2, "must be an integer"),
    (["car", "--car", "FORD_ESCAPE_MK4", "--truth", "/proc/truth.csv"], 2,
     "no file can be created"),
    (["car", "--car", "FORD_ESCAPE_MK4", "-i", "virtual", "-c", "c"],
     2, "FORD_ESCAPE_MK4 has an opendbc bus 2 (the stock-ADAS side): give --adas-channel"),
    (["car", "--car", "FORD_ESCAPE_MK4", "-i", "socketcan", "-c", "can0",
      "--adas-channel", "can1"], 2,
     "the car emulator runs on test buses only (virtual or vcan*), not socketcan:can0"),
]
_NO_OPENDBC = pytest.mark.skipif(importlib.util.find_spec("opendbc") is None,
                                 reason="hil gateway / hil car need opendbc (the 'car' extra)")


def _fill(argv: list[str], files: dict[str, str]) -> list[str]:
    return [a.format(**files) for a in argv]


@pytest.mark.parametrize("argv, status, text", [
    *CASES, *(pytest.param(*case, marks=_NO_OPENDBC) for case in CAR_CASES)],
    ids=[" ".join(c[0]) for c in (*CASES, *CAR_CASES)])
def test_bad_value_is_one_line_and_a_nonzero_exit(argv, status, text, files, capsys) -> None:
    got, lines = run_main(_fill(argv, files), capsys)
    assert got == status, lines
    assert len(lines) == 1, lines
    command = argv[0]
    assert lines[0].startswith(f"hil {command}:"), lines
    assert text in lines[0], lines


def _is_numeric(type_) -> bool:
    """A number validator: made by cliargs.number (``numeric``), or by name."""
    return getattr(type_, "numeric", False) or getattr(type_, "__name__", "") in {
        "number", "integer", "duration", "bitrate", "data_bitrate"}


def test_every_numeric_option_of_every_subcommand_has_a_case() -> None:
    """Gone through every subcommand's options, as --help lists them."""
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    covered = {(argv[0], word.split("=")[0]) for argv, _, _ in (*CASES, *CAR_CASES)
               for word in argv if word.startswith("-")}
    missing, bare = [], []
    for name, command in sub.choices.items():
        for action in command._actions:
            if action.type in (float, int):
                bare.append((name, action.option_strings))
            if _is_numeric(action.type) and action.option_strings \
                    and action.help != argparse.SUPPRESS \
                    and not covered & {(name, s) for s in action.option_strings}:
                missing.append((name, action.option_strings))
    assert bare == [], f"options left with a bare float/int type: {bare}"
    assert missing == [], f"numeric options without a bad-value case: {missing}"


def test_the_one_line_as_a_user_sees_it(files) -> None:
    """A real process: exit status and the single stderr line, no traceback."""
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    for argv, status, text in (
            (["run", "--duration", "nan"], 2,
             "hil run: error: argument --duration: must be a finite number [s], got 'nan' "
             "(see hil run --help)"),
            (["busload", f"{files['d']}/trunc.blf"], 1, "hil busload: "),
    ):
        proc = subprocess.run([sys.executable, "-m", "hil", *argv], capture_output=True,
                              text=True, env=env, timeout=120)
        assert proc.returncode == status, proc.stderr
        assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr, proc.stderr
        assert proc.stderr.startswith(text), proc.stderr
        assert proc.stdout == ""
