"""The run folder: its files, streaming writers for the nodes, and loaders.

A run folder (``hil run --out DIR``)::

    DIR/bus.log                 every frame (candump -l format; or .blf/.asc by --log-format)
    DIR/samples.csv             controller, per sample: t, state, reference, errors, held T/δ,
                                sent flags, law values, internals (streamed during the run)
    DIR/triggers.csv            controller, per transmitted command: t, command, value sent,
                                law value, inter-event time, counter, kind (trigger|neutral)
    DIR/metrics.json            the indices of (72), same keys as ``hil sim``
    DIR/controller_summary.json frames sent per ID, triggers, rejected, latency percentiles
    DIR/plant_summary.json      frames sent/received per ID, rejected by reason, supervision,
                                timing (period percentiles, overruns)
    DIR/recorder_summary.json   frames recorded per ID
    DIR/faults.json             with --fault/--plant-fault: every fault injected, per node
    DIR/plant_applied.csv       every command the plant applied (t, command, value), streamed
    DIR/run.json                what ran: scenario, controller, mode, bus, time scale, wall time;
                                ``interrupted`` when a signal ended it early
    DIR/*.png                   the figures of ``hil sim`` (hil.simulation.plots) for this run

A chain run (``hil run --car NAME``: controller, vehicle gateway, car emulator)
has the gateway in the plant's place and adds::

    DIR/car_bus.log             the car bus (opendbc bus 0); adas_bus.log: bus 2 if the car has one
    DIR/truth.csv               the car emulator's ground truth at every controller sample
                                (the indices are computed on it)
    DIR/car_truth.csv           processes: the emulator's truth on its own clock, with
                                ``monotonic_s`` (truth.csv is interpolated from it)
    DIR/gateway_summary.json    the gateway: the link's summary, car engagements, the car side
    DIR/car_summary.json        the car emulator's status and the car side's clamp counters
    DIR/car_busload.md/.json    what the car bus carries, per ID

The nodes write through small record objects (:class:`CsvControllerRecord`,
:class:`CsvAppliedRecord`) that stream every row to disk, so memory stays flat
for any run length; :class:`MemoryControllerRecord` is the in-memory fake.
"""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any, Protocol

import numpy as np

SAMPLES = "samples.csv"
TRIGGERS = "triggers.csv"
APPLIED = "plant_applied.csv"
METRICS = "metrics.json"
RUN_INFO = "run.json"
PLANT_SUMMARY = "plant_summary.json"
CONTROLLER_SUMMARY = "controller_summary.json"
RECORDER_SUMMARY = "recorder_summary.json"
FAULTS_SUMMARY = "faults.json"  # what the fault injection did (hil run --fault)
# a chain run (hil run --car)
TRUTH = "truth.csv"
CAR_TRUTH = "car_truth.csv"
TRUTH_COLUMNS = ("t_s", "x_m", "y_m", "psi_rad", "u_mps", "v_mps", "r_radps",
                 "traction_applied_n", "steering_applied_rad", "car_engaged")
GATEWAY_SUMMARY = "gateway_summary.json"
CAR_SUMMARY = "car_summary.json"
CAR_LOGS = {0: "car_bus", 2: "adas_bus"}  # opendbc bus number -> log name (+ .log)
#: files whose presence means a folder holds a run (``--out`` refuses to mix runs)
RUN_MARKERS = (RUN_INFO, METRICS, SAMPLES, TRIGGERS, CONTROLLER_SUMMARY, PLANT_SUMMARY,
               GATEWAY_SUMMARY)

SAMPLE_COLUMNS = ("t_s", "sample", "x_m", "y_m", "psi_rad", "u_mps", "v_mps", "r_radps",
                  "x_d_m", "y_d_m", "vx_d_mps", "vy_d_mps", "ax_d_mps2", "ay_d_mps2",
                  "distance_error_m", "heading_error_rad", "traction_n",
                  "steering_rad", "traction_sent", "steering_sent", "traction_law_n",
                  "steering_law_rad")
TRIGGER_COLUMNS = ("t_s", "command", "value", "law_value", "inter_event_s", "counter", "kind")
APPLIED_COLUMNS = ("t_s", "command", "value")
FLUSH_EVERY = 100  # rows between flushes: a killed process loses at most this many


def jsonable(value: Any) -> Any:
    """``value`` with numpy scalars, paths and non-finite floats made JSON-safe
    (NaN and ±inf become null)."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, (np.floating, float)):
        value = float(value)
        return value if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, Path):
        return str(value)
    return value


def write_json(path: Path, data: Any) -> None:
    path.write_text(json.dumps(jsonable(data), indent=2) + "\n")


def holds_a_run(run_dir: Path) -> bool:
    """True if ``run_dir`` already holds the files of a run."""
    return run_dir.is_dir() and any((run_dir / name).exists() for name in RUN_MARKERS)


class ControllerRecord(Protocol):
    """Where the controller node puts its per-sample rows and trigger events."""

    def sample(self, row: tuple, internals: dict[str, float]) -> None: ...

    def trigger(self, row: tuple) -> None: ...

    def close(self) -> None: ...


class MemoryControllerRecord:
    """Keeps every row in memory: the fake for tests and short runs."""

    def __init__(self) -> None:
        self.samples: list[tuple] = []
        self.internals: list[dict[str, float]] = []
        self.triggers: list[tuple] = []

    def sample(self, row: tuple, internals: dict[str, float]) -> None:
        self.samples.append(row)
        self.internals.append(internals)

    def trigger(self, row: tuple) -> None:
        self.triggers.append(row)

    def close(self) -> None:
        return None


class _CsvStream:
    def __init__(self, path: Path, header: tuple[str, ...] | None) -> None:
        self.path = path
        self._handle = open(path, "w", newline="")
        self._writer = csv.writer(self._handle)
        self._pending = 0
        self.rows = 0
        if header is not None:
            self._writer.writerow(header)

    def write(self, row: list | tuple) -> None:
        self._writer.writerow(row)
        self.rows += 1
        self._pending += 1
        if self._pending >= FLUSH_EVERY:
            self._handle.flush()
            self._pending = 0

    def header(self, names: list[str]) -> None:
        self._writer.writerow(names)

    def close(self) -> None:
        if not self._handle.closed:
            self._handle.close()


class CsvControllerRecord:
    """Streams samples.csv and triggers.csv into ``run_dir``. The internals'
    column names are those of the first sample (the law's names are fixed)."""

    def __init__(self, run_dir: Path) -> None:
        run_dir.mkdir(parents=True, exist_ok=True)
        self._samples = _CsvStream(run_dir / SAMPLES, None)
        self._triggers = _CsvStream(run_dir / TRIGGERS, TRIGGER_COLUMNS)
        self._internal_names: list[str] | None = None

    def sample(self, row: tuple, internals: dict[str, float]) -> None:
        if self._internal_names is None:
            self._internal_names = sorted(internals)
            self._samples.header([*SAMPLE_COLUMNS,
                                  *(f"internal.{name}" for name in self._internal_names)])
        self._samples.write([*(int(v) if isinstance(v, bool) else v for v in row),
                             *(internals.get(name, math.nan) for name in self._internal_names)])

    def trigger(self, row: tuple) -> None:
        self._triggers.write(row)

    def close(self) -> None:
        if self._internal_names is None:  # no sample at all: still a readable file
            self._samples.header(list(SAMPLE_COLUMNS))
            self._internal_names = []
        self._samples.close()
        self._triggers.close()


class CsvAppliedRecord:
    """Streams the plant's applied commands (t, command, value) to a CSV file."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._stream = _CsvStream(path, APPLIED_COLUMNS)

    def __call__(self, t_s: float, command: str, value: float) -> None:
        self._stream.write((t_s, command, value))

    def close(self) -> None:
        self._stream.close()


def load_samples(run_dir: Path, name: str = SAMPLES) -> dict[str, np.ndarray]:
    """samples.csv (or another numeric CSV of the folder) as name -> float array."""
    with open(run_dir / name, newline="") as handle:
        reader = csv.reader(handle)
        header = next(reader)
        rows = [[float(value) for value in row] for row in reader]
    data = np.array(rows, dtype=float).reshape(len(rows), len(header))
    return {name: data[:, i] for i, name in enumerate(header)}


def load_triggers(run_dir: Path) -> list[dict[str, Any]]:
    with open(run_dir / TRIGGERS, newline="") as handle:
        return [{**row, "t_s": float(row["t_s"]), "value": float(row["value"])}
                for row in csv.DictReader(handle)]
