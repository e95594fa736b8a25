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
    DIR/reference_retimed.csv   a law that re-times the scenario's path (a reference governor)
                                writes its timing here: t_s, x_m, y_m, vx_mps, vy_mps
                                (ax_mps2, ay_mps2 optional); metrics.json then has the
                                tracking indices against it too (``*_retimed_*``)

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
    DIR/car_commands.csv        the car side, every 10 ms cycle (streamed): the link's held
                                T, δ, the port's request, what its frames carried (held
                                between frames), whether it clamped (``CarCommandSample``);
                                ``now_s`` on the gateway's clock (and ``monotonic_s`` as
                                processes); :func:`load_car_commands` adds scenario time
    DIR/car_path.png, car_commands.png, car_errors.png
                                the car segment: truth, estimate and reference paths; the
                                commands as the law asked, as the link held them, as the
                                port sent them (clamps marked) and as the car applied them;
                                the path-frame errors on the truth

The nodes write through small record objects (:class:`CsvControllerRecord`,
:class:`CsvAppliedRecord`) that stream every row to disk, so memory stays flat
for any run length; :class:`MemoryControllerRecord` is the in-memory fake.
"""
from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterator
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
CAR_COMMANDS = "car_commands.csv"
CAR_COMMAND_COLUMNS = ("now_s", "engaged", "traction_held_n", "steering_held_rad",
                       "accel_request_mps2", "accel_sent_mps2", "accel_frame", "accel_clamped",
                       "steering_request", "steering_sent", "steering_frame",
                       "steering_clamped", "traction_sent_n", "steering_sent_rad")
# a law's re-timed reference (a reference governor), and what a run folder may hold of it
RETIMED_REFERENCE = "reference_retimed.csv"
REFERENCE_COLUMNS = ("t_s", "x_m", "y_m", "vx_mps", "vy_mps", "ax_mps2", "ay_mps2")
_SHORT_REFERENCE_COLUMNS = ("t", "x", "y", "vx", "vy", "ax", "ay")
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


#: the folder kinds the commands write: what marks each
SWEEP_MARKERS = ("journal", "runs.jsonl", "spec.json")
HIL_RUN_MARKERS = (RUN_INFO, CONTROLLER_SUMMARY, PLANT_SUMMARY, GATEWAY_SUMMARY)


def folder_kind(path: Path) -> str | None:
    """What ``path`` holds: "hil sweep", "hil run", "hil sim" (a metrics.json
    alone), or None (nothing of ours: an empty or new folder)."""
    path = Path(path)
    if not path.is_dir():
        return None
    if any((path / name).exists() for name in SWEEP_MARKERS):
        return "hil sweep"
    if any((path / name).exists() for name in HIL_RUN_MARKERS):
        return "hil run"
    if (path / METRICS).exists():
        return "hil sim"
    return None


def refuse_other_kind(path: Path, kind: str, option: str = "--out") -> None:
    """UsageError (one line) when ``path`` holds a folder of another command."""
    from hil.common.errors import UsageError

    found = folder_kind(path)
    if found is not None and found != kind:
        raise UsageError(f"{option} {path} holds a {found} folder: {kind} writes nothing "
                         "into it; choose another folder")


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


def count_lines(path: Path) -> int:
    """Lines of a text file (a last line without its newline counts), by a pass
    over its bytes."""
    lines = 0
    last = b"\n"
    with open(path, "rb") as raw:
        for block in iter(lambda: raw.read(1 << 20), b""):
            lines += block.count(b"\n")
            last = block[-1:]
    return lines + (last != b"\n")


CHUNK_ROWS = 4096  # rows of a CSV parsed at a time by iter_csv_chunks


def iter_csv_chunks(path: Path, rows: int = CHUNK_ROWS
                    ) -> tuple[list[str], Iterator[np.ndarray]]:
    """(header, chunks) of a numeric CSV: ``chunks`` yields (k, columns) float64
    arrays of at most ``rows`` rows, in order, parsed as :func:`load_samples`
    parses (``float`` of each cell: the same numbers); a row of another width,
    or a cell that is not a number, raises ValueError naming the line."""
    handle = open(path, newline="")
    reader = csv.reader(handle)
    try:
        header = next(reader)
    except StopIteration:
        handle.close()
        raise ValueError(f"{path}: empty (no header)") from None

    def chunks():
        width = len(header)
        block = np.empty((rows, width), dtype=float)
        count = 0
        try:
            for row in reader:
                if len(row) != width:
                    raise ValueError(f"{path}:{reader.line_num}: {len(row)} values, the header "
                                     f"has {width}")
                block[count] = [float(value) for value in row]
                count += 1
                if count == rows:
                    yield block
                    block = np.empty((rows, width), dtype=float)
                    count = 0
            if count:
                yield block[:count]
        finally:
            handle.close()

    return header, chunks()


def load_samples(run_dir: Path, name: str = SAMPLES) -> dict[str, np.ndarray]:
    """samples.csv (or another numeric CSV of the folder) as name -> float array.

    Read straight into one float64 array sized by a first pass over the file's
    newlines: 8 bytes a value and no copy, not the ~40 bytes of a list of
    Python floats (a 600 s run's samples.csv was +130 MB as lists). What reads a
    whole run after it (finalize, the figures) streams it instead
    (:func:`iter_csv_chunks`, :mod:`hil.runner.runscan`)."""
    path = run_dir / name
    lines = count_lines(path)
    with open(path, newline="") as handle:
        reader = csv.reader(handle)
        header = next(reader)
        data = np.empty((max(lines, 1), len(header)), dtype=float)
        count = 0
        for row in reader:
            data[count] = [float(value) for value in row]
            count += 1
    data = data[:count]
    return {name: data[:, i] for i, name in enumerate(header)}


def log_time_offset_of(run_dir: Path) -> float | None:
    """The epoch offset of the run folder's bus logs (run.json
    ``log_time_offset_s``: log timestamp = offset + the run's simulated time),
    or None (a run on the wall clock, or a folder from before the offset). A
    folder without run.json (an engine run without finalize) has it in its
    recorder_summary.json."""
    def number(value: Any) -> float | None:
        return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) \
            else None

    for name, key in ((RUN_INFO, "log_time_offset_s"), (RECORDER_SUMMARY, "time_offset_s")):
        try:
            doc = json.loads((Path(run_dir) / name).read_text())
        except (OSError, ValueError):
            continue
        if isinstance(doc, dict) and key in doc:
            return number(doc[key]) or None
        if name == RECORDER_SUMMARY and isinstance(doc, dict):  # a chain: one per log
            values = [number(v.get(key)) for v in doc.values() if isinstance(v, dict)]
            return next((v for v in values if v), None)
    return None


def load_triggers(run_dir: Path) -> list[dict[str, Any]]:
    with open(run_dir / TRIGGERS, newline="") as handle:
        return [{**row, "t_s": float(row["t_s"]), "value": float(row["value"])}
                for row in csv.DictReader(handle)]


class CsvCarCommandRecord:
    """Streams ``car_commands.csv``: one row per car-side cycle, ``now_s`` and a
    :class:`hil.vehicle.carside.CarCommandSample` (and ``monotonic_s`` when the
    gateway runs as a process on its own clock)."""

    def __init__(self, path: Path, monotonic: bool = False) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.monotonic = monotonic
        self._stream = _CsvStream(path, CAR_COMMAND_COLUMNS + (("monotonic_s",) if monotonic
                                                               else ()))

    def write(self, now_s: float, sample: tuple, monotonic_s: float | None = None) -> None:
        row = (now_s, *sample)
        self._stream.write(row + ((monotonic_s,) if self.monotonic else ()))

    def close(self) -> None:
        self._stream.close()


def load_car_commands(run_dir: Path, time_scale: float = 1.0) -> dict[str, np.ndarray]:
    """``car_commands.csv`` with ``t_s`` added: the scenario time of each cycle
    on the controller's clock (``t = now − first_sample_now_s`` embedded; from
    ``monotonic_s`` as :func:`hil.runner.chain.align_truth` does for processes,
    ``t = (monotonic − origin) · time_scale − first_sample_now_s``, ``time_scale``
    the run's). ValueError if the controller never took a sample (no time origin)."""
    data = load_samples(run_dir, CAR_COMMANDS)
    summary = json.loads((run_dir / CONTROLLER_SUMMARY).read_text())
    first = summary.get("first_sample_now_s")
    if first is None:
        raise ValueError(f"{run_dir / CONTROLLER_SUMMARY}: the controller took no sample "
                         f"(no time origin for {CAR_COMMANDS})")
    if "monotonic_s" in data:
        origin = summary.get("clock_origin_monotonic_s")
        if origin is None:
            raise ValueError(f"{run_dir / CONTROLLER_SUMMARY}: no clock_origin_monotonic_s "
                             f"to align {CAR_COMMANDS}")
        data["t_s"] = (data["monotonic_s"] - origin) * time_scale - first
    else:
        data["t_s"] = data["now_s"] - first
    return data


class CsvReferenceRecord:
    """Streams a reference (``reference_retimed.csv``): t and the six values of
    :class:`controller_app.law.types.Reference` per row."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._stream = _CsvStream(path, REFERENCE_COLUMNS)

    def write(self, t_s: float, reference: tuple) -> None:
        self._stream.write((t_s, *tuple(reference)[:6]))

    def close(self) -> None:
        self._stream.close()


def load_reference_table(path: Path) -> dict[str, np.ndarray]:
    """A reference as a table (t_s, x_m, y_m and, if present, vx_mps, vy_mps,
    ax_mps2, ay_mps2) from a CSV whose header is a prefix of
    :data:`REFERENCE_COLUMNS` of 3, 5 or 7 columns, or the same names short
    (``t,x,y[,vx,vy[,ax,ay]]``). ValueError, naming the file and line, for a
    wrong header, a short or non-numeric row, NaN/inf, fewer than 2 rows or a
    time that does not increase (:func:`iter_reference_rows`)."""
    blocks = list(iter_reference_rows(path))
    data = np.concatenate(blocks)
    width = data.shape[1]
    return {name: data[:, i] for i, name in enumerate(REFERENCE_COLUMNS[:width])}


def iter_reference_rows(path: Path, rows: int = CHUNK_ROWS) -> Iterator[np.ndarray]:
    """The rows of a reference CSV (:func:`load_reference_table`) as (k, width)
    float arrays of at most ``rows`` rows, checked as they are read; what can
    only be said at the end (fewer than 2 rows, the first time that does not
    increase: reported after the rows' own errors, as one reads the whole
    file) is raised after the last block. A streamed reader (the re-timed
    reference beside a long run's samples) reads it in one pass this way."""
    with open(path, newline="") as handle:
        reader = csv.reader(handle)
        header_row = next(reader, None)
        if header_row is None:
            raise ValueError(f"{path}: empty (expected a header t_s,x_m,y_m[,vx_mps,vy_mps])")
        header = [cell.strip().lower() for cell in header_row]
        width = len(header)
        if width not in (3, 5, 7) or header not in (list(REFERENCE_COLUMNS[:width]),
                                                    list(_SHORT_REFERENCE_COLUMNS[:width])):
            raise ValueError(f"{path}:1: header must be t_s,x_m,y_m[,vx_mps,vy_mps[,ax_mps2,"
                             f"ay_mps2]] (or t,x,y[,vx,vy[,ax,ay]]), got {','.join(header_row)!r}")
        block: list[list[float]] = []
        count = 0
        last_t: Any = None
        first_bad: tuple[int, Any, Any] | None = None  # (data row index, t, previous t)
        for lineno, row in enumerate(reader, start=2):
            if not row:
                continue
            if len(row) != width:
                raise ValueError(f"{path}:{lineno}: expected {width} columns, got {len(row)}")
            try:
                numbers = [float(cell) for cell in row]
            except ValueError:
                raise ValueError(f"{path}:{lineno}: non-numeric value in {row!r}") from None
            if not all(math.isfinite(v) for v in numbers):
                raise ValueError(f"{path}:{lineno}: NaN or infinite value in {row!r}")
            if first_bad is None and last_t is not None and not numbers[0] - last_t > 0.0:
                first_bad = (count, np.float64(numbers[0]), np.float64(last_t))
            last_t = numbers[0]
            block.append(numbers)
            count += 1
            if len(block) == rows:
                if first_bad is None:
                    yield np.array(block, dtype=float)
                block = []
        if count < 2:
            raise ValueError(f"{path}: need at least 2 rows, got {count}")
        if first_bad is not None:
            index, t, before = first_bad
            raise ValueError(f"{path}:{index + 2}: t must increase ({t} after {before})")
        if block:
            yield np.array(block, dtype=float)
