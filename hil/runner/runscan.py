"""One streamed pass over a run folder after the run: the indices, the verdict
and the figures' data, in memory that does not grow with the run's length.

``samples.csv`` (and, for a chain run, ``truth.csv`` row for row, and the
re-timed reference) is read in chunks of :func:`chunk_rows` rows. Every
chunk gives the per-sample terms of the indices, by the whole-array
functions' own expressions, to :class:`hil.simulation.streamed.StreamedIndices`
(the same numbers: ``tests/integration/test_streamed_finalize.py``), and the
figures their curves:

* a curve against time (:class:`SeriesDecimator`): the run is cut into
  :data:`FIGURE_BUCKETS` buckets of consecutive samples (two or more per
  pixel column of any figure's axes); of each bucket the curve keeps the
  samples of its first, last, smallest and largest value: the line through
  them covers, column by column, what the line through every sample covers
  (every spike, every extreme, at its true time), and is drawn through
  nothing that is not a sample. A run of up to FIGURE_BUCKETS samples keeps
  them all. The axis limits some figures take from quantiles of their data
  (0.5-99.5 %, against a start-up spike) are taken on evenly spaced samples
  (:data:`UNIFORM_PER_BUCKET` a bucket), which the extremes do not bias;
* a path in x-y (:class:`PathDecimator`): within a cell of a grid about two a
  pixel, laps over cells already joined lift the pen: bounded by the area the
  path covers, not by its length;
* the inputs figure's 5 s zoom, with its trigger dots: every sample of the
  first 25 s and of 55-60 s;
* what is not a curve is kept exactly: the trigger instants (the inter-event
  figure: 8 bytes a transmission), the divergence verdict (metrics.json's),
  the clamp counts.

``car_commands.csv`` (its own time base) is read the same way
(:func:`scan_car_commands`): its curves, the first clamped cycle of each
bucket (the clamp ticks) and the exact counts.
"""
from __future__ import annotations

import json
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hil.common.runfolder import (
    CAR_COMMANDS,
    CONTROLLER_SUMMARY,
    REFERENCE_COLUMNS,
    SAMPLES,
    TRUTH,
    count_lines,
    iter_csv_chunks,
    iter_reference_rows,
    load_reference_table,
)
from hil.simulation.metrics import (
    path_frame_errors,
    reference_table_columns,
    tracking_errors,
    wrap_angle,
)
from hil.simulation.streamed import (
    RowCountChanged,
    StreamedIndices,
    TangentFill,
    first_defined_tangent,
)

STATE_NAMES = ("x_m", "y_m", "psi_rad", "u_mps", "v_mps", "r_radps")
REFERENCE_NAMES = ("x_d_m", "y_d_m", "vx_d_mps", "vy_d_mps", "ax_d_mps2", "ay_d_mps2")
FIGURE_BUCKETS = 2048  # buckets of consecutive samples a figure's series is cut into
UNIFORM_PER_BUCKET = 4  # evenly spaced samples kept of each bucket
BASE_CHUNK_ROWS = 4096
#: the internals the figures draw (plots.py: NN approximation and weight norms)
PLOTTED_INTERNALS = ("nn_approx_fu", "nn_approx_fr", "nn_weight_norm_u", "nn_weight_norm_r")
ALWAYS_KEPT_S = ((-math.inf, 25.0), (55.0, 60.0))  # the inputs figure's zoom windows [s]
PATH_CELLS = 1024  # cells across a path's extent (PathDecimator): 2-4 a pixel of its axes


def chunk_rows(rows: int, buckets: int = FIGURE_BUCKETS) -> int:
    """Rows a chunk: whole buckets of the figures' decimation, about 4096."""
    size = bucket_size(rows, buckets)
    return size * max(1, -(-BASE_CHUNK_ROWS // size))


def bucket_size(rows: int, buckets: int = FIGURE_BUCKETS) -> int:
    return max(1, -(-rows // buckets))


class SeriesDecimator:
    """Curves of a long series for a figure (module docstring): of each bucket of
    consecutive samples, per curve, its first and last sample and those of its
    minimum and maximum (at most 4 points, in time order: a line through them
    covers, column by column, what the line through every sample covers), and
    the evenly spaced samples its axis limits' quantiles are taken on. Fed
    chunks that start on a bucket boundary (:func:`chunk_rows`)."""

    def __init__(self, rows: int, buckets: int = FIGURE_BUCKETS,
                 uniform: int = UNIFORM_PER_BUCKET) -> None:
        self.size = bucket_size(rows, buckets)
        self.uniform = np.array(sorted({(k * self.size) // uniform for k in range(uniform)}))
        self._t: dict[str, list[np.ndarray]] = {}
        self._v: dict[str, list[np.ndarray]] = {}
        self._sample: dict[str, list[np.ndarray]] = {}
        self.points = 0

    def add(self, first_row: int, t: np.ndarray, curves: dict[str, np.ndarray]) -> None:
        m = t.size
        if m == 0:
            return
        if first_row % self.size:
            raise ValueError("SeriesDecimator: a chunk must start on a bucket boundary")
        size = self.size
        buckets = -(-m // size)
        base = np.arange(buckets) * size
        last = np.minimum(base + size - 1, m - 1)
        evenly = np.isin(np.arange(m) % size, self.uniform)
        for name, values in curves.items():
            values = np.asarray(values, dtype=float)
            padded = np.full(buckets * size, np.nan)
            padded[:m] = values
            grid = padded.reshape(buckets, size)
            nan = np.isnan(grid)
            low = base + np.argmin(np.where(nan, np.inf, grid), axis=1)
            high = base + np.argmax(np.where(nan, -np.inf, grid), axis=1)
            keep = np.unique(np.concatenate((base, last, low, high)))
            self._t.setdefault(name, []).append(t[keep])
            self._v.setdefault(name, []).append(values[keep])
            self._sample.setdefault(name, []).append(values[evenly])
            self.points += keep.size

    def lines(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        return {name: (np.concatenate(self._t[name]), np.concatenate(self._v[name]))
                for name in self._t}

    def samples(self) -> dict[str, np.ndarray]:
        return {name: np.concatenate(parts) for name, parts in self._sample.items()}


class PathDecimator:
    """A path in x-y for a figure, in memory bounded by the area it covers, not
    by its length: the plane is cut into square cells, :data:`PATH_CELLS` across
    the path's extent so far (about two a pixel of a figure's axes); a sample
    that enters a new cell is a vertex, unless the step from the last cell to
    this one was drawn already (a lap over the same cells): then the pen is
    lifted (NaN) until a step not drawn yet. The line drawn passes within a
    cell's diagonal of every sample. When the extent outgrows the grid, the
    cells double (and the steps drawn are counted again on the coarser grid)."""

    def __init__(self, cells: int = 0) -> None:
        self.cells = cells or PATH_CELLS
        self._c: float | None = None  # cell size [m]
        self._origin = (0.0, 0.0)
        self._box: list[float] | None = None  # x min, x max, y min, y max
        self._drawn: set[tuple[int, int]] = set()
        self._vertices: list[tuple[float, float]] = []
        self._cell: int | None = None
        self._last: tuple[float, float] | None = None
        self._pen = False
        self.start: tuple[float, float] | None = None

    def _key(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        c = self._c
        assert c is not None, "add() sets the cell size with the first samples"
        ix = np.floor((x - self._origin[0]) / c).astype(np.int64)
        iy = np.floor((y - self._origin[1]) / c).astype(np.int64)
        return (ix + (1 << 30)) * (1 << 31) + (iy + (1 << 30))

    def add(self, x: np.ndarray, y: np.ndarray) -> None:
        finite = np.isfinite(x) & np.isfinite(y)
        x, y = np.asarray(x, dtype=float)[finite], np.asarray(y, dtype=float)[finite]
        if x.size == 0:
            return
        box = [float(x.min()), float(x.max()), float(y.min()), float(y.max())]
        if self._box is None:
            self._box = box
            self._origin = (box[0], box[2])
            self._c = max(box[1] - box[0], box[3] - box[2], 1.0) / self.cells
            self.start = (float(x[0]), float(y[0]))
        else:
            old = self._box
            self._box = [min(old[0], box[0]), max(old[1], box[1]),
                         min(old[2], box[2]), max(old[3], box[3])]
        extent = max(self._box[1] - self._box[0], self._box[3] - self._box[2])
        c = self._c
        assert c is not None, "set with the first samples"
        if extent > 2 * self.cells * c:
            while extent > self.cells * c:
                c *= 2.0
            self._c = c
            self._recount()
        keys = self._key(x, y)
        previous = np.concatenate(([self._cell if self._cell is not None else -1], keys[:-1]))
        entries = np.flatnonzero(keys != previous)
        drawn, vertices = self._drawn, self._vertices
        cell, pen, last = self._cell, self._pen, self._last
        for i, key in zip(entries.tolist(), keys[entries].tolist()):
            point = (float(x[i]), float(y[i]))
            if cell is None:
                vertices.append(point)
                pen = True
            else:
                step = (cell, key) if cell < key else (key, cell)
                if step in drawn:
                    if pen:
                        vertices.append((math.nan, math.nan))
                        pen = False
                else:
                    drawn.add(step)
                    if not pen:
                        assert last is not None, "a current cell has its last sample"
                        vertices.append(last)
                        pen = True
                    vertices.append(point)
            cell, last = key, point
        self._cell, self._pen = cell, pen
        self._last = (float(x[-1]), float(y[-1]))  # the latest sample, in the current cell

    def _recount(self) -> None:
        """The steps drawn, on the coarser grid."""
        self._drawn = set()
        points = np.array(self._vertices, dtype=float).reshape(-1, 2)
        if points.size:
            keys = self._key(points[:, 0], points[:, 1])
            broken = ~np.isfinite(points[:, 0])
            for a, b, gap_a, gap_b in zip(keys[:-1].tolist(), keys[1:].tolist(),
                                          broken[:-1].tolist(), broken[1:].tolist()):
                if not (gap_a or gap_b) and a != b:
                    self._drawn.add((a, b) if a < b else (b, a))
        if self._last is not None:
            self._cell = int(self._key(np.array([self._last[0]]), np.array([self._last[1]]))[0])

    def path(self) -> tuple[np.ndarray, np.ndarray]:
        """(x, y), NaN where the pen is lifted; the line ends at the last sample."""
        points = list(self._vertices)
        if self._pen and points and self._last is not None and points[-1] != self._last:
            points.append(self._last)
        data = np.array(points, dtype=float).reshape(-1, 2)
        return data[:, 0], data[:, 1]


# --------------------------------------------------------------- the re-timed reference


class ReferenceStream:
    """A re-timed reference at the samples' times, chunk by chunk, the values
    :func:`hil.simulation.metrics.reference_samples` gives: a callable called at
    every sample; a table in memory interpolated as it is; a CSV file of all
    seven columns (a law's ``reference_retimed.csv``) read alongside the
    samples, the rows around each chunk's times at a time (np.interp gives the
    same numbers from the rows that bracket a time); a CSV without the
    derivatives is read whole (they are its central differences)."""

    def __init__(self, source: Any) -> None:
        self.callable = callable(source) and not isinstance(source, (str, Path))
        self.path: Path | None = None
        self.table: dict[str, Any] | None = None  # "t": times, "columns": (x, y, vx, ...)
        if self.callable:
            self.source = source
        elif isinstance(source, (str, Path)):
            path = Path(source)
            width = _reference_width(path)
            if width == len(REFERENCE_COLUMNS):
                self.path = path
            else:
                self._set_table(load_reference_table(path))
        else:
            self._set_table(source)
        self._rows: Iterator[np.ndarray] | None = None
        self._buffer = np.zeros((0, len(REFERENCE_COLUMNS)))
        self._eof = False
        self._last_t_min = -math.inf

    def _set_table(self, reference: Any) -> None:
        table_t, columns = reference_table_columns(reference)
        self.table = {"t": table_t, "columns": columns}

    def at(self, t: np.ndarray) -> tuple[np.ndarray, bool]:
        """((m, 6) x_d, y_d, ẋ_d, ẏ_d, ẍ_d, ÿ_d at ``t``, all finite)."""
        if self.callable:
            out = np.array([tuple(self.source(float(tk)))[:6] for tk in t], dtype=float)
            return out.reshape(t.size, 6), True
        if self.table is not None:
            columns = [np.interp(t, self.table["t"], c) for c in self.table["columns"]]
        else:
            table = self._rows_for(t)
            columns = [np.interp(t, table[:, 0], table[:, k]) for k in range(1, 7)]
        out = np.column_stack(columns)
        return out, bool(np.all(np.isfinite(out)))

    def _rows_for(self, t: np.ndarray) -> np.ndarray:
        """The file's rows from the last at or before min(t) to the first at or
        after max(t) (or its ends)."""
        if self._rows is None:
            assert self.path is not None, "a file reference has its path"
            self._rows = iter_reference_rows(self.path)
        t_min, t_max = float(np.min(t)), float(np.max(t))
        if t_min < self._last_t_min:
            raise _TimeWentBack()
        self._last_t_min = t_min
        buffer = self._buffer
        while not self._eof and (buffer.shape[0] == 0 or buffer[-1, 0] < t_max):
            block = next(self._rows, None)
            if block is None:
                self._eof = True
            else:
                buffer = np.concatenate((buffer, block))
        first = max(int(np.searchsorted(buffer[:, 0], t_min, side="right")) - 1, 0)
        self._buffer = buffer = buffer[first:]
        return buffer


class _TimeWentBack(Exception):
    """The samples' time decreased: a file reference cannot be read alongside."""


def _reference_width(path: Path) -> int:
    with open(path, newline="") as handle:
        first = handle.readline()
    return len(first.split(",")) if first.strip() else 0


# ---------------------------------------------------------------------- the scan


@dataclass
class RunScan:
    """What :func:`scan_run` found."""

    rows: int
    indices: StreamedIndices | None = None
    lines: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)  # curves
    samples: dict[str, np.ndarray] = field(default_factory=dict)  # evenly spaced, by curve
    paths: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)  # x-y
    zoom: dict[str, np.ndarray] = field(default_factory=dict)  # every sample of the zooms
    triggers: dict[str, np.ndarray] = field(default_factory=dict)  # command -> instants
    start: tuple[float, float] | None = None  # the vehicle's first position
    end_s: float | None = None  # the last sample's time
    chain: bool = False
    retimed: bool = False
    last_weight: float = 0.0
    internals: tuple[str, ...] = ()  # the internal.* columns the figures draw


def _chunks(run_dir: Path, rows: int, chain: bool) -> Iterator[tuple[list[str], np.ndarray,
                                                                     list[str] | None,
                                                                     np.ndarray | None]]:
    per = chunk_rows(rows)
    header, samples = iter_csv_chunks(run_dir / SAMPLES, per)
    truth_header, truth = (iter_csv_chunks(run_dir / TRUTH, per) if chain else (None, None))
    for block in samples:
        truth_block = None
        if truth is not None:
            truth_block = next(truth, None)
            if truth_block is None or truth_block.shape[0] != block.shape[0]:
                raise ValueError(f"{run_dir / TRUTH}: not one row per row of "
                                 f"{run_dir / SAMPLES}")
        yield header, block, truth_header, truth_block
    if truth is not None and next(truth, None) is not None:
        raise ValueError(f"{run_dir / TRUTH}: more rows than {run_dir / SAMPLES}")


def _lookahead(items: Iterator[Any]) -> Iterator[tuple[Any, Any]]:
    current = next(items, None)
    while current is not None:
        following = next(items, None)
        yield current, following
        current = following


def scan_run(run_dir: Path, retimed: Any = None, law_compute_s: float | None = None,
             indices: bool = True, figures: bool = True, params: Any = None) -> RunScan:
    """One pass over the run folder (module docstring). ``retimed``: a re-timed
    reference (callable, table, or a CSV path); ``indices``/``figures``: what
    to gather. ValueError for a file that does not read (named)."""
    run_dir = Path(run_dir)
    rows = max(count_lines(run_dir / SAMPLES) - 1, 0)
    while True:
        try:
            return _scan(run_dir, rows, retimed, law_compute_s, indices, figures, params)
        except RowCountChanged as changed:  # another count than the file's lines said
            rows = changed.rows
        except _TimeWentBack:  # a file reference beside samples whose time goes back
            retimed = load_reference_table(Path(retimed))


def _scan(run_dir: Path, rows: int, retimed: Any, law_compute_s: float | None,
          want_indices: bool, want_figures: bool, params: Any) -> RunScan:
    chain = (run_dir / TRUTH).exists()
    scan = RunScan(rows=rows, chain=chain, retimed=retimed is not None)
    reference = ReferenceStream(retimed) if retimed is not None else None
    if want_indices:
        scan.indices = StreamedIndices(
            rows, retimed=reference is not None, applied=chain, estimator=chain,
            ct_s=law_compute_s if law_compute_s is not None else float("nan"))
    series = SeriesDecimator(rows) if want_figures else None
    paths: dict[str, PathDecimator] = {}
    zoom: dict[str, list[np.ndarray]] = {}
    triggers: dict[str, list[np.ndarray]] = {"traction": [], "steering": []}
    # θ_d before the first defined tangent: the first defined one (a first look)
    first_theta, first_r_theta = _first_tangents(run_dir, rows, retimed)
    fill, r_fill = TangentFill(first_theta), TangentFill(first_r_theta)
    previous: dict[str, float] | None = None  # the last row of the chunk before
    first_row = 0
    count = 0
    internals: tuple[str, ...] = ()
    for (header, block, truth_header, truth_block), following in _lookahead(
            _chunks(run_dir, rows, chain)):
        col = {name: block[:, i] for i, name in enumerate(header)}
        if not internals:
            internals = tuple(n[len("internal."):] for n in header if n.startswith("internal.")
                              and n[len("internal."):] in PLOTTED_INTERNALS)
        truth = None if truth_block is None else {
            name: truth_block[:, i] for i, name in enumerate(truth_header)}
        m = block.shape[0]
        count += m
        t = col["t_s"]
        # the state the indices are taken on: the truth of a chain run
        source = truth if truth is not None else col
        state = np.column_stack([source[name] for name in STATE_NAMES])
        ref = np.column_stack([col[name] for name in REFERENCE_NAMES])
        le, pe = tracking_errors(state[:, 0], state[:, 1], state[:, 2], ref[:, 0], ref[:, 1])
        theta = fill(ref[:, 2], ref[:, 3], ref[:, 4], ref[:, 5])
        x_d, y_d, vx_d, vy_d, ax_d, ay_d = ref.T
        along, cross, heading = path_frame_errors(state[:, 0], state[:, 1], state[:, 2],
                                                  x_d, y_d, vx_d, vy_d, ax_d, ay_d,
                                                  theta_rad=theta)
        r_errors = None
        r_ref = None
        reference_finite = True
        if reference is not None:
            r_ref, reference_finite = reference.at(t)
            r_le, r_pe = tracking_errors(state[:, 0], state[:, 1], state[:, 2], r_ref[:, 0],
                                         r_ref[:, 1])
            r_theta = r_fill(*r_ref.T[2:6])
            rx_d, ry_d, rvx_d, rvy_d, rax_d, ray_d = r_ref.T
            r_along, r_cross, r_heading = path_frame_errors(state[:, 0], state[:, 1],
                                                            state[:, 2], rx_d, ry_d, rvx_d,
                                                            rvy_d, rax_d, ray_d,
                                                            theta_rad=r_theta)
            r_errors = (r_le, r_pe, r_along, r_cross, r_heading)
        # left-rectangle weights: to the next sample; the run's last: the interval before
        if following is not None:
            w = np.diff(np.concatenate((t, following[1][:1, header.index("t_s")])))
        else:
            edge = t if previous is None else np.concatenate(([previous["t_s"]], t))
            dt = np.diff(edge)
            w = np.append(np.diff(t), dt[-1]) if dt.size else np.zeros(m)
            scan.last_weight = float(w[-1])
        if scan.indices is not None:
            seen = None
            if truth is not None:
                position = np.hypot(col["x_m"] - truth["x_m"], col["y_m"] - truth["y_m"])
                head = wrap_angle(col["psi_rad"] - truth["psi_rad"])
                seen = (position, head, truth["car_engaged"])
            scan.indices.add(
                t, w, le, pe, col["traction_n"], col["steering_rad"], col["traction_sent"],
                col["steering_sent"], (along, cross, heading),
                r_errors[0] if r_errors is not None else le, r_errors,
                None if truth is None else (truth["traction_applied_n"],
                                            truth["steering_applied_rad"]),
                seen, reference_finite)
        for command, flag in (("traction", "traction_sent"), ("steering", "steering_sent")):
            triggers[command].append(t[col[flag].astype(bool)])
        if series is not None:
            series.add(first_row, t, _figure_curves(col, truth, state, le, pe,
                                                    (along, cross, heading), r_errors,
                                                    internals, params, previous, following))
            xy = {"state": (state[:, 0], state[:, 1]), "reference": (ref[:, 0], ref[:, 1])}
            if truth is not None:
                xy["estimate"] = (col["x_m"], col["y_m"])
            if r_ref is not None:
                xy["retimed"] = (r_ref[:, 0], r_ref[:, 1])
            for name, (x, y) in xy.items():
                paths.setdefault(name, PathDecimator()).add(x, y)
            inside = np.zeros(m, dtype=bool)
            for low, high in ALWAYS_KEPT_S:
                inside |= (t >= low) & (t <= high)
            for name in ("t_s", "traction_n", "steering_rad", "traction_sent", "steering_sent"):
                zoom.setdefault(name, []).append(col[name][inside])
        previous = {"t_s": float(t[-1]), **{f"alpha.{k}": float(col[f"internal.{k}"][-1])
                                            for k in ("alpha_u_mps", "alpha_r_radps")
                                            if f"internal.{k}" in col}}
        first_row += m
    if count != rows:
        raise RowCountChanged(count)
    scan.internals = internals
    scan.triggers = {c: np.concatenate(parts) if parts else np.zeros(0)
                     for c, parts in triggers.items()}
    if series is not None:
        scan.lines, scan.samples = series.lines(), series.samples()
        scan.paths = {name: d.path() for name, d in paths.items()}
        scan.start = paths["state"].start if "state" in paths else None
        scan.zoom = {name: np.concatenate(parts) for name, parts in zoom.items()}
    scan.end_s = previous["t_s"] if previous is not None else None
    return scan


def _first_tangents(run_dir: Path, rows: int, retimed: Any) -> tuple[float, float]:
    """θ_d of the first sample whose tangent is defined, of the scenario's and of
    the re-timed reference (a look at the run's first chunks: usually the first
    sample)."""
    per = chunk_rows(rows)

    def scenario() -> Iterator[tuple[np.ndarray, ...]]:
        header, chunks = iter_csv_chunks(run_dir / SAMPLES, per)
        index = [header.index(n) for n in REFERENCE_NAMES[2:]]
        for block in chunks:
            yield tuple(block[:, i] for i in index)

    def re_timed() -> Iterator[tuple[np.ndarray, ...]]:
        stream = ReferenceStream(retimed)
        header, chunks = iter_csv_chunks(run_dir / SAMPLES, per)
        for block in chunks:
            ref, _ = stream.at(block[:, header.index("t_s")])
            yield tuple(ref[:, k] for k in range(2, 6))

    return (first_defined_tangent(scenario()),
            first_defined_tangent(re_timed()) if retimed is not None else 0.0)


def _figure_curves(col: dict, truth: dict | None, state: np.ndarray, le: np.ndarray,
                   pe: np.ndarray, path: tuple, r_errors: tuple | None,
                   internals: tuple[str, ...], params: Any, previous: dict | None,
                   following: Any) -> dict[str, np.ndarray]:
    """The curves the figures draw against time, of one chunk."""
    along, cross, heading = path
    curves = {"le": le, "pe": pe, "traction_n": col["traction_n"],
              "steering_rad": col["steering_rad"], "along": along, "cross": cross,
              "heading": heading}
    for name in internals:
        curves[f"internal.{name}"] = col[f"internal.{name}"]
    if "nn_approx_fu" in internals and "internal.alpha_u_mps" in col \
            and "internal.alpha_r_radps" in col:
        curves["true_fu"], curves["true_fr"] = _true_lumped(col, state, le, pe, params,
                                                            previous, following)
    for name in ("traction_law_n", "steering_law_rad"):
        if name in col:
            curves[name] = col[name]
    if truth is not None:
        for name in ("traction_applied_n", "steering_applied_rad"):
            curves[f"truth.{name}"] = truth[name]
    if r_errors is not None:
        r_le, _, r_along, r_cross, r_heading = r_errors
        curves.update({"r_le": r_le, "r_along": r_along, "r_cross": r_cross,
                       "r_heading": r_heading})
    return curves


def _true_lumped(col: dict, state: np.ndarray, le: np.ndarray, pe: np.ndarray, params: Any,
                 previous: dict | None, following: Any) -> tuple[np.ndarray, np.ndarray]:
    """f_u (13) and f_r (45) at every sample of the chunk, as
    :func:`hil.simulation.plots.true_lumped_functions` takes them (α̇ by the
    central differences of np.gradient's uneven-spacing formula, the first and
    the last sample of the run one-sided)."""
    from plant_emulator.model import VehicleParams, lumped_dynamics

    params = params or VehicleParams()
    mu = np.array([lumped_dynamics(s, T, d, params)
                   for s, T, d in zip(state, col["traction_n"], col["steering_rad"])])
    mu = mu.reshape(-1, 2)
    t = col["t_s"]
    rates = []
    for key in ("alpha_u_mps", "alpha_r_radps"):
        f = col[f"internal.{key}"]
        t_ext, f_ext, lead = t, f, 0
        if previous is not None and f"alpha.{key}" in previous:
            t_ext = np.concatenate(([previous["t_s"]], t_ext))
            f_ext = np.concatenate(([previous[f"alpha.{key}"]], f_ext))
            lead = 1
        if following is not None:
            header_next, block_next = following[0], following[1]
            t_ext = np.concatenate((t_ext, [block_next[0, header_next.index("t_s")]]))
            f_ext = np.concatenate((f_ext, [block_next[0, header_next.index(
                f"internal.{key}")]]))
        rates.append(_gradient(f_ext, t_ext)[lead:lead + t.size])
    f_u = mu[:, 0] - rates[0] - le * np.cos(pe)
    f_r = mu[:, 1] - rates[1] + pe
    return f_u, f_r


def _gradient(f: np.ndarray, t: np.ndarray) -> np.ndarray:
    """np.gradient(f, t) with uneven spacing, edges one-sided."""
    out = np.empty_like(f)
    if f.size < 2:
        out[:] = 0.0
        return out
    dx = np.diff(t)
    out[0] = (f[1] - f[0]) / dx[0]
    out[-1] = (f[-1] - f[-2]) / dx[-1]
    if f.size > 2:
        dx1, dx2 = dx[:-1], dx[1:]
        a = -dx2 / (dx1 * (dx1 + dx2))
        b = (dx2 - dx1) / (dx1 * dx2)
        c = dx1 / (dx2 * (dx1 + dx2))
        out[1:-1] = a * f[:-2] + b * f[1:-1] + c * f[2:]
    return out


# ----------------------------------------------------------------- car_commands.csv


def scan_car_commands(run_dir: Path, time_scale: float = 1.0) -> dict[str, Any]:
    """``car_commands.csv`` for its figure, in one streamed pass: the curves of
    what the port's frames carried (:class:`SeriesDecimator`) against the
    scenario time :func:`hil.common.runfolder.load_car_commands` gives, the
    instants of the clamp ticks (the first clamped cycle of each bucket) and
    their exact counts: {"lines", "ticks", "counts", "samples"}. ValueError as
    load_car_commands (no time origin)."""
    path = run_dir / CAR_COMMANDS
    summary = json.loads((run_dir / CONTROLLER_SUMMARY).read_text())
    first = summary.get("first_sample_now_s")
    if first is None:
        raise ValueError(f"{run_dir / CONTROLLER_SUMMARY}: the controller took no sample "
                         f"(no time origin for {CAR_COMMANDS})")
    rows = max(count_lines(path) - 1, 0)
    header, chunks = iter_csv_chunks(path, chunk_rows(rows))
    origin = None
    if "monotonic_s" in header:
        origin = summary.get("clock_origin_monotonic_s")
        if origin is None:
            raise ValueError(f"{run_dir / CONTROLLER_SUMMARY}: no clock_origin_monotonic_s "
                             f"to align {CAR_COMMANDS}")
    series = SeriesDecimator(rows)
    size = series.size
    counts = {"accel_clamped": 0, "steering_clamped": 0, "accel_frame": 0,
              "steering_frame": 0}
    ticks: dict[str, list[np.ndarray]] = {"accel_clamped": [], "steering_clamped": []}
    first_row = 0
    for block in chunks:
        col = {name: block[:, i] for i, name in enumerate(header)}
        t = (col["monotonic_s"] - origin) * time_scale - first if origin is not None \
            else col["now_s"] - first
        for name in ("accel_clamped", "steering_clamped"):
            clamped = col[name].astype(bool)
            counts[name] += int(np.count_nonzero(clamped))
            rows_clamped = np.flatnonzero(clamped)
            bucket = (first_row + rows_clamped) // size
            first_of_bucket = np.concatenate(([True], np.diff(bucket) != 0)) \
                if rows_clamped.size else np.zeros(0, dtype=bool)
            ticks[name].append(t[rows_clamped[first_of_bucket]])
        for name in ("accel_frame", "steering_frame"):
            counts[name] += int(np.count_nonzero(col[name] * col["engaged"]))
        series.add(first_row, t, {name: col[name] for name in (
            "accel_sent_mps2", "steering_sent_rad", "traction_sent_n")})
        first_row += block.shape[0]
    return {"lines": series.lines(), "samples": series.samples(), "counts": counts,
            "ticks": {name: np.concatenate(parts) if parts else np.zeros(0)
                      for name, parts in ticks.items()}}


# ------------------------------------------------------------ the figures' objects


@dataclass
class FigureData:
    """A run's curves for :func:`hil.simulation.plots.plot_all` (what its
    figures take instead of a SimulationResult's whole arrays: see the module
    docstring of :mod:`hil.simulation.plots`, "A figure takes its data")."""

    scenario: str
    controller: str
    lines: dict[str, tuple[np.ndarray, np.ndarray]]
    representative: dict[str, np.ndarray]
    paths: dict[str, tuple[np.ndarray, np.ndarray]]
    zoom: dict[str, np.ndarray]
    triggers: dict[str, np.ndarray]
    start: tuple[float, float]
    end_s: float

    @property
    def traction_trigger_s(self) -> np.ndarray:
        return self.triggers["traction"]

    @property
    def steering_trigger_s(self) -> np.ndarray:
        return self.triggers["steering"]


def figure_result(scan: RunScan, scenario: str, controller: str) -> FigureData:
    """The run's figures' data (:class:`FigureData`) from its scan."""
    if scan.start is None or scan.end_s is None:
        raise ValueError("a run without samples has no figures")
    return FigureData(scenario, controller, scan.lines, scan.samples, scan.paths, scan.zoom,
                      scan.triggers, scan.start, scan.end_s)


def figure_track(scan: RunScan, label: str | None) -> Any:
    """The run's curves as a :class:`hil.runner.carplots.RunTrack` (the car
    segment's figures and the runs side by side): paths, path-frame errors
    computed at every sample in the scan (their θ_d fill is the whole run's)."""
    from hil.runner.carplots import RunTrack

    return RunTrack(label or "", scan.lines, scan.samples, scan.paths, scan.start,
                    scan.rows, chain=scan.chain, retimed=scan.retimed)


__all__ = ["FIGURE_BUCKETS", "FigureData", "PathDecimator", "ReferenceStream", "RunScan",
           "SeriesDecimator", "figure_result", "figure_track", "scan_car_commands", "scan_run"]
