"""The whole chain as processes on SocketCAN (issue 11, item 5):

    hil run --car TESLA_MODEL_3 -i socketcan -c vcan0 \\
            --car-interface socketcan --car-channel vcan1 --adas-channel vcan2

starts the link's recorder (vcan0), a recorder per car bus (vcan1 = opendbc
bus 0, vcan2 = bus 2), ``hil car`` (the car emulator), ``hil gateway`` and
``hil controller``: five processes and three buses, each process on its own
monotonic clock at the tier's time scale. A short scenario (the VM is slow):
the chain must engage the car, track, and end with a complete run folder;
every frame on the car bus passes opendbc's CANParser, and the command
messages keep their cadence in simulated time.
"""
from __future__ import annotations

import json
import shutil
import subprocess
from collections import defaultdict
from pathlib import Path

import can
import numpy as np
import pytest
from tierutil import ARTIFACTS, STARTUP_ALLOWANCE_S, TIME_SCALE, hil_command

opendbc = pytest.importorskip("opendbc", reason="the 'car' extra (opendbc) is not installed")

CAR = "TESLA_MODEL_3"
DURATION_S = 8.0  # simulated; the car's start (CarState valid after ~0.5 s) comes on top
CHAIN_TIME_SCALE = min(TIME_SCALE, 0.05)  # five processes on two slow vCPUs
LINK, CAR_BUS, ADAS_BUS = "vcan0", "vcan1", "vcan2"
# the loops of the car emulator, the gateway and the controller under SCHED_FIFO
# (the guest runs as root): the emulated car's ACC follows DAS_control from its
# first frame and faults for good (until the driver re-engages the cruise) when
# one is more than 2.5 periods late, 100 ms = 2 s of wall time here; without it
# the other processes' start-up (a minute of imports each on two vCPUs) can
# hold the gateway's loop back that long
RT_PRIORITY = 20

pytestmark = [pytest.mark.hil, pytest.mark.slow,
              pytest.mark.timeout(int((DURATION_S + 10) / CHAIN_TIME_SCALE
                                      + 2 * STARTUP_ALLOWANCE_S))]


@pytest.fixture(scope="module")
def chain_run():
    for name in (CAR_BUS, ADAS_BUS):
        if not Path("/sys/class/net", name).is_dir():
            pytest.fail(f"no {name}: the tier's VM brings up vcan0..vcan2 "
                        "(deploy/vm/run-hil-tier.sh)")
    out = ARTIFACTS / "chain-tesla"
    shutil.rmtree(out, ignore_errors=True)
    argv = hil_command("run", "--ready-timeout", repr(STARTUP_ALLOWANCE_S),
                       "--car", CAR, "--interface", "socketcan", "--channel", LINK,
                       "--car-interface", "socketcan", "--car-channel", CAR_BUS,
                       "--adas-channel", ADAS_BUS, "--scenario", "round-smooth",
                       "--duration", repr(DURATION_S), "--time-scale", repr(CHAIN_TIME_SCALE),
                       "--state-timeout", "0.2", "--rt-priority", str(RT_PRIORITY),
                       "--out", str(out), "--no-plots")
    result = subprocess.run(argv, capture_output=True, text=True,
                            timeout=(DURATION_S + 10) / CHAIN_TIME_SCALE + STARTUP_ALLOWANCE_S)
    (ARTIFACTS / "chain-tesla.stdout.txt").write_text(result.stdout + result.stderr)
    print(f"\n[hil tier] chain {CAR} on {LINK}/{CAR_BUS}/{ADAS_BUS} at x{CHAIN_TIME_SCALE}: "
          f"exit {result.returncode}")
    print(result.stdout[-2000:])
    return {"out": out, "returncode": result.returncode, "stderr": result.stderr}


def test_the_chain_runs_as_processes_and_writes_its_run_folder(chain_run):
    out = chain_run["out"]
    assert chain_run["returncode"] == 0, chain_run["stderr"][-3000:]
    for name in ("bus.log", "car_bus.log", "adas_bus.log", "truth.csv", "car_truth.csv",
                 "metrics.json", "gateway_summary.json", "car_summary.json",
                 "car_busload.md", "busload.md"):
        assert (out / name).is_file(), name
    run = json.loads((out / "run.json").read_text())
    assert run["mode"] == "processes" and run["car"] == CAR
    assert set(run["exit_codes"]) >= {"controller", "gateway", "car", "recorder"}
    metrics = json.loads((out / "metrics.json").read_text())
    print(f"[hil tier] chain indices: MTE-L_e {metrics['mte_le_m']:.4f} m, MTE-ψ "
          f"{metrics['mte_psi_rad']:.4f} rad, TST-T {metrics['tst_t']}, TST-δ "
          f"{metrics['tst_delta']}, engaged {metrics['car_engaged_fraction']:.3f}, estimator "
          f"{metrics['estimator_position_rms_m']:.4f} m / "
          f"{metrics['estimator_heading_rms_rad']:.5f} rad")
    assert metrics["fault"] is None
    gateway = json.loads((out / "gateway_summary.json").read_text())
    side = gateway["car_side"]
    why = (f"car side: blocked cycles {side.get('blocked_cycles')}, disengage "
           f"{side.get('disengage_reason')}; link supervision {gateway.get('supervision')}; "
           f"car emulator {json.loads((out / 'car_emulator_summary.json').read_text())}; "
           f"gateway log: {(out / 'gateway.stderr.log').read_text()[-2000:]}")
    assert side["engagements"] == 1, why  # engaged once, never lost until the stop
    assert gateway["rejected_total"] == 0
    # the truth is aligned to the samples on CLOCK_MONOTONIC (hil.runner.chain.align_truth);
    # a mapping off by 0.1 s puts the truth 0.13 m (at 1.3 m/s) away from what the
    # controller saw: the estimator's own error is ~0.01-0.03 m RMS (embedded chain)
    assert metrics["estimator_position_rms_m"] < 0.1


def test_every_car_bus_frame_passes_opendbcs_parser_at_the_cars_cadence(chain_run):
    from opendbc.can import CANParser

    from hil.vehicle.cars import get_profile

    profile = get_profile(CAR)
    frames = [m for m in can.LogReader(str(chain_run["out"] / "car_bus.log"))
              if not m.is_error_frame]
    addresses = sorted({m.arbitration_id for m in frames})
    parser = CANParser(profile.dbc, [(a, 0) for a in addresses], 0)
    stamps = defaultdict(list)
    for msg in frames:
        updated = parser.update([(int(round(msg.timestamp * 1e9)), [
            (msg.arbitration_id, bytes(msg.data), 0)])])
        assert updated == {msg.arbitration_id}
        stamps[msg.arbitration_id].append(msg.timestamp)
    assert all(s.counter_fail == 0 for s in parser.message_states.values())
    for spec in profile.commands:
        times = np.array(stamps[spec.address])
        # wall stamps at the time scale: the rate in simulated time, over the run
        rate = (times.size - 1) / ((times[-1] - times[0]) * CHAIN_TIME_SCALE)
        print(f"[hil tier] {spec.name} 0x{spec.address:X}: {rate:.2f} Hz simulated "
              f"(nominal {1 / spec.period_s:.1f})")
        assert abs(rate * spec.period_s - 1.0) <= 0.02, spec.name


def test_the_gateway_process_records_the_car_commands(chain_run):
    """``hil gateway --car-commands``: car_commands.csv, every cycle with its
    CLOCK_MONOTONIC instant; its clamps add up to the car side's counters, and
    the engaged cycles fall inside the run on the controller's time axis."""
    from hil.common.runfolder import load_car_commands

    out = chain_run["out"]
    commands = load_car_commands(out, CHAIN_TIME_SCALE)
    clamps = json.loads((out / "car_summary.json").read_text())["car_side"]["clamps"]
    engaged = commands["engaged"] == 1
    assert int(commands["steering_clamped"].sum()) == clamps["steering_clamped"]
    assert int(commands["accel_clamped"].sum()) == clamps["accel_clamped"]
    assert int(np.count_nonzero(commands["steering_frame"][engaged])) == clamps["steering_frames"]
    assert int(np.count_nonzero(commands["accel_frame"][engaged])) == clamps["accel_frames"]
    times = commands["t_s"][engaged]
    print(f"[hil tier] car commands: {commands['t_s'].size} cycles, engaged from "
          f"{times.min():.3f} to {times.max():.3f} s (scenario time)")
    # engaged on the first command (sample 0, one 10 ms cycle later at the gateway),
    # off at the stop; the clocks are mapped within a cycle (align_truth's bound)
    assert -0.02 <= times.min() <= 0.05 and times.max() <= DURATION_S + 0.5
