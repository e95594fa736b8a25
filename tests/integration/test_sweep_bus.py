"""``hil sweep`` on the bus: a tiny sweep of the embedded HIL engine with
command-frame loss (2 bus points, 6 s runs, next to the same points offline)
on a local Dask cluster equals the same runs done serially, bit for bit; a
bus run is the ``hil run --fault`` of its spec and seed, frame for frame; at
20 % loss frames were lost (faults.json, the plant's E2E counts) and the
indices are computed; at an ideal link the bus and the offline loop through
the DBC send the same frames; two bus runs in two threads of one process do
not mix (each has its own virtual channel)."""
from __future__ import annotations

import json
import math
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import can
import pytest

from hil.cli import main
from hil.sweep.bus import BUS_RESULT_COLUMNS
from hil.sweep.runner import code_version, run_one
from hil.sweep.spec import expand, load_spec
from hil.sweep.table import TIMING_COLUMNS, read_table
from tests.integration.test_sweep_cli import comparable
from tests.integration.test_sweep_cli import write_spec as write_any_spec
from tests.linkids import HEX_D, HEX_T, ID_D, ID_T

SPEC = """
name = "tiny-bus"
scenarios = ["round"]
controllers = ["et-acc"]
engines = ["bus", "offline"]
quantise = true
duration_s = 6
perturbations = 2
perturb_link_seed = true
[fixed]
"link.seed" = 3
[oneway]
"link.drop_rate" = [0.0, 0.2]
"""


def write_spec(tmp_path: Path) -> Path:
    return write_any_spec(tmp_path, SPEC)


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("serial")
    out = tmp / "out"
    code = main(["sweep", str(write_spec(tmp)), "--serial", "--out", str(out), "--no-progress",
                 "--no-plots"])
    return code, out, read_table(out / "runs.parquet")


def bus_rows(rows, drop_rate):
    return [r for r in rows if r["engine"] == "bus" and r["link.drop_rate"] == drop_rate]


def test_serial_bus_sweep_writes_every_run_with_the_supervision_columns(serial):
    code, out, rows = serial
    assert code == 0
    assert len(rows) == 8 and all(r["status"] == "ok" for r in rows)
    assert [(r["engine"], r["link.drop_rate"], r["perturbation"]) for r in rows] == [
        ("bus", 0.0, 0), ("bus", 0.0, 1), ("bus", 0.2, 0), ("bus", 0.2, 1),
        ("offline", 0.0, 0), ("offline", 0.0, 1), ("offline", 0.2, 0), ("offline", 0.2, 1)]
    assert [r["link.seed"] for r in rows] == [3, 4] * 4
    assert all(r["fault_spec"] is None for r in rows if r["engine"] == "offline")
    assert set(BUS_RESULT_COLUMNS) <= set(rows[0])
    points = read_table(out / "points.parquet")
    assert [(p["engine"], p["n_ok"]) for p in points] == [("bus", 2), ("bus", 2),
                                                         ("offline", 2), ("offline", 2)]
    summary = (out / "summary.md").read_text()
    assert "## The plant's supervision (bus runs" in summary


def test_local_cluster_equals_serial_bit_for_bit(serial, tmp_path):
    _, serial_out, serial_rows = serial
    out = tmp_path / "cluster"
    assert main(["sweep", str(write_spec(tmp_path)), "--workers", "2", "--out", str(out),
                 "--no-progress", "--no-plots"]) == 0
    rows = read_table(out / "runs.parquet")
    assert comparable(rows) == comparable(serial_rows)
    assert comparable(read_table(out / "points.parquet")) == \
        comparable(read_table(serial_out / "points.parquet"))
    bus_workers = {r["worker"] for r in rows if r["engine"] == "bus"}
    assert all(w.split(":")[-1].isdigit() for w in bus_workers)


def test_a_bus_run_is_hil_run_with_its_fault_spec_and_seed(serial, tmp_path):
    """The k = 0 run at 20 % loss (ψ(0) unperturbed, seed 3) against ``hil run``."""
    _, _, rows = serial
    row = bus_rows(rows, 0.2)[0]
    assert row["perturbation"] == 0 and row["psi0_offset_rad"] == 0.0
    spec = f"tx:drop=0.2@{HEX_T},tx:drop=0.2@{HEX_D}"
    assert row["fault_spec"] == spec
    run = tmp_path / "run"
    assert main(["run", "--duration", "6", "--fault", spec, "--fault-seed", "3",
                 "--no-plots", "--no-busload", "--out", str(run)]) == 0
    metrics = json.loads((run / "metrics.json").read_text())
    for key in ("mte_le_m", "mte_psi_rad", "mci_t_n", "mci_delta_rad", "tst_t", "tst_delta",
                "delta_chatter_rad", "delta_max_step_rad"):
        assert row[key] == metrics[key], key
    faults = json.loads((run / "faults.json").read_text())["controller"]
    fired = {rule["rule"]: rule["fired"] for rule in faults["rules"]}
    assert row["traction_frames_dropped"] == fired[f"tx:drop=0.2@{HEX_T}"]
    assert row["steering_frames_dropped"] == fired[f"tx:drop=0.2@{HEX_D}"]
    assert faults["tx"]["dropped"] == (row["traction_frames_dropped"]
                                       + row["steering_frames_dropped"])
    plant = json.loads((run / "plant_summary.json").read_text())
    assert row["traction_lost_e2e"] == plant["validity"]["TractionCommand"]["lost_frames"]
    assert row["steering_lost_e2e"] == plant["validity"]["SteeringCommand"]["lost_frames"]
    assert row["commands_applied"] == sum(plant["applied_commands"].values())
    # what the controller sent minus what was dropped is on the bus
    on_bus = {ID_T: 0, ID_D: 0}
    for msg in can.LogReader(str(run / "bus.log")):
        if msg.arbitration_id in on_bus:
            on_bus[msg.arbitration_id] += 1
    sent = json.loads((run / "controller_summary.json").read_text())["frames_sent"]
    assert on_bus[ID_T] == sent[HEX_T] - row["traction_frames_dropped"]
    assert on_bus[ID_D] == sent[HEX_D] - row["steering_frames_dropped"]


def test_twenty_percent_loss_loses_frames_and_the_indices_are_computed(serial):
    _, _, rows = serial
    for row in bus_rows(rows, 0.2):
        dropped = row["traction_frames_dropped"] + row["steering_frames_dropped"]
        sent = row["tst_t"] + row["tst_delta"]
        assert row["command_frames"] == sent and dropped > 0
        # 20 % of the frames sent, within 4 standard deviations of a binomial draw
        assert abs(dropped - 0.2 * sent) <= 4 * math.sqrt(sent * 0.2 * 0.8)
        # the plant saw the losses as E2E counter gaps; none it could not count
        # here (a gap of 7 or more in a row, or the last frames of the run)
        lost = row["traction_lost_e2e"] + row["steering_lost_e2e"]
        assert 0 < lost <= dropped
        for key in ("mte_le_m", "mte_psi_rad", "mci_t_n", "mci_delta_rad"):
            assert isinstance(row[key], float) and math.isfinite(row[key]) and row[key] > 0
    for row in bus_rows(rows, 0.0):
        assert row["fault_spec"] == "" and row["traction_frames_dropped"] == 0
        assert row["traction_lost_e2e"] == row["steering_lost_e2e"] == 0


def test_at_an_ideal_link_bus_and_offline_send_the_same_frames(serial):
    """The embedded run is the offline loop through the DBC (tests/integration/
    test_hil_virtual_run.py): the same trigger instants and values, so the
    same frames and bits (the indices differ: the bus run's are on the state
    the controller saw, the offline ones on the true state)."""
    _, _, rows = serial
    offline = [r for r in rows if r["engine"] == "offline" and r["link.drop_rate"] == 0.0]
    for bus, off in zip(bus_rows(rows, 0.0), offline, strict=True):
        assert bus["perturbation"] == off["perturbation"]
        for key in ("tst_t", "tst_delta", "command_frames", "command_bits"):
            assert bus[key] == off[key], key


def test_two_bus_runs_in_two_threads_do_not_mix(serial, tmp_path):
    _, _, rows = serial
    spec = load_spec(write_spec(tmp_path))
    tasks = [r.task for r in expand(spec, {e: code_version(e) for e in spec.engines})
             if r.task.engine == "bus" and r.point.values["link.drop_rate"] == 0.2]
    with ThreadPoolExecutor(max_workers=2) as pool:
        parallel = list(pool.map(run_one, tasks))
    by_key = {r["run_key"]: r for r in rows}
    assert len(parallel) == 2 and all(r["status"] == "ok" for r in parallel)
    for result in parallel:
        stored = by_key[result["run_key"]]
        shared = [k for k in result if k not in TIMING_COLUMNS]
        assert {k: result[k] for k in shared} == {k: stored[k] for k in shared}
