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

from hil.runner import finalize_run, load_triggers, run_embedded
from hil_common.codec import DEFAULT_DBC_PATH

ID_T, ID_D, ID_HB, ID_POSE, ID_MOTION, ID_STATUS = 0x0C8, 0x0C9, 0x0CA, 0x100, 0x101, 0x110


@pytest.fixture(scope="module")
def round_run(tmp_path_factory) -> Path:
    run_dir = tmp_path_factory.mktemp("hil-round")
    info = run_embedded(scenario_name="round", controller_name="et-acc", run_dir=run_dir)
    finalize_run(run_dir, info, plots=True)
    return run_dir


def _log_frames(path: Path) -> list[can.Message]:
    return [msg for msg in can.LogReader(str(path))]


def _summary(run_dir: Path, name: str) -> dict:
    return json.loads((run_dir / f"{name}_summary.json").read_text())


def test_run_folder_is_complete(round_run: Path) -> None:
    for name in ("bus.log", "samples.csv", "triggers.csv", "metrics.json", "run.json",
                 "controller_summary.json", "plant_summary.json", "recorder_summary.json",
                 "plant_applied.csv", "trajectory.png", "errors.png"):
        assert (round_run / name).is_file(), name
    metrics = json.loads((round_run / "metrics.json").read_text())
    from simulation.metrics import METRIC_KEYS
    assert set(METRIC_KEYS) <= set(metrics)
    assert metrics["fault"] is None
    assert metrics["tst_t"] > 0 and metrics["tst_delta"] > 0


def test_command_frames_on_the_bus_equal_trigger_counts(round_run: Path) -> None:
    frames = _log_frames(round_run / "bus.log")
    counts = {}
    for msg in frames:
        counts[msg.arbitration_id] = counts.get(msg.arbitration_id, 0) + 1
    triggers = load_triggers(round_run)
    trig_t = sum(1 for e in triggers if e["channel"] == "traction" and e["kind"] == "trigger")
    trig_d = sum(1 for e in triggers if e["channel"] == "steering" and e["kind"] == "trigger")
    neutral_t = sum(1 for e in triggers if e["channel"] == "traction" and e["kind"] == "neutral")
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
        applied = [(row["channel"], float(row["value"])) for row in csv.DictReader(handle)]
    # the last neutral command arrives after the plant saw "stopping"? No: it is
    # sent before the "stopping" heartbeat, so the plant applies it too.
    assert len(decoded) == len(applied)
    for (ch_log, value_log), (ch_plant, value_plant) in zip(decoded, applied):
        assert ch_log == ch_plant
        assert value_log == pytest.approx(value_plant, abs=1e-9)


def test_triggers_match_the_values_sent(round_run: Path) -> None:
    triggers = [e for e in load_triggers(round_run) if e["kind"] == "trigger"]
    with open(round_run / "plant_applied.csv", newline="") as handle:
        applied = [float(row["value"]) for row in csv.DictReader(handle)]
    # the codec's rounding is the only difference between sent and applied values
    assert len(applied) == len(triggers) + 1
    for event, value in zip(triggers, applied):
        assert value == pytest.approx(event["value"], abs=0.05)


def test_indices_match_the_offline_simulation(round_run: Path) -> None:
    """Tolerance (stated): MTE-L_e within 10 %, trigger counts within 5 %, against
    ``hil sim`` of the same scenario with the DBC's quantisation (what the bus
    carries) and the plant's 1 ms RK4 step. Measured: identical (0.0 %)."""
    from controller_app.law import make_controller
    from controller_app.law.reference import get_scenario
    from hil_common import quantise as q
    from simulation.simulator import Quantiser, simulate

    offline = simulate(make_controller("et-acc"), get_scenario("round"), plant_dt_s=0.001,
                       quantise=Quantiser(q.quantise_measurement, q.quantise_commands)).metrics()
    hil = json.loads((round_run / "metrics.json").read_text())
    assert hil["mte_le_m"] == pytest.approx(offline["mte_le_m"], rel=0.10)
    assert hil["tst_t"] == pytest.approx(offline["tst_t"], rel=0.05)
    assert hil["tst_delta"] == pytest.approx(offline["tst_delta"], rel=0.05)
    assert hil["mte_psi_rad"] == pytest.approx(offline["mte_psi_rad"], rel=0.10)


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
    from hil.runner import RunPart
    from hil_common.telemetry import MemorySink

    sink = MemorySink()
    polled = []

    class Part(RunPart):
        def poll(self, now_s: float) -> None:
            polled.append(now_s)

    def make_part(ctx):
        ctx.sink = sink
        return Part()

    info = run_embedded(scenario_name="round", controller_name="et-acc", run_dir=tmp_path,
                        trigger_mode="periodic", duration_s=6.0, parts=[make_part])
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
    info = run_embedded(scenario_name="round", controller_name="et-acc", run_dir=tmp_path,
                        duration_s=1.0, log_name="bus.blf")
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
    from hil.runner import run_threads

    info = run_threads(scenario_name="round", controller_name="et-acc", run_dir=tmp_path,
                       duration_s=2.0, state_timeout_s=2.0)
    assert info["mode"] == "threads"
    counts = {}
    for msg in can.LogReader(str(tmp_path / "bus.log")):
        counts[f"0x{msg.arbitration_id:03X}"] = counts.get(f"0x{msg.arbitration_id:03X}", 0) + 1
    controller, plant = _summary(tmp_path, "controller"), _summary(tmp_path, "plant")
    assert counts == dict(sorted({**controller["frames_sent"], **plant["frames_sent"]}.items()))
    assert controller["samples"] == 200 and controller["fault"] is None
    assert controller["triggers"]["traction"] + 1 == counts["0x0C8"]
    assert plant["timing"]["cycles"] > 1000 and "period_ms" in plant["timing"]
    assert controller["latency_ms"]["count"] > 0
