"""The indices of a run fed chunk by chunk: the numbers of
:func:`hil.simulation.metrics.compute_metrics`, :func:`~hil.simulation.metrics.path_metrics`,
:func:`~hil.simulation.metrics.tracking_indices` and
:func:`~hil.simulation.metrics.divergence_verdict`, bit for bit, in memory that
does not grow with the run.

Every per-sample term is computed by the same numpy expressions as the
whole-array functions (elementwise: the same numbers), and every sum is the
same pairwise sum numpy takes over the whole array
(:class:`hil.common.streamsum.PairwiseSum`, told the count of the samples from
``start_s`` on when the first of them arrives: the samples are in time order,
so they are the run's last ``rows - k0``); the sum over a selection whose
count is known only at the end (the divergence verdict's time above the
bound) is spilled to a temporary file (:class:`~hil.common.streamsum.SpilledSum`).
Maxima and counts are exact in any order. The δ chatter index needs the
median sample interval before its windows: the intervals are counted by
value (a run's intervals take a handful of values: k·10 ms in float), the
median read from the counts (a run whose intervals take more than
:data:`MEDIAN_VALUES` values: by a radix selection over the spilled times),
then the windows are taken over the spilled (t, δ) by the same sparse-table
reduction as :func:`~hil.simulation.metrics.peak_to_peak_max`.

The checks raise the whole-array functions' ValueErrors, in their order, when
:meth:`StreamedIndices.finish` is called.
"""
from __future__ import annotations

from collections import Counter
from collections.abc import Iterator
from typing import Any

import numpy as np

from hil.common.streamsum import ChunkBuffer, PairwiseSum, SpilledSum
from hil.simulation.metrics import (
    _AT_REST_MPS,
    _NO_ACCEL_MPS2,
    CHATTER_FROM_S,
    CHATTER_WINDOW_S,
    DIVERGENCE_BOUND_M,
    DIVERGENCE_FROM_S,
    DIVERGENCE_HOLD_S,
    MAX_STEP_FROM_S,
    RETIMED_KEYS,
    _range_reduce,
    wrap_angle,
)

#: distinct sample intervals counted exactly for the median; more: radix selection
MEDIAN_VALUES = 1 << 16


class RowCountChanged(Exception):
    """The run had another number of samples than announced (a last line added
    while it was read?): the sums' trees were built for that number."""

    def __init__(self, rows: int) -> None:
        super().__init__(f"{rows} rows")
        self.rows = rows


class TangentFill:
    """θ_d of :func:`hil.simulation.metrics.path_tangent` chunk by chunk: a sample
    whose tangent is undefined takes the last defined one before it (the
    first defined one of the run, ``first_rad``, before any: found by a first
    look at the run, :func:`first_defined_tangent`)."""

    def __init__(self, first_rad: float) -> None:
        self.last = first_rad

    def __call__(self, vx, vy, ax=None, ay=None) -> np.ndarray:
        theta, defined = raw_tangent(vx, vy, ax, ay)
        if defined.all():
            self.last = float(theta[-1]) if theta.size else self.last
            return theta
        if not defined.any():
            return np.full_like(theta, self.last)
        index = np.where(defined, np.arange(theta.size), 0)
        np.maximum.accumulate(index, out=index)
        out = theta[index]
        out[:np.argmax(defined)] = self.last
        self.last = float(out[-1])
        return out


def raw_tangent(vx, vy, ax=None, ay=None) -> tuple[np.ndarray, np.ndarray]:
    """(θ where defined, defined) as :func:`hil.simulation.metrics.path_tangent`
    computes them before its fill."""
    vx = np.asarray(vx, dtype=float)
    vy = np.asarray(vy, dtype=float)
    theta = np.arctan2(vy, vx)
    defined = np.hypot(vx, vy) > _AT_REST_MPS
    if ax is not None and ay is not None:
        ax = np.asarray(ax, dtype=float)
        ay = np.asarray(ay, dtype=float)
        by_accel = ~defined & (np.hypot(ax, ay) > _NO_ACCEL_MPS2)
        theta = np.where(by_accel, np.arctan2(ay, ax), theta)
        defined = defined | by_accel
    return theta, defined


class _WindowSums:
    """Σ term·w over the samples from start_s on, pairwise as numpy sums them."""

    def __init__(self, names: tuple[str, ...]) -> None:
        self.names = names
        self.sums: dict[str, PairwiseSum] | None = None
        self.span: PairwiseSum | None = None
        self.overflow = False

    def start(self, count: int) -> None:
        self.span = PairwiseSum(count)
        self.sums = {name: PairwiseSum(count) for name in self.names}

    def add(self, w: np.ndarray, terms: dict[str, np.ndarray]) -> None:
        if self.span is None or self.overflow or not w.size:
            return
        if self.span.fed + w.size > self.span.n:
            self.overflow = True
            return
        self.span.add(w)
        assert self.sums is not None, "start() made them with the span"
        for name in self.names:
            self.sums[name].add(terms[name] * w)

    def complete(self) -> bool:
        return self.span is not None and not self.overflow and self.span.fed == self.span.n

    def means(self) -> dict[str, float]:
        assert self.span is not None and self.sums is not None, "start() first"
        span = float(self.span.result())
        return {name: float(self.sums[name].result() / span) for name in self.names}


class StreamedIndices:
    """The indices of one run, fed its samples in order (module docstring).

    ``rows``: the run's samples (the sums' trees depend on it); ``retimed``:
    the tracking indices against a re-timed reference too; ``applied``: MCI of
    the commands the car applied (a chain run); ``estimator``: the gateway
    estimate's errors against the truth and the engaged fraction."""

    def __init__(self, rows: int, start_s: float = 5.0, retimed: bool = False,
                 applied: bool = False, estimator: bool = False,
                 ct_s: float | None = None) -> None:
        self.rows = rows
        self.start_s = start_s
        self.ct_s = ct_s
        self.count = 0  # samples fed
        self.k0: int | None = None  # the first sample at or after start_s
        self.finite = dict.fromkeys((
            "t_s", "distance_error_m", "heading_error_rad", "traction_n", "steering_rad",
            "along", "cross", "heading", "r_along", "r_cross", "r_heading", "a_traction_n",
            "a_steering_rad", "reference"), True)
        self.increasing = True
        self._last_t: float | None = None
        self._last_t_value: Any = None  # t[-1] as numpy gives it (the error message)
        self.retimed = retimed
        self.applied = applied
        self.estimator = estimator
        main = ("mte_le", "mte_psi", "mci_t", "mci_delta", "cross_abs", "along_abs", "along",
                "heading_abs")
        self._sums = _WindowSums(main)
        self._retimed_sums = _WindowSums(("mte_le", "mte_psi", "cross_abs", "along_abs",
                                          "along", "heading_abs")) if retimed else None
        self._applied_sums = _WindowSums(("mci_t", "mci_delta")) if applied else None
        self._cross_max: list[float] = []
        self._r_cross_max: list[float] = []
        self.tst = {"traction": 0, "steering": 0}
        # δ chatter and largest step
        self._intervals: Counter | None = Counter()
        self._t_delta = ChunkBuffer(2)
        self._median: float | None = None
        self._last_delta: float | None = None
        self._step_max: list[float] = []
        # divergence verdict
        self._div_any_window = False
        self._div_max: list[float] = []
        self._div_above = SpilledSum()
        self._div_stretch_t: float | None = None
        self._div_at: float | None = None
        self._div_prev_t: float | None = None
        # estimator
        if estimator:
            self._pos_sq = PairwiseSum(rows)
            self._head_sq = PairwiseSum(rows)
            self._engaged = PairwiseSum(rows)
            self._pos_max: list[float] = []
            self._head_max: list[float] = []

    # ------------------------------------------------------------------ feeding
    def add(self, t: np.ndarray, w: np.ndarray, le: np.ndarray, pe: np.ndarray,
            traction: np.ndarray, steering: np.ndarray, traction_sent: np.ndarray,
            steering_sent: np.ndarray, path: tuple[np.ndarray, ...],
            divergence_le: np.ndarray, retimed: tuple[np.ndarray, ...] | None = None,
            applied: tuple[np.ndarray, np.ndarray] | None = None,
            estimator: tuple[np.ndarray, ...] | None = None,
            reference_finite: bool = True) -> None:
        """One chunk of consecutive samples: ``w`` their left-rectangle weights
        (t_{k+1} − t_k; the last sample of the run the interval before it),
        L_e and ψ_e on the scenario's reference, the held commands, the sent
        flags, ``path`` = (e_s, e_n, e_ψ) on the scenario's reference,
        ``divergence_le`` the L_e the verdict is taken on, ``retimed`` = (L_e,
        ψ_e, e_s, e_n, e_ψ) on the re-timed one, ``applied`` = (T, δ) the car
        applied, ``estimator`` = (position error, heading error, engaged)."""
        n = t.size
        if n == 0:
            return
        first_index = self.count
        self.count += n
        finite = self.finite
        for name, values in (("t_s", t), ("distance_error_m", le), ("heading_error_rad", pe),
                             ("traction_n", traction), ("steering_rad", steering),
                             ("along", path[0]), ("cross", path[1]), ("heading", path[2])):
            if finite[name] and not np.all(np.isfinite(values)):
                finite[name] = False
        if not reference_finite:
            finite["reference"] = False
        # strictly increasing, across chunks too
        edge = t if self._last_t is None else np.concatenate(([self._last_t], t))
        dt = np.diff(edge)
        if np.any(dt <= 0.0):
            self.increasing = False
        self._count_intervals(dt)
        self._last_t = float(t[-1])
        self._last_t_value = t[-1]
        self.tst["traction"] += int(np.count_nonzero(traction_sent))
        self.tst["steering"] += int(np.count_nonzero(steering_sent))
        # the window from start_s: the run's last rows - k0 samples (in time order)
        window = t >= self.start_s
        if self.k0 is None and np.any(window):
            self.k0 = first_index + int(np.argmax(window))
            count = self.rows - self.k0
            for sums in (self._sums, self._retimed_sums, self._applied_sums):
                if sums is not None:
                    sums.start(count)
        ww = w[window]
        along, cross, heading = path[0], path[1], wrap_angle(path[2])
        self._sums.add(ww, {
            "mte_le": np.abs(le[window]), "mte_psi": np.abs(wrap_angle(pe)[window]),
            "mci_t": np.abs(traction[window]), "mci_delta": np.abs(steering[window]),
            "cross_abs": np.abs(cross)[window], "along_abs": np.abs(along)[window],
            "along": along[window], "heading_abs": np.abs(heading)[window]})
        if np.any(window):
            self._cross_max.append(float(np.max(np.abs(cross[window]))))
        if retimed is not None:
            r_le, r_pe, r_along, r_cross, r_heading = retimed
            for name, values in (("r_along", r_along), ("r_cross", r_cross),
                                 ("r_heading", r_heading)):
                if finite[name] and not np.all(np.isfinite(values)):
                    finite[name] = False
            r_heading = wrap_angle(r_heading)
            assert self._retimed_sums is not None, "a re-timed reference: its sums"
            self._retimed_sums.add(ww, {
                "mte_le": le_window(r_le, window), "mte_psi": np.abs(r_pe[window]),
                "cross_abs": np.abs(r_cross)[window], "along_abs": np.abs(r_along)[window],
                "along": r_along[window], "heading_abs": np.abs(r_heading)[window]})
            if np.any(window):
                self._r_cross_max.append(float(np.max(np.abs(r_cross[window]))))
        if applied is not None:
            a_t, a_d = applied
            for name, values in (("a_traction_n", a_t), ("a_steering_rad", a_d)):
                if finite[name] and not np.all(np.isfinite(values)):
                    finite[name] = False
            assert self._applied_sums is not None, "applied commands: their sums"
            self._applied_sums.add(ww, {"mci_t": np.abs(a_t[window]),
                                        "mci_delta": np.abs(a_d[window])})
        # the largest δ step from MAX_STEP_FROM_S, the (t, δ) for the chatter windows
        steps_from = steering if self._last_delta is None else np.concatenate(
            ([self._last_delta], steering))
        later = (t >= MAX_STEP_FROM_S) if self._last_delta is not None else \
            (t[1:] >= MAX_STEP_FROM_S)
        step = np.abs(np.diff(steps_from))
        if np.any(later):
            self._step_max.append(float(np.max(step[later])))
        self._last_delta = float(steering[-1])
        self._t_delta.add(t, steering)
        self._divergence(t, w, divergence_le)
        if estimator is not None:
            position, head, engaged = estimator
            self._pos_sq.add(position ** 2)
            self._head_sq.add(head ** 2)
            self._engaged.add(engaged)
            self._pos_max.append(float(np.max(position)))
            self._head_max.append(float(np.max(np.abs(head))))

    def _count_intervals(self, dt: np.ndarray) -> None:
        if self._intervals is None:
            return
        values, counts = np.unique(dt, return_counts=True)
        self._intervals.update(dict(zip(values.tolist(), counts.tolist())))
        if len(self._intervals) > MEDIAN_VALUES:
            self._intervals = None  # too many values: a selection over the spilled times

    def _divergence(self, t: np.ndarray, w: np.ndarray, le: np.ndarray) -> None:
        window = t >= DIVERGENCE_FROM_S
        if np.any(window):
            self._div_any_window = True
            inside = le[window]
            finite = inside[np.isfinite(inside)]
            if finite.size:
                self._div_max.append(float(np.max(finite)))
        above = ~(le <= DIVERGENCE_BOUND_M)  # NaN is above
        flags = window & above
        self._div_above.add(w[flags])
        if self._div_at is not None:
            return
        # stretches of consecutive flagged samples; one may go on from the last chunk
        for k in np.flatnonzero(np.diff(np.concatenate((
                [self._div_stretch_t is not None], flags))) != 0).tolist():
            if flags[k]:  # a stretch starts at sample k
                self._div_stretch_t = float(t[k])
            elif self._div_stretch_t is not None:  # ended before sample k: covered until t_k
                if float(t[k]) - self._div_stretch_t >= DIVERGENCE_HOLD_S - 1e-9:
                    self._div_at = self._div_stretch_t
                    return
                self._div_stretch_t = None

    # ------------------------------------------------------------------ results
    def finish(self, last_weight: float) -> dict[str, Any]:
        """{"metrics": the (72) and path indices (or raises their ValueError),
        "verdict": ..., "applied": MCI of the applied commands, "estimator": ...};
        ``last_weight`` is the run's last interval (the last sample's weight)."""
        if self.count != self.rows:
            raise RowCountChanged(self.count)
        return {"verdict": self._verdict(last_weight), "check": self._check_and_metrics}

    def _verdict(self, last_weight: float) -> dict[str, float | None]:
        verdict: dict[str, float | None] = {
            "diverged_at_s": None, "bound_m": float(DIVERGENCE_BOUND_M),
            "hold_s": float(DIVERGENCE_HOLD_S), "from_s": float(DIVERGENCE_FROM_S),
            "max_distance_error_m": None, "above_bound_s": 0.0}
        if self.count < 2 or not self._div_any_window:
            return verdict
        verdict["max_distance_error_m"] = float(np.max(self._div_max)) if self._div_max \
            else None
        verdict["above_bound_s"] = float(self._div_above.result())
        at = self._div_at
        if at is None and self._div_stretch_t is not None and self._last_t is not None:
            # a stretch reaching the end
            covered_until = self._last_t + last_weight
            if covered_until - self._div_stretch_t >= DIVERGENCE_HOLD_S - 1e-9:
                at = self._div_stretch_t
        verdict["diverged_at_s"] = at
        return verdict

    def _check_and_metrics(self) -> dict[str, Any]:
        """The (72), smoothness and path indices (and against the re-timed
        reference), or the ValueError the whole-array functions raise."""
        finite = self.finite
        for name in ("t_s", "distance_error_m", "heading_error_rad", "traction_n",
                     "steering_rad"):
            if not finite[name]:
                raise ValueError(f"compute_metrics: {name} contains NaN or infinite values")
        if not self.increasing:
            raise ValueError("compute_metrics: t_s must be strictly increasing")
        if self.k0 is None:
            raise ValueError(f"compute_metrics: no sample at or after start_s={self.start_s} s "
                             f"(run ends at {self._last_t_value} s)")
        for sums in (self._sums, self._retimed_sums, self._applied_sums):
            if sums is not None and not sums.complete():
                raise RowCountChanged(self.count)  # not a suffix: cannot be, t increases
        means = self._sums.means()
        out: dict[str, Any] = {
            "mte_le_m": means["mte_le"], "mte_psi_rad": means["mte_psi"],
            "mci_t_n": means["mci_t"], "mci_delta_rad": means["mci_delta"],
            "tst_t": self.tst["traction"], "tst_delta": self.tst["steering"],
            "ct_s": None if self.ct_s is None else float(self.ct_s),
            "delta_chatter_rad": self._chatter(), "delta_max_step_rad":
                float(np.max(self._step_max)) if self._step_max else None}
        for name in ("along", "cross", "heading"):
            if not finite[name]:
                raise ValueError(f"path indices: {name} contains NaN or infinite values")
        out.update(cross_track_mean_m=means["cross_abs"],
                   cross_track_max_m=float(np.max(self._cross_max)),
                   along_track_mean_m=means["along_abs"], along_track_bias_m=means["along"],
                   heading_path_mean_rad=means["heading_abs"])
        if self._retimed_sums is not None:
            if not finite["reference"]:
                raise ValueError("a reference table contains NaN or infinite values")
            for name in ("along", "cross", "heading"):
                if not finite["r_" + name]:
                    raise ValueError(f"path indices: {name} contains NaN or infinite values")
            r = self._retimed_sums.means()
            indices = {"mte_le_m": r["mte_le"], "mte_psi_rad": r["mte_psi"],
                       "cross_track_mean_m": r["cross_abs"],
                       "cross_track_max_m": float(np.max(self._r_cross_max)),
                       "along_track_mean_m": r["along_abs"], "along_track_bias_m": r["along"],
                       "heading_path_mean_rad": r["heading_abs"]}
            out.update({RETIMED_KEYS[key]: value for key, value in indices.items()})
        return out

    def applied_metrics(self) -> dict[str, float]:
        """MCI-T and MCI-δ of the applied commands (the checks of compute_metrics
        on them: its ValueError if one is not finite)."""
        for name, label in (("a_traction_n", "traction_n"), ("a_steering_rad", "steering_rad")):
            if not self.finite[name]:
                raise ValueError(f"compute_metrics: {label} contains NaN or infinite values")
        assert self._applied_sums is not None, "only with applied commands"
        means = self._applied_sums.means()
        return {"mci_t_n": means["mci_t"], "mci_delta_rad": means["mci_delta"]}

    def estimator_errors(self) -> dict[str, float]:
        """:func:`hil.runner.finalize.estimator_errors` and the engaged fraction."""
        n = self.rows
        return {"estimator_position_rms_m": float(np.sqrt(self._pos_sq.result() / n)),
                "estimator_position_max_m": float(np.max(self._pos_max)),
                "estimator_heading_rms_rad": float(np.sqrt(self._head_sq.result() / n)),
                "estimator_heading_max_rad": float(np.max(self._head_max)),
                "car_engaged_fraction": float(self._engaged.result() / n)}

    # ------------------------------------------------------------ δ chatter
    def median_interval(self) -> float:
        """np.median of the sample intervals (t_{k+1} − t_k), the run's samples fed."""
        return self._median_interval()

    def _median_interval(self) -> float:
        if self._median is None:  # once: the spilled times are closed after the chatter
            self._median = self._find_median_interval()
        return self._median

    def _find_median_interval(self) -> float:
        m = self.count - 1
        if self._intervals is not None:
            ordered = sorted(self._intervals.items())

            def kth(k: int) -> float:
                seen = 0
                for value, count in ordered:
                    seen += count
                    if seen > k:
                        return value
                raise AssertionError("median index beyond the intervals counted")
        else:
            def kth(k: int) -> float:
                return _kth_interval(self._t_delta, k)
        if m % 2:
            return float(kth(m // 2))
        return float((np.float64(kth(m // 2 - 1)) + np.float64(kth(m // 2))) / 2.0)

    def _chatter(self) -> float | None:
        """:func:`hil.simulation.metrics.peak_to_peak_max` over the spilled (t, δ)."""
        from_s, window_s = CHATTER_FROM_S, CHATTER_WINDOW_S
        half_dt = 0.5 * self._median_interval()
        best: list[float] = []
        carry = np.zeros((0, 2))
        done = False
        chunks = self._t_delta.chunks()
        for block in _with_end(chunks):
            if block is None:
                done = True
                data = carry
            else:
                data = np.concatenate((carry, block)) if carry.size else block
            t, values = data[:, 0], data[:, 1]
            starts = np.flatnonzero(t >= from_s)
            if starts.size:
                targets = t[starts] + (window_s - half_dt)
                # windows whose end lies inside what is here (or the run is over)
                ready = starts if done else starts[targets <= t[-1]]
                if ready.size:
                    ends = np.searchsorted(t, targets[:ready.size], side="left")
                    ends = np.maximum(ends, ready + 1)
                    high = _range_reduce(values, ready, ends, np.maximum)
                    low = _range_reduce(values, ready, ends, np.minimum)
                    best.append(float(np.max(high - low)))
                keep_from = starts[ready.size] if ready.size < starts.size else data.shape[0]
            else:
                keep_from = data.shape[0]
            if done:
                break
            carry = data[keep_from:]
        self._t_delta.close()
        return float(np.max(best)) if best else None


def le_window(le: np.ndarray, window: np.ndarray) -> np.ndarray:
    """L_e of the window, as :func:`~hil.simulation.metrics.tracking_indices`
    sums it (without |·|: L_e is a distance)."""
    return le[window]


def _with_end(chunks: Iterator[np.ndarray]) -> Iterator[np.ndarray | None]:
    yield from chunks
    yield None


def _kth_interval(buffer: ChunkBuffer, k: int) -> float:
    """The k-th smallest (0-based) interval t_{i+1} − t_i of the spilled times
    (all positive: the run's times increase), by a radix selection over the
    float64 bit patterns, 16 bits a pass (positive floats order as their bits)."""
    prefix, mask = 0, 0
    for shift in (48, 32, 16, 0):
        histogram = np.zeros(1 << 16, dtype=np.int64)
        for dt in _intervals_of(buffer):
            bits = dt.view(np.uint64)
            if mask:
                bits = bits[(bits & np.uint64(mask)) == np.uint64(prefix)]
            digits = ((bits >> np.uint64(shift)) & np.uint64(0xFFFF)).astype(np.int64)
            histogram += np.bincount(digits, minlength=1 << 16)
        below = np.cumsum(histogram)
        digit = int(np.searchsorted(below, k, side="right"))
        k -= int(below[digit - 1]) if digit else 0
        prefix |= digit << shift
        mask |= 0xFFFF << shift
    return float(np.array([prefix], dtype=np.uint64).view(np.float64)[0])


def _intervals_of(buffer: ChunkBuffer) -> Iterator[np.ndarray]:
    last = None
    for block in buffer.chunks():
        t = block[:, 0]
        edge = t if last is None else np.concatenate(([last], t))
        last = float(t[-1])
        yield np.ascontiguousarray(np.diff(edge))


def first_defined_tangent(chunks: Iterator[tuple[np.ndarray, ...]]) -> float:
    """θ_d of the first sample whose tangent is defined (0 when none is):
    what :func:`hil.simulation.metrics.path_tangent` gives the samples before it."""
    for vx, vy, ax, ay in chunks:
        theta, defined = raw_tangent(vx, vy, ax, ay)
        if defined.any():
            return float(theta[np.argmax(defined)])
    return 0.0


__all__ = ["MEDIAN_VALUES", "RowCountChanged", "StreamedIndices", "TangentFill",
           "first_defined_tangent", "raw_tangent"]
