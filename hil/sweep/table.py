"""The result tables: one row per run (every input, every index of
metrics.json, the command frames and bits, status and error), one row per
point (medians and ranges over its ψ(0) perturbations), written as Parquet
(pyarrow) with a CSV beside each.

Run table columns: ``run_key``, ``point_key``, ``point``, ``label``,
``scenario``, ``controller``, ``engine``, ``oneway`` (the one-way axis the
point varies, "" if none), ``perturbation`` (k), ``psi0_offset_rad``,
``nominal``, one ``KIND.NAME`` column per parameter the sweep names,
``plant.*`` and ``link.*`` for every field (the full vehicle and link),
``law.trigger_mode``, ``duration_s``, ``plant_dt_s``, ``quantise``,
``bus_bits``, ``inputs_json`` (the full resolved inputs the key hashes),
then the results (:data:`hil.sweep.runner.RESULT_COLUMNS`; a sweep with the
bus engine also :data:`hil.sweep.bus.BUS_RESULT_COLUMNS`, empty in its offline
rows), ``status``, ``error``, ``wall_s``, ``worker``, ``code_version``.

Point table: the point's input columns, ``n_runs``, ``n_ok``, ``n_failed``,
``n_diverged`` (successful runs that lost the path, ``diverged_at_s`` set),
``first_error``, and ``<index>_median``, ``_min``, ``_max`` over its
successful runs for every index of :data:`AGGREGATED`; with the bus engine
also over *every* run of the point that has them (a run the controller's
fault cut short did meet the plant's supervision) for
:data:`hil.sweep.bus.BUS_AGGREGATED`.
"""
from __future__ import annotations

import json
import os
import statistics
from pathlib import Path
from typing import Any

from hil.sweep.bus import BUS_AGGREGATED, BUS_RESULT_COLUMNS
from hil.sweep.car import CAR_AGGREGATED, CAR_RESULT_COLUMNS
from hil.sweep.runner import RESULT_COLUMNS

AGGREGATED = ("mte_le_m", "mte_psi_rad", "mci_t_n", "mci_delta_rad", "tst_t", "tst_delta",
              "cross_track_mean_m", "cross_track_max_m", "along_track_mean_m",
              "heading_path_mean_rad", "command_frames", "command_bits",
              "traction_frames_dropped", "steering_frames_dropped", "ct_s")
# columns that depend on the machine, not on the inputs (left out of equality checks)
TIMING_COLUMNS = ("ct_s", "wall_s", "worker")
PER_RUN_COLUMNS = ("run_key", "perturbation", "psi0_offset_rad", "inputs_json",
                   *RESULT_COLUMNS, *BUS_RESULT_COLUMNS, *CAR_RESULT_COLUMNS, "status", "error",
                   "wall_s", "worker", "code_version")


def run_rows(runs: list, results: dict[str, dict[str, Any]], spec) -> list[dict[str, Any]]:
    """Rows of the run table, in the sweep's order (runs without a result are left out)."""
    from hil.sweep.spec import point_key

    named = list(dict.fromkeys([*spec.fixed, *spec.swept]))
    results_named = (RESULT_COLUMNS + (BUS_RESULT_COLUMNS if "bus" in spec.engines else ())
                     + (CAR_RESULT_COLUMNS if "car" in spec.engines else ()))
    rows = []
    for run in runs:
        result = results.get(run.task.key)
        if result is None:
            continue
        point = run.point
        row: dict[str, Any] = {
            "run_key": run.task.key, "point_key": point_key(run), "point": point.index,
            "label": point.label, "scenario": point.scenario, "controller": point.controller,
            "engine": point.engine, "oneway": point.oneway, "perturbation": run.perturbation,
            "psi0_offset_rad": run.task.psi0_offset_rad,
            "nominal": point.nominal}
        for full in named:
            row[full] = point.values.get(full)
        resolved = run.inputs["resolved"]
        row["law.trigger_mode"] = resolved["law"]["trigger_mode"]
        for kind in ("plant", "link", "car"):  # what this run used (link.seed may vary)
            for name, value in resolved.get(kind, {}).items():
                row[f"{kind}.{name}"] = value
        for key in ("duration_s", "plant_dt_s", "quantise", "bus_bits"):
            row[key] = run.inputs[key]
        row["inputs_json"] = json.dumps(run.inputs, sort_keys=True)
        for key in results_named:
            row[key] = result.get(key)
        for key in ("status", "error", "wall_s", "worker", "code_version"):
            row[key] = result.get(key)
        rows.append(row)
    return rows


def point_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per point: inputs, counts, median/min/max of every AGGREGATED index."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for row in rows:
        groups.setdefault(row["point_key"], []).append(row)
    out = []
    for members in groups.values():
        first = members[0]
        point = {k: v for k, v in first.items() if k not in PER_RUN_COLUMNS
                 and all(m.get(k) == v for m in members)}  # inputs shared by the point
        ok = [m for m in members if m["status"] == "ok"]
        failed = [m for m in members if m["status"] != "ok"]
        # runs that kept their indices but lost the path (the divergence verdict)
        lost = [m for m in ok if m.get("diverged_at_s") is not None]
        point.update(n_runs=len(members), n_ok=len(ok), n_failed=len(failed),
                     n_diverged=len(lost), first_error=failed[0]["error"] if failed else "")
        keys = [(key, ok) for key in AGGREGATED]
        if any(key in first for key in BUS_AGGREGATED):  # a sweep with the bus engine
            keys += [(key, members) for key in BUS_AGGREGATED]
        if any(key in first for key in CAR_AGGREGATED):  # a sweep with the car engine
            keys += [(key, ok) for key in CAR_AGGREGATED]
        for key, runs in keys:
            values = [m[key] for m in runs if m.get(key) is not None]
            point[f"{key}_median"] = statistics.median(values) if values else None
            point[f"{key}_min"] = min(values) if values else None
            point[f"{key}_max"] = max(values) if values else None
        out.append(point)
    return out


def write_table(rows: list[dict[str, Any]], path_stem: Path) -> tuple[Path, Path]:
    """``STEM.parquet`` and ``STEM.csv``."""
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    table = pa.Table.from_pylist(rows) if rows else pa.table({})
    parquet = path_stem.with_suffix(".parquet")
    csv = path_stem.with_suffix(".csv")
    for path, write in ((parquet, pq.write_table), (csv, pacsv.write_csv)):
        tmp = path.with_name(f".{path.name}.tmp")  # an interrupt never leaves half a table
        write(table, tmp)
        os.replace(tmp, path)
    return parquet, csv


def read_table(path: Path) -> list[dict[str, Any]]:
    import pyarrow.parquet as pq

    return pq.read_table(path).to_pylist()
