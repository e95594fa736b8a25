"""ET-ACC-car through the three processes on SocketCAN (issue 22):

    hil run --car TESLA_MODEL_3 --controller et-acc-car -i socketcan -c vcan0 \\
            --car-interface socketcan --car-channel vcan1 --adas-channel vcan2

``hil controller`` (told the car's actuator envelope on its command line),
``hil gateway`` and ``hil car`` on vcan0/vcan1/vcan2, each on its own
monotonic clock at the tier's time scale, against the embedded chain
(``hil run --car``, the simulated clock) of the same short scenario:

* the law in the controller process is the law: fed the states it decoded
  (samples.csv) a fresh et-acc-car gives its recorded outputs and trigger
  decisions exactly (timing cannot change a pure function of its inputs);
* the port changed no command frame, the link carried at most 10 % of the
  periodic frames from START_S on, the car stayed engaged;
* the figures on the emulated car's truth agree with the embedded run's within
  what the measured command delays and the truth's alignment allow: the car
  moves at most u·(Δd + 10 ms) further along between the two runs (Δd: the
  processes' p95 command delay beyond the embedded chain's, measured from the
  gateway's applied record, ``hil.simulation.replay.command_delays``; 10 ms:
  the truth aligned within one car cycle), plus twice the estimators'
  position RMS (their dead reckoning sees other frame timings).
"""
from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from tierutil import ARTIFACTS, STARTUP_ALLOWANCE_S, TIME_SCALE, hil_command

opendbc = pytest.importorskip("opendbc", reason="the 'car' extra (opendbc) is not installed")

CAR = "TESLA_MODEL_3"
SCENARIO = "round-smooth"
DURATION_S = 6.0  # simulated; the car's start (CarState valid after ~0.5 s) comes on top
START_S = 2.0  # the figures compared from here (the short run's own window) [s]
CHAIN_TIME_SCALE = min(TIME_SCALE, 0.05)  # five processes on two slow vCPUs
LINK, CAR_BUS, ADAS_BUS = "vcan0", "vcan1", "vcan2"
RT_PRIORITY = 20  # as tests/hil/test_chain_vcan.py: the car's ACC faults on a 100 ms gap

pytestmark = [pytest.mark.hil, pytest.mark.slow,
              pytest.mark.timeout(int((DURATION_S + 10) / CHAIN_TIME_SCALE
                                      + 2 * STARTUP_ALLOWANCE_S))]


def _figures(run_dir: Path) -> dict:
    from controller_app.law.reference import get_scenario
    from hil.common.runfolder import load_samples
    from hil.vehicle.evaluation import car_run_indices, link_and_clamps

    samples, truth = load_samples(run_dir), load_samples(run_dir, "truth.csv")
    retimed = load_samples(run_dir, "reference_governor.csv")
    metrics = json.loads((run_dir / "metrics.json").read_text())
    out = car_run_indices(samples["t_s"], truth, get_scenario(SCENARIO).reference,
                          samples["x_d_m"], samples["y_d_m"], retimed, start_s=START_S)
    out.update(link_and_clamps(samples, metrics["car_clamps"]))
    out["estimator_position_rms_m"] = metrics["estimator_position_rms_m"]
    out["u_max_mps"] = float(np.max(truth["u_mps"]))
    return out


@pytest.fixture(scope="module")
def runs():
    for name in (CAR_BUS, ADAS_BUS):
        if not Path("/sys/class/net", name).is_dir():
            pytest.fail(f"no {name}: the tier's VM brings up vcan0..vcan2 "
                        "(deploy/vm/run-hil-tier.sh)")
    out = ARTIFACTS / "chain-tesla-et-acc-car"
    embedded = ARTIFACTS / "chain-tesla-et-acc-car-embedded"
    for path in (out, embedded):
        shutil.rmtree(path, ignore_errors=True)
    argv = hil_command("run", "--ready-timeout", repr(STARTUP_ALLOWANCE_S),
                       "--car", CAR, "--controller", "et-acc-car",
                       "--interface", "socketcan", "--channel", LINK,
                       "--car-interface", "socketcan", "--car-channel", CAR_BUS,
                       "--adas-channel", ADAS_BUS, "--scenario", SCENARIO,
                       "--duration", repr(DURATION_S), "--time-scale", repr(CHAIN_TIME_SCALE),
                       "--state-timeout", "0.2", "--rt-priority", str(RT_PRIORITY),
                       "--out", str(out), "--no-plots")
    result = subprocess.run(argv, capture_output=True, text=True,
                            timeout=(DURATION_S + 10) / CHAIN_TIME_SCALE + STARTUP_ALLOWANCE_S)
    (ARTIFACTS / "chain-tesla-et-acc-car.stdout.txt").write_text(result.stdout + result.stderr)
    reference = subprocess.run(hil_command(
        "run", "--car", CAR, "--controller", "et-acc-car", "--scenario", SCENARIO,
        "--duration", repr(DURATION_S), "--out", str(embedded), "--no-plots"),
        capture_output=True, text=True, timeout=600)
    print(f"\n[hil tier] et-acc-car chain {CAR} on {LINK}/{CAR_BUS}/{ADAS_BUS} at "
          f"x{CHAIN_TIME_SCALE}: exit {result.returncode}; embedded exit {reference.returncode}")
    return {"out": out, "embedded": embedded, "returncode": result.returncode,
            "stderr": result.stderr, "embedded_returncode": reference.returncode,
            "embedded_stderr": reference.stderr}


def test_the_car_law_runs_as_processes(runs):
    out = runs["out"]
    assert runs["returncode"] == 0, runs["stderr"][-3000:]
    assert runs["embedded_returncode"] == 0, runs["embedded_stderr"][-3000:]
    run = json.loads((out / "run.json").read_text())
    assert run["mode"] == "processes" and run["controller"] == "et-acc-car"
    assert (out / "reference_retimed.csv").is_file()  # written by the controller process
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["fault"] is None
    gateway = json.loads((out / "gateway_summary.json").read_text())
    assert gateway["car_side"]["engagements"] == 1 and gateway["rejected_total"] == 0
    clamps = metrics["car_clamps"]
    assert clamps["steering_clamped"] <= 0.01 * clamps["steering_frames"]
    assert clamps["accel_clamped"] <= 0.01 * clamps["accel_frames"]
    # the link stays event-triggered: the 10 % of the periodic frames, counted
    # in the short run's own window (from START_S, as every figure here); the start
    # (CarState valid, the law's first transient) sends 81 of the embedded chain's
    # 138 frames in 2 s, and the whole scenario's share is asserted on the embedded
    # chain (tests/integration/test_car_law_targets.py)
    from hil.common.runfolder import load_samples
    samples = load_samples(out)
    window = samples["t_s"] >= START_S
    frames = int(np.count_nonzero(samples["traction_sent"][window])
                 + np.count_nonzero(samples["steering_sent"][window]))
    periodic = 2 * int(np.count_nonzero(window))
    print(f"\n[hil tier] et-acc-car link from {START_S} s: {frames} command frames of "
          f"{periodic} periodic ({frames / periodic:.1%})")
    assert frames <= 0.10 * periodic


def test_the_controller_process_ran_the_law_exactly(runs):
    from controller_app.law import make_controller, prepare_law
    from controller_app.law.reference import get_scenario
    from hil.common.runfolder import load_samples
    from hil.vehicle.envelope import law_knowledge
    from hil.vehicle.evaluation import replay_law

    s = get_scenario(SCENARIO)
    law = prepare_law(make_controller("et-acc-car", **law_knowledge("et-acc-car", CAR)),
                      s.reference, DURATION_S, s.initial_state)
    samples = load_samples(runs["out"])
    assert samples["t_s"].size > 100
    assert replay_law(samples, law, s.reference) == {}


def test_the_figures_agree_with_the_embedded_run_within_the_measured_delays(runs):
    from hil.simulation.replay import command_delays

    proc, emb = _figures(runs["out"]), _figures(runs["embedded"])
    # command delays after the sample they answer, from the fastest command of each
    # run (hil.simulation.replay): the embedded chain's are all one and the same cycle
    _, delays = command_delays(runs["out"])
    _, embedded_delays = command_delays(runs["embedded"])
    excess = max(float(np.percentile(delays, 95) - np.percentile(embedded_delays, 95)), 0.0)
    bound = (max(proc["u_max_mps"], emb["u_max_mps"]) * (excess + 0.01)
             + 2.0 * max(proc["estimator_position_rms_m"], emb["estimator_position_rms_m"]))
    print(f"[hil tier] et-acc-car, processes | embedded (from {START_S} s): cross-track mean "
          f"{proc['cross_track_mean_m']:.4f} | {emb['cross_track_mean_m']:.4f} m, MTE-L_e "
          f"{proc['mte_le_m']:.4f} | {emb['mte_le_m']:.4f} m, command frames "
          f"{proc['command_frames']} | {emb['command_frames']}; command delay p95 beyond the "
          f"embedded run's {excess * 1e3:.1f} ms; bound {bound:.4f} m")
    assert abs(proc["cross_track_mean_m"] - emb["cross_track_mean_m"]) <= bound
    assert abs(proc["mte_le_m"] - emb["mte_le_m"]) <= bound
