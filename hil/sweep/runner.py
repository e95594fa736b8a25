"""One sweep run, as a pure function of its :class:`~hil.sweep.spec.RunTask`:
what a Dask worker (or the serial loop) executes. Never raises: a failure is
a row with ``status = "failed"`` and the error. An offline task runs the
closed loop here; a bus task the embedded HIL engine (:mod:`hil.sweep.bus`).

Imports only the closed loop (no matplotlib, pyarrow or dask), so a worker
process starts light.
"""
from __future__ import annotations

import dataclasses
import hashlib
import importlib.util
import math
import os
import socket
import time
from functools import lru_cache
from pathlib import Path
from typing import Any

from hil.common import resources
from hil.common.errors import HilError
from hil.simulation.metrics import METRIC_KEYS, PATH_METRIC_KEYS

# the packages and files whose source decides a run's result (the code version)
_SOURCE_PACKAGES = ("controller_app", "plant_emulator", "hil.simulation", "hil.busload",
                    "hil.common")
_SOURCE_MODULES = ("hil.sweep.runner", "hil.sweep.busbits", "hil.sweep.kinds")
# what a bus run adds: the run engine, the link's ends and the bus task
_BUS_SOURCE_PACKAGES = ("hil.runner", "hil.link")
_BUS_SOURCE_MODULES = ("hil.sweep.bus",)
# what a car run adds: the car side, its emulator and estimator, the link model
_CAR_SOURCE_PACKAGES = ("hil.vehicle", "hil.link")
_CAR_SOURCE_MODULES = ("hil.sweep.car",)

# diverged_at_s: the plant's state left the numbers (the run failed), or the vehicle
# lost the path (hil.simulation.metrics.divergence_verdict; the run keeps its indices)
RESULT_COLUMNS = (*METRIC_KEYS, *PATH_METRIC_KEYS, "diverged_at_s",
                  "traction_frames", "steering_frames", "command_frames",
                  "traction_bits", "steering_bits", "command_bits",
                  "traction_frames_dropped", "steering_frames_dropped")


def _package_dir(name: str) -> Path:
    spec = importlib.util.find_spec(name)
    if spec is None or not spec.submodule_search_locations:
        raise ModuleNotFoundError(name)
    return Path(next(iter(spec.submodule_search_locations)))


def _module_file(name: str) -> Path:
    spec = importlib.util.find_spec(name)
    if spec is None or spec.origin is None:
        raise ModuleNotFoundError(name)
    return Path(spec.origin)


@lru_cache(maxsize=2)
def code_version(engine: str = "offline") -> str:
    """A hash of the sources that decide a run's result on ``engine``: a
    re-run with other code never reuses a stored result, and a worker on
    other code is caught. (A bus run also depends on ``hil.runner`` and
    ``hil.link``; a change there leaves the offline runs' keys alone.) Files
    are named by their package and relative path, so an editable checkout
    and an installed wheel of the same sources give the same version."""
    packages: tuple[str, ...] = _SOURCE_PACKAGES
    modules: tuple[str, ...] = _SOURCE_MODULES
    if engine == "bus":
        packages, modules = packages + _BUS_SOURCE_PACKAGES, modules + _BUS_SOURCE_MODULES
    elif engine == "car":
        packages, modules = packages + _CAR_SOURCE_PACKAGES, modules + _CAR_SOURCE_MODULES
    named: dict[str, Path] = {}
    for pkg in packages:
        root = _package_dir(pkg)
        for path in root.rglob("*.py"):
            if "__pycache__" not in path.parts:
                named[f"{pkg}/{path.relative_to(root).as_posix()}"] = path
    for module in modules:
        named[module] = _module_file(module)
    named["dbc"] = resources.dbc_path()
    digest = hashlib.sha256()
    for name in sorted(named):
        digest.update(name.encode() + b"\0")
        digest.update(named[name].read_bytes() + b"\0")
    return "src-" + digest.hexdigest()[:12]


class CodeVersionMismatch(HilError, RuntimeError):
    pass


def result_columns(engine: str = "offline") -> tuple[str, ...]:
    """The result columns of a run on ``engine``."""
    if engine == "bus":
        from hil.sweep.bus import BUS_RESULT_COLUMNS

        return RESULT_COLUMNS + BUS_RESULT_COLUMNS
    if engine == "car":
        from hil.sweep.car import CAR_RESULT_COLUMNS

        return RESULT_COLUMNS + CAR_RESULT_COLUMNS
    return RESULT_COLUMNS


def _quantiser():
    from hil.common import quantise as q
    from hil.simulation.simulator import Quantiser

    return Quantiser(measurement=q.quantise_measurement, commands=q.quantise_commands)


def run_one(task: Any) -> dict[str, Any]:
    """Run one closed loop; the row of the results table (inputs are added by
    the caller, who has them)."""
    from controller_app.law import make_controller
    from controller_app.law.reference import get_scenario
    from hil.simulation.link import frame_counts
    from hil.simulation.simulator import SimulationDiverged, simulate
    from hil.sweep.busbits import command_bits
    from hil.sweep.kinds import KINDS

    start = time.perf_counter()
    engine = getattr(task, "engine", "offline")
    row: dict[str, Any] = {"run_key": task.key, "status": "ok", "error": "",
                           "code_version": code_version(engine),
                           "worker": f"{socket.gethostname()}:{os.getpid()}"}
    row.update(dict.fromkeys(result_columns(engine)))
    try:
        if row["code_version"] != task.code_version:
            raise CodeVersionMismatch(f"worker runs code {row['code_version']}, the sweep "
                                      f"{task.code_version}: install the same project version")
        if engine == "bus":
            from hil.sweep.bus import run_bus

            run_bus(task, row)
            return row
        if engine == "car":
            from hil.sweep.car import run_car

            run_car(task, row)
            return row
        scenario = get_scenario(task.scenario)
        initial = list(scenario.initial_state)
        initial[2] += task.psi0_offset_rad  # ψ(0) + k·step
        scenario = dataclasses.replace(scenario, initial_state=tuple(initial))
        controller = make_controller(task.controller, **task.overrides.get("law", {}))
        kwargs = {kind.simulate_arg: kind.build(task.controller, task.overrides[name])
                  for name, kind in KINDS.items()
                  if kind.simulate_arg is not None and task.overrides.get(name)}
        try:
            result = simulate(controller, scenario, duration_s=task.duration_s,
                              plant_dt_s=task.plant_dt_s,
                              quantise=_quantiser() if task.quantise else None,
                              controller_name=task.controller, record_internals=False,
                              **kwargs)
        except SimulationDiverged as exc:
            row.update(status="failed", error=f"diverged: {exc}",
                       diverged_at_s=exc.result.diverged_at_s)
            return row
        row.update(result.metrics())
        row["diverged_at_s"] = result.divergence()["diverged_at_s"]
        if result.link_frames is not None:
            sent = {"traction": [f.value for f in result.link_frames if f.command == 0],
                    "steering": [f.value for f in result.link_frames if f.command == 1]}
            counts = frame_counts(result.link_frames)
            row["traction_frames_dropped"] = counts["traction_frames_dropped"]
            row["steering_frames_dropped"] = counts["steering_frames_dropped"]
        else:
            sent = {"traction": result.traction_n[result.traction_sent].tolist(),
                    "steering": result.steering_rad[result.steering_sent].tolist()}
            row["traction_frames_dropped"] = row["steering_frames_dropped"] = 0
        row.update(command_bits(sent, task.bus_bits))
        for key, value in row.items():
            if isinstance(value, float) and not math.isfinite(value):
                row[key] = None
    except Exception as exc:  # noqa: BLE001 - a failed run is a result, never fatal
        row.update(status="failed", error=f"{type(exc).__name__}: {exc}")
    finally:
        row["wall_s"] = time.perf_counter() - start
    return row
