"""A run is the offline loop fed the plant's own application record
(:mod:`hil.simulation.replay`), on embedded runs whose command timing differs
from the ideal offline loop's: the check the hil tier makes on SocketCAN
runs, here on the simulated clock with faults that decide the timing."""
from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from controller_app.law import make_controller
from controller_app.law.reference import get_scenario
from hil.common import quantise as q
from hil.common.codec import Codec
from hil.runner.embedded import run_embedded
from hil.runner.options import RunOptions
from hil.simulation.link import LinkParams
from hil.simulation.replay import applied_commands, command_delays, replay_run
from hil.simulation.simulator import Quantiser, simulate

DURATION_S = 3.0


def _run(run_dir: Path, **options) -> Path:
    run_embedded(RunOptions(scenario="round", controller="et-acc", run_dir=run_dir,
                            duration_s=DURATION_S, **options))
    return run_dir


@pytest.fixture(scope="module")
def jittered_run(tmp_path_factory) -> Path:
    """Commands (and heartbeats) delayed by up to 8 ms, seeded: with seed 0 the
    vehicle reverses faster than the DBC's -5 m/s at t = 1.99 s and 2.00 s, so
    the plant sends u saturated there (the case a CI run of the hil tier met)."""
    return _run(tmp_path_factory.mktemp("jitter"), controller_fault="jitter=8ms", fault_seed=0)


def test_a_run_with_a_transport_delay_is_its_replay_and_not_the_ideal_loop(tmp_path: Path):
    run_dir = _run(tmp_path, transport_delay=True)
    check = replay_run(run_dir, get_scenario("round"), "et-acc", DURATION_S)
    assert check.mismatches() == {}
    assert check.origin_s == 0.0
    _, delays = command_delays(run_dir)
    assert set(np.round(delays * 1e3, 9)) == {1.0}  # every command one sub-step late
    # the replay is needed: the same loop without the delay is another trajectory
    offline = simulate(make_controller("et-acc"), get_scenario("round"), plant_dt_s=0.001,
                       duration_s=DURATION_S,
                       quantise=Quantiser(q.quantise_measurement, q.quantise_commands),
                       link=LinkParams())
    assert not np.array_equal(offline.state, check.result.state)


def test_a_run_whose_plant_saturated_the_state_is_its_replay(jittered_run: Path):
    plant = json.loads((jittered_run / "plant_summary.json").read_text())
    assert plant["state_saturations"] == 2
    check = replay_run(jittered_run, get_scenario("round"), "et-acc", DURATION_S)
    assert check.mismatches() == {}
    # the unrounded model leaves the DBC's range at those samples: compared
    # with it, the decoded u is many LSBs off, and only there
    errors = check.max_error_lsb()
    assert errors["u_mps"] > 0.5
    assert all(errors[c] <= 0.5 for c in errors if c != "u_mps")
    u_min = Codec().signal_spec("PlantMotion", "u_mps").minimum  # the DBC's LongVelocity floor
    saturated = np.flatnonzero(check.decoded[:, 3] == u_min)
    assert saturated.tolist() == [199, 200]
    assert (check.result.state[saturated, 3] < u_min).all()


def test_a_record_one_sub_step_off_is_found(jittered_run: Path, tmp_path: Path):
    """The check can fail: the same run with one applied command moved by 1 ms
    in the record is not its replay, and the first differing sample is named."""
    tampered = tmp_path / "tampered"
    tampered.mkdir()
    for name in ("samples.csv", "triggers.csv"):
        (tampered / name).write_bytes((jittered_run / name).read_bytes())
    with open(jittered_run / "plant_applied.csv", newline="") as handle:
        rows = list(csv.reader(handle))
    target = next(i for i, row in enumerate(rows[1:], 1)
                  if row[1] == "steering" and float(row[0]) > 1.0)
    moved_s = float(rows[target][0]) + 0.001
    rows[target][0] = repr(moved_s)
    with open(tampered / "plant_applied.csv", "w", newline="") as handle:
        csv.writer(handle).writerows(rows)
    pairs, _ = applied_commands(tampered)
    assert any(p.applied_s == moved_s for p in pairs)
    found = replay_run(tampered, get_scenario("round"), "et-acc", DURATION_S).mismatches()
    assert "state" in found
    assert found["state"]["sample"] > int(moved_s / 0.01) - 1


def test_a_record_with_a_command_never_sent_is_refused(jittered_run: Path, tmp_path: Path):
    forged = tmp_path / "forged"
    forged.mkdir()
    for name in ("samples.csv", "triggers.csv"):
        (forged / name).write_bytes((jittered_run / name).read_bytes())
    text = (jittered_run / "plant_applied.csv").read_text()
    (forged / "plant_applied.csv").write_text(text + "2.5,traction,12345.0\n")
    with pytest.raises(ValueError, match=r"traction = 12345.0 applied at 2.5 s was never sent"):
        applied_commands(forged)
