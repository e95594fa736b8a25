"""Plant emulator and controller as separate processes on vcan0, with real peers.

One scenario run (``hil run --interface socketcan --channel vcan0``: the
recorder, ``hil plant`` and ``hil controller`` as three processes), with
can-utils alongside on the same bus:

* ``candump -L`` records the whole run; its log is decoded with the cantools
  CLI (``python -m cantools decode`` against ``dbc/hil_vehicle.dbc``) and the
  per-ID counts must equal what the controller and the plant say they sent;
* ``canbusload -t -e vcan0@500000`` runs alongside; its output is kept in the
  run folder, its frame total must equal candump's, and ``hil busload``
  compares its own figures with it (kept as ``busload-vs-canbusload.txt``);
* the same checks as the in-process tests: command frames equal trigger
  counts; and the run equals the offline closed loop (``hil sim``) fed the
  plant's own record of when it applied each command, sample for sample.

Then the periodic (time-triggered) baseline with the heartbeat sent by the
kernel's broadcast manager (``hil controller --heartbeat-bcm``), and the
plant's deadline-miss rate at 1x and at the tier's time scale.

Real time in the VM: Python there is ~14x slower than on the host, so the
processes run at a time scale below 1 (``HIL_TIER_TIME_SCALE``, default 0.1:
simulated time 10x slower than wall time; every process of a run uses the
same scale, so plant and controller see consistent sample periods). On a
fast host with vcan0 set ``HIL_TIER_TIME_SCALE=1``. Everything a run
produced stays in ``$HIL_ARTIFACTS/<run>/`` (default build/hil-artifacts).
"""
from __future__ import annotations

import csv
import itertools
import json
import shutil
import subprocess
import time
from collections import Counter

import pytest
from tierutil import (
    ARTIFACTS,
    BITRATE,
    CONTROLLER_IDS,
    EVENT_DURATION_S,
    ID_AUTH,
    ID_D,
    ID_HB,
    ID_POSE,
    ID_T,
    PERIODIC_DURATION_S,
    PLANT_IDS,
    RATE_1X_DURATION_S,
    REPO_ROOT,
    SCENARIO,
    SECOC_CONTROLLER_IDS,
    SECOC_PLANT_IDS,
    STARTUP_ALLOWANCE_S,
    TIME_SCALE,
    Peers,
    cantools_decode,
    hexkey,
    hil_command,
    miss_rate,
    read_json,
    stop_process,
    wait_for_file,
)

from tests.linkids import STATE_PERIOD_S

# pytest-timeout (600 s in pyproject) counts a module fixture's set-up into
# the first test using it: allow the slowest run of this module and then some
_LONGEST_RUN_S = max(EVENT_DURATION_S or 100.0, PERIODIC_DURATION_S) / TIME_SCALE
pytestmark = [pytest.mark.hil, pytest.mark.slow,
              pytest.mark.timeout(int(_LONGEST_RUN_S + 2 * STARTUP_ALLOWANCE_S))]


# ------------------------------------------------------------------ event run
@pytest.fixture(scope="module")
def event_run(vcan_channel):
    """The full scenario with ET-ACC through ``hil run`` on SocketCAN."""
    run_dir = ARTIFACTS / "event-et-acc"
    shutil.rmtree(run_dir, ignore_errors=True)
    run_dir.mkdir(parents=True)
    hil_dir = run_dir / "hil"
    argv = hil_command("run", "--ready-timeout", repr(STARTUP_ALLOWANCE_S),
                       "--interface", "socketcan", "--channel", vcan_channel,
                       "--scenario", SCENARIO, "--controller", "et-acc",
                       "--time-scale", repr(TIME_SCALE), "--out", str(hil_dir), "--no-plots")
    if EVENT_DURATION_S is not None:
        argv += ["--duration", repr(EVENT_DURATION_S)]
    from controller_app.law.reference import get_scenario
    duration_s = EVENT_DURATION_S or get_scenario(SCENARIO).duration_s
    peers = Peers(run_dir, vcan_channel)
    started = time.monotonic()
    try:
        with open(run_dir / "hil-run.log", "w") as log:
            result = subprocess.run(argv, cwd=REPO_ROOT, stdout=log, stderr=subprocess.STDOUT,
                                    timeout=duration_s / TIME_SCALE + STARTUP_ALLOWANCE_S)
    finally:
        peers.stop()
    wall_s = time.monotonic() - started
    decoded = cantools_decode(peers.candump_log, run_dir / "candump-decoded.txt")
    info = {"run_dir": run_dir, "hil_dir": hil_dir, "returncode": result.returncode,
            "wall_s": wall_s, "duration_s": duration_s, "peers": peers, "decoded": decoded}
    print(f"\n[hil tier] event run: {duration_s:g} s of '{SCENARIO}' at time scale "
          f"{TIME_SCALE:g} in {wall_s:.0f} s wall, hil run exit {result.returncode}; "
          f"folder {run_dir}; {peers.expected_frames} frames on {vcan_channel}, candump and "
          f"canbusload caught up: {peers.caught_up}")
    return info


def test_event_run_completed_as_separate_processes(event_run):
    log_tail = (event_run["run_dir"] / "hil-run.log").read_text()[-3000:]
    assert event_run["returncode"] == 0, log_tail
    run = read_json(event_run["hil_dir"] / "run.json")
    assert run["mode"] == "processes"
    assert run["bus"]["interface"] == "socketcan"
    assert run["time_scale"] == pytest.approx(TIME_SCALE)
    assert run["exit_codes"] == {"controller": 0, "plant": 0, "recorder": 0}
    assert run["spawn"] == "fork"  # the default: nodes forked from hil run
    print(f"\n[hil tier] event run phases (wall s): {run['phases_s']}")
    controller = read_json(event_run["hil_dir"] / "controller_summary.json")
    assert controller["fault"] is None, controller
    assert controller["finished"] is True
    assert controller["bus"].startswith("socketcan:")
    plant = read_json(event_run["hil_dir"] / "plant_summary.json")
    assert plant["rejected_total"] == 0, plant["rejected"]
    final = plant["supervision"]["transitions"][-1]
    assert final[1:] == ["safe", "controller_stopping"], plant["supervision"]


def test_candump_decoded_by_cantools_counts_equal_what_the_nodes_sent(event_run):
    decoded = event_run["decoded"]
    assert decoded["undecoded"] == [], decoded["undecoded"][:5]
    controller = read_json(event_run["hil_dir"] / "controller_summary.json")
    plant = read_json(event_run["hil_dir"] / "plant_summary.json")
    recorder = read_json(event_run["hil_dir"] / "recorder_summary.json")
    said = {**controller["frames_sent"], **plant["frames_sent"]}
    on_bus = {hexkey(k): v for k, v in sorted(decoded["per_id"].items())}
    table = {key: {"candump+cantools": on_bus.get(key, 0), "nodes": said.get(key, 0)}
             for key in sorted(set(on_bus) | set(said))}
    (event_run["run_dir"] / "counts.json").write_text(json.dumps(table, indent=2) + "\n")
    print("\n[hil tier] frames per ID (candump -l decoded by cantools vs summaries):")
    for key, row in table.items():
        print(f"  {key}: bus {row['candump+cantools']:6d}  nodes {row['nodes']:6d}")
    assert on_bus == dict(sorted(said.items()))
    # and the interface itself counted as many frames while candump ran
    assert sum(on_bus.values()) == event_run["peers"].expected_frames
    assert set(on_bus) == {hexkey(i) for i in (*CONTROLLER_IDS, *PLANT_IDS,
                                               *SECOC_CONTROLLER_IDS, *SECOC_PLANT_IDS)}
    # one authenticator a sample once the session stands; the samples sent before
    # the controller's challenge reached the plant go without one (no controller
    # takes a sample that no authenticator verifies)
    secoc = plant["secoc"]
    assert on_bus[hexkey(ID_AUTH)] == secoc["samples_sealed"]
    assert on_bus[hexkey(ID_POSE)] == secoc["samples_sealed"] + secoc["samples_without_session"]
    assert controller["secoc"]["authenticated"] and plant["secoc"]["authenticated"]
    assert sum(plant["secoc"]["refused"].values()) == 0, plant["secoc"]
    assert sum(controller["secoc"]["refused"].values()) == 0, controller["secoc"]
    # the project's own recorder (python-can, a third process) saw the same
    assert dict(sorted(recorder["frames_by_id"].items())) == on_bus
    names = decoded["per_name"]
    assert names["TractionCommand"] == on_bus[hexkey(ID_T)]
    assert names["PlantPose"] == names["PlantMotion"] == on_bus[hexkey(ID_POSE)]


def command_rows(run_dir, on_bus: dict, controller: dict) -> Counter:
    """triggers.csv as (command, kind) -> rows, checked against the bus: each
    command frame is a row, a trigger, the stop's neutral T or a re-send of
    the held values while the plant was still arming (``arming_resends``)."""
    from hil.common.runfolder import load_triggers

    kinds = Counter((row["command"], row["kind"]) for row in load_triggers(run_dir))
    assert set(kinds) <= {(c, k) for c in ("traction", "steering")
                          for k in ("trigger", "neutral", "arming")}
    assert kinds[("traction", "arming")] + kinds[("steering", "arming")] \
        == controller["arming_resends"]
    for frame_id, command in ((ID_T, "traction"), (ID_D, "steering")):
        assert on_bus[frame_id] == controller["frames_sent"][hexkey(frame_id)] \
            == sum(n for (c, _), n in kinds.items() if c == command)
    return kinds


def test_command_frames_equal_trigger_counts(event_run):
    on_bus = event_run["decoded"]["per_id"]
    metrics = read_json(event_run["hil_dir"] / "metrics.json")
    controller = read_json(event_run["hil_dir"] / "controller_summary.json")
    count = command_rows(event_run["hil_dir"], on_bus, controller)
    assert count[("traction", "neutral")] == 1  # the stop sequence's last neutral T
    assert metrics["tst_t"] == count[("traction", "trigger")]
    assert metrics["tst_delta"] == count[("steering", "trigger")]
    # event-triggered: far fewer command frames than samples
    samples = controller["samples"]
    assert on_bus[ID_T] < samples and on_bus[ID_D] < samples


def test_the_run_is_the_offline_loop_fed_the_commands_the_plant_applied(event_run):
    """Exact, whatever the guest's load: the offline closed loop (``hil sim``
    through the DBC) with its link replaced by the plant's own application
    record (``plant_applied.csv``: each command from the 1 ms instant the plant
    applied it; :mod:`hil.simulation.replay`), the one part of the run that
    depends on timing. Every state sample the controller decoded must then be
    model (5)'s state as the DBC carries it (rounded to the LSB, saturated to
    the signal's range as the plant's sensor saturates), bit for bit, so the
    law sees the same inputs, and its outputs and trigger decisions must be
    the controller process's, sample for sample.

    Reported, not asserted: the closed loop with the measured command delays
    in place of the record (7 runs, ψ(0) perturbed by k·1e-9 rad). Its indices
    scatter beyond that ensemble's own spread: the trigger counts are chaotic
    in the delays as well (TST-T 185..392 for constant delays of 0..40 ms on
    this scenario), and offline the delays land on other commands than in the
    run (metrics-vs-offline.json)."""
    import dataclasses

    import numpy as np

    from controller_app.law import make_controller
    from controller_app.law.reference import get_scenario
    from hil.common import quantise as q
    from hil.simulation.link import MeasuredLinkParams
    from hil.simulation.replay import command_delays, replay_run
    from hil.simulation.simulator import Quantiser, simulate

    hil_dir = event_run["hil_dir"]
    check = replay_run(hil_dir, get_scenario(SCENARIO), "et-acc", event_run["duration_s"])
    plant = read_json(hil_dir / "plant_summary.json")
    print(f"\n[hil tier] replay of {check.commands} applied commands (sample 0 at plant time "
          f"{check.origin_s:.2f} s): decoded state == model (5) through the DBC in "
          f"{int((check.decoded == check.expected).all(axis=1).sum())} of "
          f"{check.decoded.shape[0]} samples; max |decoded - model (5)| / LSB = "
          + ", ".join(f"{c} {m:.3f}" for c, m in check.max_error_lsb().items())
          + f"; samples the plant sent saturated: {plant['state_saturations']}")
    assert check.mismatches() == {}
    replayed = check.result.metrics()
    hil = read_json(hil_dir / "metrics.json")
    assert (hil["tst_t"], hil["tst_delta"]) == (replayed["tst_t"], replayed["tst_delta"])

    # the closed loop with the measured delays instead of the record: a report
    times, delays = command_delays(hil_dir)
    p5, p50, p95 = (float(np.percentile(delays, p)) for p in (5, 50, 95))
    print(f"[hil tier] command delay (simulated): {delays.size} commands, p5 {p5 * 1e3:.2f} "
          f"p50 {p50 * 1e3:.2f} p95 {p95 * 1e3:.2f} max {delays.max() * 1e3:.2f} ms")
    base = get_scenario(SCENARIO)
    keys = ("mte_le_m", "mte_psi_rad", "tst_t", "tst_delta")
    ensemble = []
    for k in range(-3, 4):
        state = list(base.initial_state)
        state[2] += k * 1e-9
        scenario = dataclasses.replace(base, initial_state=tuple(state))
        ensemble.append(simulate(
            make_controller("et-acc"), scenario, plant_dt_s=0.001,
            duration_s=event_run["duration_s"],
            quantise=Quantiser(q.quantise_measurement, q.quantise_commands),
            link=MeasuredLinkParams(delay_samples_s=tuple(float(d) for d in delays),
                                    delay_times_s=tuple(float(t) for t in times),
                                    plant_arming=True, seed=k + 3)).metrics())
    comparison = {}
    for key in keys:
        values = np.array([m[key] for m in ensemble], dtype=float)
        comparison[key] = {"hil": hil[key], "replayed": replayed[key],
                           "offline_median": float(np.median(values)),
                           "offline_min": float(values.min()), "offline_max": float(values.max())}
    (event_run["run_dir"] / "metrics-vs-offline.json").write_text(json.dumps(
        {"delay_ms": {"p5": p5 * 1e3, "p50": p50 * 1e3, "p95": p95 * 1e3,
                      "max": float(delays.max()) * 1e3, "count": int(delays.size)},
         "sample_origin_s": check.origin_s, "indices": comparison}, indent=2) + "\n")
    print("[hil tier] indices: SocketCAN processes | replayed | offline with the measured delays "
          "(7 runs):")
    for key, row in comparison.items():
        print(f"  {key}: hil {row['hil']:.6g} | replayed {row['replayed']:.6g} | offline median "
              f"{row['offline_median']:.6g} [{row['offline_min']:.6g}, {row['offline_max']:.6g}]")


def test_canbusload_ran_alongside_and_saw_every_frame(event_run, vcan_channel):
    from hil.busload.canbusload import parse_canbusload

    text = event_run["peers"].canbusload_path.read_text()
    samples = [s for s in parse_canbusload(text) if s.interface == vcan_channel]
    assert samples, "canbusload printed nothing"
    assert {s.bitrate for s in samples} == {BITRATE}
    assert {s.mode for s in samples if s.mode} <= {"exact bitstuffing"}
    total_bus = sum(event_run["decoded"]["per_id"].values())
    # canbusload ran before the first and after the last frame; its blocks
    # (one per second) add up to every frame candump recorded
    assert sum(s.frames for s in samples) == total_bus
    # the project's bus-load figures against canbusload's, kept with the run
    # (hil.busload.canbusload, as `hil busload LOG --canbusload FILE` does; fewer
    # window phases than the CLI's 50: the VM is ~14x slower)
    from hil.busload.canbusload import compare_log_with_canbusload, format_comparison
    from hil.busload.offline import load_frames

    table = load_frames(event_run["peers"].candump_log)
    assert len(table) == total_bus
    report = compare_log_with_canbusload(text, table, bitrate=BITRATE, interface=vcan_channel,
                                         phase_steps=10)
    verdict = format_comparison(report)
    (event_run["run_dir"] / "busload-vs-canbusload.txt").write_text(verdict + "\n")
    (event_run["run_dir"] / "busload-vs-canbusload.json").write_text(
        json.dumps(report, indent=1, default=str) + "\n")
    assert report["pairs"], verdict
    print(f"\n[hil tier] canbusload: {len(samples)} one-second blocks, "
          f"{sum(s.frames for s in samples)} frames (candump: {total_bus}); "
          f"{verdict.splitlines()[0]}")


def test_deadline_miss_rate_at_the_tier_time_scale(event_run):
    plant = read_json(event_run["hil_dir"] / "plant_summary.json")
    rate = miss_rate(plant)
    (event_run["run_dir"] / "deadline-miss.json").write_text(json.dumps(rate, indent=2) + "\n")
    print(f"\n[hil tier] plant deadline misses at time scale {TIME_SCALE:g}: "
          f"{rate['overruns']} of {rate['cycles']} cycles = {100 * rate['miss_rate']:.2f} % "
          f"(a miss: a state frame sent more than one period late); lateness "
          f"p50 {rate['lateness_ms']['p50']:.2f} ms, p99 {rate['lateness_ms']['p99']:.2f} ms wall")
    from hil.common.codec import Codec

    # one cycle per state frame (the DBC's 10 ms), over the run and its stop sequence
    state_period_s = Codec().cycle_time_s("PlantPose")
    assert rate["cycles"] >= event_run["duration_s"] / state_period_s
    assert 0 <= rate["overruns"] <= rate["cycles"]


# ----------------------------------------------------------- periodic + BCM
@pytest.fixture(scope="module")
def periodic_run(vcan_channel):
    """The time-triggered baseline (both commands every sample) with the
    heartbeat sent by the kernel's broadcast manager; plant and controller
    started directly as ``hil plant`` and ``hil controller``, E2E only
    (``--no-secoc``: the broadcast manager repeats 16 fixed frames, which cannot
    carry fresh MACs)."""
    run_dir = ARTIFACTS / "periodic-bcm"
    shutil.rmtree(run_dir, ignore_errors=True)
    run_dir.mkdir(parents=True)
    bus = ["--interface", "socketcan", "--channel", vcan_channel]
    scale = ["--time-scale", repr(TIME_SCALE)]
    peers = Peers(run_dir, vcan_channel)
    logs = [open(run_dir / "plant.log", "w"), open(run_dir / "controller.log", "w")]
    plant = controller = None
    try:
        plant = subprocess.Popen(
            hil_command("plant", *bus, *scale, "--scenario", SCENARIO, "--no-secoc",
                        "--summary", str(run_dir / "plant_summary.json"),
                        "--applied", str(run_dir / "plant_applied.csv"),
                        "--ready-file", str(run_dir / "ready.plant")),
            cwd=REPO_ROOT, stdout=logs[0], stderr=subprocess.STDOUT)
        # the plant first: it must see every heartbeat the bus carries (exact count)
        wait_for_file(run_dir / "ready.plant", plant, STARTUP_ALLOWANCE_S)
        controller = subprocess.Popen(
            hil_command("controller", *bus, *scale, "--scenario", SCENARIO,
                        "--controller", "et-acc", "--trigger-mode", "periodic",
                        "--heartbeat-bcm", "--no-secoc", "--duration", repr(PERIODIC_DURATION_S),
                        "--out", str(run_dir)),
            cwd=REPO_ROOT, stdout=logs[1], stderr=subprocess.STDOUT)
        controller_rc = controller.wait(
            timeout=PERIODIC_DURATION_S / TIME_SCALE + STARTUP_ALLOWANCE_S)
        plant_rc = stop_process(plant)
    finally:
        for process in (controller, plant):
            if process is not None:
                stop_process(process)
        for log in logs:
            log.close()
        peers.stop()
    decoded = cantools_decode(peers.candump_log, run_dir / "candump-decoded.txt")
    return {"run_dir": run_dir, "controller_rc": controller_rc, "plant_rc": plant_rc,
            "decoded": decoded, "candump_log": peers.candump_log}


def test_periodic_baseline_sends_every_sample_and_bcm_heartbeat(periodic_run):
    run_dir = periodic_run["run_dir"]
    assert periodic_run["controller_rc"] == 0, (run_dir / "controller.log").read_text()[-3000:]
    assert periodic_run["plant_rc"] == 0, (run_dir / "plant.log").read_text()[-3000:]
    controller = read_json(run_dir / "controller_summary.json")
    plant = read_json(run_dir / "plant_summary.json")
    decoded = periodic_run["decoded"]
    assert decoded["undecoded"] == []
    on_bus = decoded["per_id"]
    assert controller["fault"] is None
    assert controller["trigger_mode"] == "periodic"
    assert controller["heartbeat_sender"].startswith("bcm")
    # commands: one per sample per channel (+ the stop sequence's neutral T, + a
    # re-send of the held values when the plant was still arming a status
    # period after the first ones: the BCM's heartbeat said "running" up to one
    # period after the controller armed, so the plant ignored those)
    assert controller["triggers"]["traction"] == controller["triggers"]["steering"] \
        == controller["samples"]
    kinds = command_rows(run_dir, on_bus, controller)
    assert kinds[("traction", "trigger")] == kinds[("steering", "trigger")] == controller["samples"]
    assert kinds[("traction", "neutral")] == controller["neutral_commands"] == 1
    for frame_id in PLANT_IDS:
        assert on_bus[frame_id] == plant["frames_sent"][hexkey(frame_id)]
    # the heartbeat came from the kernel (not counted by the loop): the plant
    # received every one the bus carried, with no counter skips (the BCM
    # cycles through 16 frames with alive counters 0..15), and rejected none
    assert on_bus[ID_HB] > 0
    assert plant["frames_received"][hexkey(ID_HB)] == on_bus[ID_HB]
    assert plant["lost_heartbeats"] == 0
    assert plant["rejected_total"] == 0, plant["rejected"]
    counters = [int(line.split("AliveCounter: ", 1)[1].split(",", 1)[0])
                for line in (run_dir / "candump-decoded.txt").read_text().splitlines()
                if "ControllerHeartbeat(" in line]
    steps = Counter((b - a) % 16 for a, b in itertools.pairwise(counters))
    assert set(steps) == {1}, steps
    print(f"\n[hil tier] periodic baseline ({PERIODIC_DURATION_S:g} s at x{TIME_SCALE:g}): "
          f"T frames {on_bus[ID_T]}, δ frames {on_bus[ID_D]}, BCM heartbeats {on_bus[ID_HB]}, "
          f"plant deadline misses {100 * miss_rate(plant)['miss_rate']:.2f} %")


# --------------------------------------------------------------- 1x timing
def test_deadline_miss_rate_at_1x(vcan_channel):
    """Plant and controller at time scale 1 for a few seconds: the measured
    miss rate is reported (in the VM most cycles are late at 1x: the reason for
    the time scale); the run itself may end in a controller fault."""
    run_dir = ARTIFACTS / "timing-1x"
    shutil.rmtree(run_dir, ignore_errors=True)
    run_dir.mkdir(parents=True)
    bus = ["--interface", "socketcan", "--channel", vcan_channel]
    logs = [open(run_dir / "plant.log", "w"), open(run_dir / "controller.log", "w")]
    try:
        plant = subprocess.Popen(
            hil_command("plant", *bus, "--time-scale", "1.0", "--scenario", SCENARIO,
                        "--summary", str(run_dir / "plant_summary.json"),
                        "--ready-file", str(run_dir / "ready.plant")),
            cwd=REPO_ROOT, stdout=logs[0], stderr=subprocess.STDOUT)
        wait_for_file(run_dir / "ready.plant", plant, STARTUP_ALLOWANCE_S)
        controller = subprocess.Popen(
            hil_command("controller", *bus, "--time-scale", "1.0", "--scenario", SCENARIO,
                        "--controller", "et-acc", "--duration", repr(RATE_1X_DURATION_S),
                        "--out", str(run_dir)),
            cwd=REPO_ROOT, stdout=logs[1], stderr=subprocess.STDOUT)
        controller.wait(timeout=RATE_1X_DURATION_S + STARTUP_ALLOWANCE_S)
        stop_process(plant)
    finally:
        for log in logs:
            log.close()
    rate = miss_rate(read_json(run_dir / "plant_summary.json"))
    controller_summary = read_json(run_dir / "controller_summary.json")
    rate["controller_fault"] = controller_summary.get("fault")
    (run_dir / "deadline-miss.json").write_text(json.dumps(rate, indent=2) + "\n")
    print(f"\n[hil tier] plant deadline misses at time scale 1: {rate['overruns']} of "
          f"{rate['cycles']} cycles = {100 * rate['miss_rate']:.2f} %; lateness p50 "
          f"{rate['lateness_ms']['p50']:.2f} ms, p99 {rate['lateness_ms']['p99']:.2f} ms; "
          f"controller fault: {rate['controller_fault']}")
    assert rate["cycles"] > 0
    assert 0 <= rate["overruns"] <= rate["cycles"]


# ------------------------------------------------- the plant's steering actuator
def test_processes_run_passes_the_steering_rate_limit_to_hil_plant(vcan_channel):
    """``hil run --plant-param steering_rate_limit_radps=0.35`` as processes:
    ``hil plant`` gets the limit in its config file (``node.plant.json``, the
    float's repr), its road-wheel angle
    never moves faster (the summary's largest step per 1 ms sub-step), and
    every state period's mean applied δ is in plant_applied.csv. With
    ``--spawn exec`` (each node a new interpreter; the other runs fork them)."""
    run_dir = ARTIFACTS / "steering-rate-limit"
    shutil.rmtree(run_dir, ignore_errors=True)
    duration_s = PERIODIC_DURATION_S
    argv = hil_command("run", "--ready-timeout", repr(STARTUP_ALLOWANCE_S),
                       "--interface", "socketcan", "--channel", vcan_channel,
                       "--scenario", SCENARIO, "--controller", "et-acc-smooth",
                       "--time-scale", repr(TIME_SCALE), "--duration", repr(duration_s),
                       "--plant-param", "steering_rate_limit_radps=0.35", "--spawn", "exec",
                       "--out", str(run_dir), "--no-plots", "--no-busload")
    with open(ARTIFACTS / "steering-rate-limit.log", "w") as log:
        result = subprocess.run(argv, cwd=REPO_ROOT, stdout=log, stderr=subprocess.STDOUT,
                                timeout=duration_s / TIME_SCALE + STARTUP_ALLOWANCE_S)
    assert result.returncode in (0, 1)  # 1: a controller fault from late wake-ups in the VM
    run = read_json(run_dir / "run.json")
    assert run["plant_params"] == {"steering_rate_limit_radps": 0.35} and run["spawn"] == "exec"
    node = read_json(run_dir / "node.plant.json")
    assert node["node"] == "plant" and node["bus"]["channel"] == vcan_channel
    assert node["run"]["plant_params"] == {"steering_rate_limit_radps": 0.35}
    actuator = read_json(run_dir / "plant_summary.json")["steering_actuator"]
    assert actuator["rate_limit_radps"] == 0.35
    assert actuator["max_step_rad"] <= 0.35 * 0.001 + 2.0 ** -52  # one rounding of |δ| <= 1 rad
    with open(run_dir / "plant_applied.csv", newline="") as handle:
        applied = [row for row in csv.DictReader(handle) if row["command"] == "steering_applied"]
    plant_steps = read_json(run_dir / "plant_summary.json")["steps"]
    assert len(applied) == plant_steps // round(STATE_PERIOD_S / 0.001)  # one per state period
