"""One sweep run on the bus: the embedded HIL engine (plant emulator, controller
node and recorder on a private ``virtual`` CAN channel, simulated clock;
:func:`hil.runner.embedded.run_embedded`, then :func:`hil.runner.finalize.finalize_run`)
in a temporary run folder, with the ``link.*`` parameters as fault injection
on the controller's transmit side, command frames only
(:mod:`hil.common.faultbus`):

``link.drop_rate`` P
    ``tx:drop=P@0x0C8,tx:drop=P@0x0C9``: one rule, so one random stream, per
    command (as the offline link model draws per command: one command's
    traffic does not change the other's losses);
``link.delay_s`` D, ``link.jitter_s`` J
    ``tx:delay=D@…``, ``tx:jitter=J@…`` on the same IDs;
``link.seed``
    the fault seed (``hil run --fault-seed``).

Only the run's row comes back; the folder is removed. A run's own virtual
channel (a fresh name per run, ``run_embedded``) keeps concurrent runs in one
process apart, and a Dask worker is a process of its own.

The row has the offline run's columns (indices of ``metrics.json`` on the
state the controller saw, command frames and bits of what the controller
transmitted, ``*_frames_dropped`` = what the injection dropped) and what the
plant's supervision made of it (:data:`BUS_RESULT_COLUMNS`).
"""
from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import math
import tempfile
import threading
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from hil.sweep.busbits import COMMAND_MESSAGES

#: the columns a bus run adds to the offline ones
BUS_RESULT_COLUMNS = (
    "fault_spec",            # the controller's fault injection, canonical text
    "traction_lost_e2e",     # T frames the plant counted lost (E2E counter gaps)
    "steering_lost_e2e",
    "e2e_wrong_sequence",    # command frames refused by the E2E check (counter step > 7)
    "e2e_repeated",          # command frames with a repeated counter (a gap of 16)
    "plant_rejected",        # frames the plant rejected (any reason)
    "commands_applied",      # command frames the plant applied
    "safe_state_entries",    # plant safe-state entries before the controller's stop
    "safe_state_causes",     # their causes, ";"-separated
    "controller_fault",      # the controller's latched fault ("" if none)
)
#: the plant's supervision cause when the controller ends the run as planned
END_OF_RUN_CAUSE = "controller_stopping"
#: the bus engine counts of :data:`BUS_RESULT_COLUMNS` that points aggregate
BUS_AGGREGATED = ("traction_lost_e2e", "steering_lost_e2e", "e2e_wrong_sequence",
                  "e2e_repeated", "plant_rejected", "commands_applied", "safe_state_entries")


def command_ids() -> list[tuple[str, int]]:
    """(command, CAN ID) of the command frames, from the DBC."""
    from hil.sweep.busbits import _codec

    codec = _codec()
    return [(command, codec.frame_id(message)) for command, message, _ in COMMAND_MESSAGES]


def fault_rules(link: Any) -> list[Any]:
    """The :class:`hil.common.faultbus.FaultRule` s that stand for ``link``
    (a :class:`hil.simulation.link.LinkParams`) on the controller's command frames."""
    from hil.common.faultbus import FaultRule, IdRange

    rules = []
    for kind, value in (("drop", link.drop_rate), ("delay", link.delay_s),
                        ("jitter", link.jitter_s)):
        if value > 0:
            rules += [FaultRule(kind, "tx", float(value), IdRange(frame_id, frame_id))
                      for _, frame_id in command_ids()]
    return rules


def fault_spec(link: Any) -> str:
    """The controller's ``--fault`` spec for ``link`` ("" for an ideal link);
    ValueError (one line) if the fault injection refuses it."""
    from hil.common.faultbus import FaultSpec, parse_fault_spec

    text = str(FaultSpec(tuple(fault_rules(link))))
    parse_fault_spec(text)  # the injection's own checks (e.g. delays up to 10 s)
    return text


@contextlib.contextmanager
def perturbed_scenario(name: str, psi0_offset_rad: float) -> Iterator[str]:
    """A scenario name that ``hil.runner.setup.prepare`` resolves to ``name`` with
    ψ(0) + ``psi0_offset_rad``; the name itself for 0.

    The embedded engine takes the initial state from the scenario only, so
    the perturbed copy is registered in ``controller_app.law.reference.SCENARIOS``
    for the run, under a name of its own, and removed after it."""
    if psi0_offset_rad == 0.0:
        yield name
        return
    from controller_app.law import reference

    base = reference.get_scenario(name)
    initial = list(base.initial_state)
    initial[2] += psi0_offset_rad  # ψ(0) + k·step, as the offline run
    # one key per call: two runs of one offset in two threads never share an entry
    key = f"{name}@psi0{psi0_offset_rad:+.17g}#{uuid.uuid4().hex[:12]}"
    reference.SCENARIOS[key] = dataclasses.replace(base, name=base.name,
                                                   initial_state=tuple(initial))
    try:
        yield key
    finally:
        reference.SCENARIOS.pop(key, None)


#: the packages of the nodes a bus run builds
NODE_LOGGERS = ("controller_app", "plant_emulator", "link", "hil.common", "runner")


@contextlib.contextmanager
def quiet_nodes() -> Iterator[None]:
    """The nodes' warnings of a run kept out of the sweep's terminal (each run
    logs the planned safe state at its end, the clamped first commands): what
    the sweep reports is counted in the row. Shown when the root logger is at
    INFO or below (``hil -v sweep``)."""
    if logging.getLogger().getEffectiveLevel() <= logging.INFO:
        yield
        return
    with _QUIET["lock"]:  # counted: runs in several threads restore the levels once
        if _QUIET["users"] == 0:
            _QUIET["levels"] = [(lg, lg.level) for lg in map(logging.getLogger, NODE_LOGGERS)]
            for lg, _ in _QUIET["levels"]:
                lg.setLevel(logging.ERROR)
        _QUIET["users"] += 1
    try:
        yield
    finally:
        with _QUIET["lock"]:
            _QUIET["users"] -= 1
            if _QUIET["users"] == 0:
                for lg, level in _QUIET["levels"]:
                    lg.setLevel(level)


_QUIET: dict[str, Any] = {"lock": threading.Lock(), "users": 0, "levels": []}


def _read(run_dir: Path, name: str) -> dict[str, Any]:
    path = run_dir / name
    return json.loads(path.read_text()) if path.exists() else {}


def supervision_columns(plant: dict[str, Any], controller: dict[str, Any]) -> dict[str, Any]:
    """The plant's view of the command stream, from the run's summaries."""
    validity = plant.get("validity", {})
    traction = validity.get("TractionCommand", {})
    steering = validity.get("SteeringCommand", {})
    counts = [traction.get("counts", {}), steering.get("counts", {})]
    safe = [row for row in plant.get("supervision", {}).get("transitions", [])
            if row[1] == "safe" and row[2] != END_OF_RUN_CAUSE]
    applied = plant.get("applied_commands", {})
    return {
        "traction_lost_e2e": traction.get("lost_frames", 0),
        "steering_lost_e2e": steering.get("lost_frames", 0),
        "e2e_wrong_sequence": sum(c.get("wrongsequence", 0) for c in counts),
        "e2e_repeated": sum(c.get("repeated", 0) for c in counts),
        "plant_rejected": plant.get("rejected_total", 0),
        "commands_applied": sum(applied.values()),
        "safe_state_entries": len(safe),
        "safe_state_causes": ";".join(f"{row[2]}@{row[0]:.3f}s" for row in safe),
        "controller_fault": controller.get("fault") or "",
    }


def dropped_by_command(faults: dict[str, Any], rules: list[Any]) -> dict[str, int]:
    """``{traction,steering}_frames_dropped``: what the drop rules fired."""
    fired = {entry["rule"]: entry["fired"]
             for entry in faults.get("controller", {}).get("rules", [])}
    out = {"traction_frames_dropped": 0, "steering_frames_dropped": 0}
    by_id = {frame_id: command for command, frame_id in command_ids()}
    for rule in rules:
        if rule.kind == "drop":
            out[f"{by_id[rule.ids.low]}_frames_dropped"] += fired.get(str(rule), 0)
    return out


def run_bus(task: Any, row: dict[str, Any]) -> None:
    """Run ``task`` on the bus and fill ``row`` (status, indices, bus columns)."""
    from hil.common.runfolder import (
        CONTROLLER_SUMMARY,
        FAULTS_SUMMARY,
        PLANT_SUMMARY,
        load_triggers,
    )
    from hil.runner.embedded import run_embedded
    from hil.runner.finalize import finalize_run
    from hil.runner.options import RunOptions
    from hil.sweep.busbits import command_bits
    from hil.sweep.kinds import KINDS

    link = KINDS["link"].build(task.controller, task.overrides.get("link", {}))
    rules = fault_rules(link)
    spec = fault_spec(link)
    row["fault_spec"] = spec
    with tempfile.TemporaryDirectory(prefix="hil-sweep-bus-") as tmp, quiet_nodes(), \
            perturbed_scenario(task.scenario, task.psi0_offset_rad) as scenario:
        run_dir = Path(tmp) / "run"
        options = RunOptions(
            scenario=scenario, controller=task.controller, run_dir=run_dir,
            duration_s=task.duration_s,
            controller_overrides=dict(task.overrides.get("law", {})),
            plant_overrides={"step_s": task.plant_dt_s},
            controller_fault=spec or None, fault_seed=link.seed)
        info = run_embedded(options)
        metrics = finalize_run(run_dir, info, plots=False)
        plant = _read(run_dir, PLANT_SUMMARY)
        controller = _read(run_dir, CONTROLLER_SUMMARY)
        faults = _read(run_dir, FAULTS_SUMMARY)
        sent: dict[str, list[float]] = {"traction": [], "steering": []}
        for trigger in load_triggers(run_dir):
            if trigger["kind"] == "trigger":  # TST's frames (not the stop's neutral one)
                sent[trigger["command"]].append(trigger["value"])
    row.update(supervision_columns(plant, controller))
    row.update(dropped_by_command(faults, rules))
    row.update(command_bits(sent, task.bus_bits))
    if "error" in metrics:
        row.update(status="failed", error=f"no indices: {metrics['error']}")
        return
    from hil.simulation.metrics import METRIC_KEYS, PATH_METRIC_KEYS

    row.update({key: metrics.get(key) for key in (*METRIC_KEYS, *PATH_METRIC_KEYS)})
    row["diverged_at_s"] = metrics.get("diverged_at_s")  # lost the path (the verdict)
    if row["controller_fault"]:
        row.update(status="failed", error=f"controller fault {row['controller_fault']} at "
                                          f"t={controller.get('fault_at_s')} s")
    for key, value in row.items():
        if isinstance(value, float) and not math.isfinite(value):
            row[key] = None
