"""``hil run`` on the virtual bus (embedded: one simulated clock): frame
counts, the recorded log against what the plant applied, and the indices
against the offline simulator."""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from hil.common.codec import DEFAULT_DBC_PATH
from hil.common.runfolder import load_samples, load_triggers
from hil.runner.embedded import run_embedded
from hil.runner.finalize import finalize_run
from hil.runner.options import RunOptions
from tests.linkids import HEX_T, ID_D, ID_MOTION, ID_POSE, ID_T


@pytest.fixture(scope="module")
def round_run(tmp_path_factory) -> Path:
    run_dir = tmp_path_factory.mktemp("hil-round")
    info = run_embedded(RunOptions(scenario="round", controller="et-acc", run_dir=run_dir))
    finalize_run(run_dir, info, plots=True)
    return run_dir


def _log_frames(path: Path) -> list[can.Message]:
    return list(can.LogReader(str(path)))


def _summary(run_dir: Path, name: str) -> dict:
    return json.loads((run_dir / f"{name}_summary.json").read_text())


def test_run_folder_is_complete(round_run: Path) -> None:
    for name in ("bus.log", "samples.csv", "triggers.csv", "metrics.json", "run.json",
                 "controller_summary.json", "plant_summary.json", "recorder_summary.json",
                 "plant_applied.csv", "trajectory.png", "errors.png"):
        assert (round_run / name).is_file(), name
    metrics = json.loads((round_run / "metrics.json").read_text())
    from hil.simulation.metrics import METRIC_KEYS
    assert set(METRIC_KEYS) <= set(metrics)
    assert metrics["fault"] is None
    assert metrics["tst_t"] > 0 and metrics["tst_delta"] > 0


def test_command_frames_on_the_bus_equal_trigger_counts(round_run: Path) -> None:
    frames = _log_frames(round_run / "bus.log")
    counts = {}
    for msg in frames:
        counts[msg.arbitration_id] = counts.get(msg.arbitration_id, 0) + 1
    triggers = load_triggers(round_run)
    trig_t = sum(1 for e in triggers if e["command"] == "traction" and e["kind"] == "trigger")
    trig_d = sum(1 for e in triggers if e["command"] == "steering" and e["kind"] == "trigger")
    neutral_t = sum(1 for e in triggers if e["command"] == "traction" and e["kind"] == "neutral")
    metrics = json.loads((round_run / "metrics.json").read_text())
    # every trigger is one frame; the stop sequence adds exactly one neutral T frame
    assert neutral_t == 1
    assert counts[ID_T] == trig_t + neutral_t
    assert counts[ID_D] == trig_d
    # the indices' TST-T / TST-δ are the law's trigger counts
    assert metrics["tst_t"] == trig_t and metrics["tst_delta"] == trig_d
    # every frame a node says it sent is in the log, and nothing else
    controller, plant = _summary(round_run, "controller"), _summary(round_run, "plant")
    sent = {**controller["frames_sent"], **plant["frames_sent"]}
    assert {f"0x{k:03X}": v for k, v in sorted(counts.items())} == dict(sorted(sent.items()))
    # 50 s of state at 100 Hz (plus the tail of the stop sequence)
    assert counts[ID_POSE] == counts[ID_MOTION] >= 5000


def test_log_decoded_with_the_dbc_reproduces_the_applied_commands(round_run: Path) -> None:
    db = cantools.database.load_file(str(DEFAULT_DBC_PATH), strict=True)
    decoded = []
    for msg in _log_frames(round_run / "bus.log"):
        if msg.arbitration_id == ID_T:
            decoded.append(("traction", db.decode_message(ID_T, msg.data)["Traction"]))
        elif msg.arbitration_id == ID_D:
            decoded.append(("steering", db.decode_message(ID_D, msg.data)["Steering"]))
    with open(round_run / "plant_applied.csv", newline="") as handle:
        applied = [(row["command"], float(row["value"])) for row in csv.DictReader(handle)]
    # the last neutral command arrives after the plant saw "stopping"? No: it is
    # sent before the "stopping" heartbeat, so the plant applies it too.
    assert len(decoded) == len(applied)
    for (ch_log, value_log), (ch_plant, value_plant) in zip(decoded, applied):
        assert ch_log == ch_plant
        assert value_log == pytest.approx(value_plant, abs=1e-9)


def test_triggers_match_the_values_sent(round_run: Path) -> None:
    """A trigger event records the value its frame carries: what the plant applied."""
    triggers = [e for e in load_triggers(round_run) if e["kind"] == "trigger"]
    with open(round_run / "plant_applied.csv", newline="") as handle:
        applied = [float(row["value"]) for row in csv.DictReader(handle)]
    assert len(applied) == len(triggers) + 1  # + the neutral command of the stop
    assert [e["value"] for e in triggers] == applied[:-1]


def test_the_embedded_run_is_the_offline_run_through_the_dbc(round_run: Path) -> None:
    """Exact: ``hil sim`` of the same scenario with the DBC's quantisation (what
    the bus carries) and the plant's 1 ms RK4 step, seen through the same
    quantiser, gives the controller the same state at every sample, the same
    trigger instants, the same applied commands and so the same indices, bit
    for bit."""
    from controller_app.law import make_controller
    from controller_app.law.reference import get_scenario
    from controller_app.law.types import Measurement
    from hil.common import quantise as q
    from hil.simulation.metrics import compute_metrics, tracking_errors
    from hil.simulation.simulator import Quantiser, simulate

    offline = simulate(make_controller("et-acc"), get_scenario("round"), plant_dt_s=0.001,
                       quantise=Quantiser(q.quantise_measurement, q.quantise_commands))
    measured = np.array([q.quantise_measurement(Measurement(*row)) for row in offline.state])
    hil = load_samples(round_run)
    names = ("x_m", "y_m", "psi_rad", "u_mps", "v_mps", "r_radps")
    assert np.array_equal(np.column_stack([hil[n] for n in names]), measured)
    assert np.array_equal(hil["traction_sent"].astype(bool), offline.traction_sent)
    assert np.array_equal(hil["steering_sent"].astype(bool), offline.steering_sent)
    assert np.array_equal(hil["traction_n"], offline.traction_n)
    assert np.array_equal(hil["steering_rad"], offline.steering_rad)
    distance, heading = tracking_errors(measured[:, 0], measured[:, 1], measured[:, 2],
                                        offline.reference[:, 0], offline.reference[:, 1])
    expected = compute_metrics(offline.t_s, distance, heading, offline.traction_n,
                               offline.steering_rad, offline.traction_sent,
                               offline.steering_sent)
    metrics = json.loads((round_run / "metrics.json").read_text())
    for key in ("mte_le_m", "mte_psi_rad", "mci_t_n", "mci_delta_rad", "tst_t", "tst_delta"):
        assert metrics[key] == expected[key], key


def test_plant_rejected_nothing_and_safe_state_only_after_the_stop(round_run: Path) -> None:
    plant = _summary(round_run, "plant")
    assert plant["rejected_total"] == 0
    transitions = plant["supervision"]["transitions"]
    # the first armed heartbeat, then the first T and δ of the same sample (t = 0)
    assert [row[:2] for row in transitions[:2]] == [[0.0, "arming"], [0.0, "active"]]
    assert transitions[-1][1:] == ["safe", "controller_stopping"]
    assert transitions[-1][0] >= 50.0


def test_telemetry_hook_and_periodic_baseline(tmp_path: Path) -> None:
    """Periodic mode sends both commands every sample; the controller publishes
    internals per sample and each trigger through the sink a part provides."""
    from hil.common.runparts import RunPart
    from hil.common.telemetry import MemorySink

    sink = MemorySink()
    polled = []

    class Part(RunPart):
        def poll(self, now_s: float) -> None:
            polled.append(now_s)

    def make_part(ctx):
        ctx.sink = sink
        return Part()

    info = run_embedded(RunOptions(scenario="round", controller="et-acc", run_dir=tmp_path,
                                   trigger_mode="periodic", duration_s=6.0, parts=(make_part,)))
    metrics = finalize_run(tmp_path, info, plots=False)
    assert metrics["tst_t"] == 600 and metrics["tst_delta"] == 600
    counts = {}
    for msg in can.LogReader(str(tmp_path / "bus.log")):
        counts[msg.arbitration_id] = counts.get(msg.arbitration_id, 0) + 1
    assert counts[ID_T] == 601 and counts[ID_D] == 600
    assert len(sink.by_topic("controller/internals")) == 600
    assert len(sink.by_topic("controller/trigger")) == 1200
    internals = sink.by_topic("controller/internals")[0]
    assert "distance_error_m" in internals and math.isfinite(internals["distance_error_m"])
    assert len(polled) > 6000
    heartbeat = _summary(tmp_path, "controller")
    assert heartbeat["trigger_mode"] == "periodic"


def test_blf_log_format_reads_back(tmp_path: Path) -> None:
    info = run_embedded(RunOptions(scenario="round", controller="et-acc", run_dir=tmp_path,
                                   duration_s=1.0, log_name="bus.blf"))
    frames = list(can.LogReader(str(tmp_path / "bus.blf")))
    recorder = json.loads((tmp_path / "recorder_summary.json").read_text())
    assert len(frames) == recorder["frames"] > 200
    # simulated timestamps: the log spans the simulated run, not the wall time
    times = np.array([msg.timestamp for msg in frames])
    assert times[-1] - times[0] == pytest.approx(1.0 + 0.4, abs=0.15)
    assert info["mode"] == "embedded"


def test_threads_mode_on_monotonic_clocks_is_consistent(tmp_path: Path) -> None:
    """Plant and controller threads at 1x (no timing asserted: the host's load
    decides that; the state timeout is raised so that a stall of a loaded
    host cannot end the run)."""
    from hil.runner.threads import run_threads

    info = run_threads(RunOptions(scenario="round", controller="et-acc", run_dir=tmp_path,
                                  duration_s=2.0, state_timeout_s=2.0))
    assert info["mode"] == "threads"
    counts = {}
    for msg in can.LogReader(str(tmp_path / "bus.log")):
        counts[f"0x{msg.arbitration_id:03X}"] = counts.get(f"0x{msg.arbitration_id:03X}", 0) + 1
    controller, plant = _summary(tmp_path, "controller"), _summary(tmp_path, "plant")
    assert counts == dict(sorted({**controller["frames_sent"], **plant["frames_sent"]}.items()))
    assert controller["samples"] == 200 and controller["fault"] is None
    assert controller["triggers"]["traction"] + 1 == counts[HEX_T]
    assert plant["timing"]["cycles"] > 100 and "send_error_ms" in plant["timing"]
    assert controller["latency_ms"]["count"] > 0
