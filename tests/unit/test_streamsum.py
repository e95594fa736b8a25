"""Streamed sums and the figures' decimation: the pairwise sum fed in chunks is
np.sum of the whole array bit for bit; a decimated curve keeps, of every
bucket, its first, last, smallest and largest sample (what a pixel column shows)."""
from __future__ import annotations

import numpy as np
import pytest

from hil.common.decimate import m4, stem_columns
from hil.common.streamsum import ChunkBuffer, PairwiseSum, SpilledSum
from hil.runner.runscan import PathDecimator, SeriesDecimator

SIZES = (0, 1, 5, 7, 8, 9, 15, 16, 127, 128, 129, 200, 255, 256, 257, 1000, 1023, 4097,
         10_007, 65_537)


def _values(n: int, seed: int) -> np.ndarray:
    """Magnitudes over 30 decades: any other order of the additions gives
    another float (checked below for the naive order)."""
    rng = np.random.default_rng(seed)
    return rng.standard_normal(n) * 10.0 ** rng.integers(-15, 15, n)


def _feed(total: PairwiseSum, values: np.ndarray, rng: np.random.Generator) -> None:
    k = 0
    while k < values.size:
        step = int(rng.integers(1, 600))
        total.add(values[k:k + step])
        k += step


@pytest.mark.parametrize("n", SIZES)
def test_pairwise_sum_fed_in_chunks_is_np_sum_bit_for_bit(n: int) -> None:
    values = _values(n, n)
    rng = np.random.default_rng(1000 + n)
    for _ in range(3):
        total = PairwiseSum(n)
        _feed(total, values, rng)
        assert total.result() == float(np.sum(values))
        assert np.float64(total.result()).tobytes() == np.sum(values).tobytes()


def test_the_check_can_fail_a_sequential_sum_differs() -> None:
    """The values above tell summation orders apart (so the equality says
    something): the plain left-to-right sum differs from np.sum for most sizes."""
    differ = 0
    for n in SIZES[10:]:
        values = _values(n, n)
        sequential = 0.0
        for v in values.tolist():
            sequential += v
        differ += sequential != float(np.sum(values))
    assert differ >= 5


def test_pairwise_sum_refuses_more_or_fewer_values_than_announced() -> None:
    total = PairwiseSum(10)
    total.add(np.ones(6))
    with pytest.raises(ValueError, match="6 values fed of the 10"):
        total.result()
    with pytest.raises(ValueError, match="more than the 10"):
        total.add(np.ones(5))


def test_spilled_sum_and_chunk_buffer() -> None:
    values = _values(70_001, 7)
    spilled = SpilledSum()
    rng = np.random.default_rng(3)
    k = 0
    while k < values.size:
        step = int(rng.integers(1, 5000))
        spilled.add(values[k:k + step])
        k += step
    assert spilled.result() == float(np.sum(values))
    buffer = ChunkBuffer(2)
    buffer.add(values[:1000], values[1000:2000])
    buffer.add(values[2000:2500], values[2500:3000])
    back = np.concatenate(list(buffer.chunks(rows=333)))
    assert np.array_equal(back[:, 0], np.concatenate((values[:1000], values[2000:2500])))
    assert np.array_equal(back[:, 1], np.concatenate((values[1000:2000], values[2500:3000])))
    buffer.close()


@pytest.mark.parametrize("rows", [50, 3000, 100_003])
def test_series_decimator_keeps_every_bucket_extremes_at_their_times(rows: int) -> None:
    rng = np.random.default_rng(rows)
    t = np.cumsum(rng.uniform(0.005, 0.015, rows))
    values = np.cumsum(rng.standard_normal(rows))
    values[rng.integers(0, rows, 5)] = [1e4, -1e4, 5e3, np.nan, -7e3]  # spikes, a NaN
    buckets = 256
    series = SeriesDecimator(rows, buckets=buckets)
    size = series.size
    per_chunk = size * 7
    for start in range(0, rows, per_chunk):
        series.add(start, t[start:start + per_chunk], {"v": values[start:start + per_chunk]})
    kept_t, kept_v = series.lines()["v"]
    assert kept_t.size <= 4 * -(-rows // size)
    assert np.all(np.diff(kept_t) > 0)  # in time order, each sample once
    index = np.searchsorted(t, kept_t)
    assert np.array_equal(t[index], kept_t)  # every kept point is a sample...
    assert np.array_equal(values[index], kept_v, equal_nan=True)  # ...with its own value
    for b in range(0, rows, size):
        bucket = values[b:b + size]
        inside = (index >= b) & (index < b + size)
        got = kept_v[inside]
        assert index[inside][0] == b and index[inside][-1] == min(b + size, rows) - 1
        if np.any(np.isfinite(bucket)):
            assert np.nanmax(got) == np.nanmax(bucket) and np.nanmin(got) == np.nanmin(bucket)
    if rows <= buckets:
        assert np.array_equal(kept_v, values, equal_nan=True)  # a short run keeps them all


def test_m4_and_stem_columns_keep_what_a_column_shows() -> None:
    rng = np.random.default_rng(5)
    x = np.sort(rng.uniform(0, 600, 50_000))
    y = rng.exponential(1.0, x.size)
    kx, ky = m4(x, y, columns=512)
    size = -(-x.size // 512)
    for b in range(0, x.size, size):
        inside = (kx >= x[b]) & (kx <= x[min(b + size, x.size) - 1])
        assert ky[inside].max() == y[b:b + size].max()
        assert ky[inside].min() == y[b:b + size].min()
    sx, sy = stem_columns(x, y, columns=512)
    assert sx.size <= 512
    column = np.minimum(((x - x.min()) / (x.max() - x.min()) * 512).astype(int), 511)
    for c in np.unique(column):
        tallest = y[column == c].max()
        assert tallest in sy[np.minimum(((sx - x.min()) / (x.max() - x.min()) * 512)
                                        .astype(int), 511) == c]
    few_x, few_y = stem_columns(x[:100], y[:100], columns=512)
    assert np.array_equal(few_x, x[:100]) and np.array_equal(few_y, y[:100])


def test_path_decimator_is_bounded_by_the_area_and_passes_by_every_sample() -> None:
    """100 laps of a circle: the vertices of one or two laps, and every sample
    within a cell's diagonal of the line drawn."""
    turns = np.linspace(0, 200 * np.pi, 200_001)
    x, y = 50 * np.cos(turns), 50 * np.sin(turns)
    path = PathDecimator(cells=256)
    for k in range(0, x.size, 4096):
        path.add(x[k:k + 4096], y[k:k + 4096])
    px, py = path.path()
    assert px.size < 4 * 256 * 4  # not ~ the 200,001 samples
    vertices = np.column_stack((px, py))[np.isfinite(px)]
    cell = 100.0 / 256
    check = np.column_stack((x[::97], y[::97]))
    nearest = np.min(np.hypot(check[:, None, 0] - vertices[None, :, 0],
                              check[:, None, 1] - vertices[None, :, 1]), axis=1)
    # a sample is on the segment between two vertices at most a cell apart: within a cell
    assert np.max(nearest) <= 2 * np.sqrt(2) * cell
