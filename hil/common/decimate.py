"""Bounded data for a figure: what a reader sees of many stems at the
resolution of a figure.

Stems (vertical lines from 0 to a height, e.g. the inter-event times of the
paper's Figures 5 and 12) that fall into one pixel column are drawn over one
another: what shows is the tallest. :func:`stem_columns` keeps, of each of
``columns`` equal time columns (several per pixel of any figure's axes), the
tallest stem, so that a figure of a run of any length draws at most
``columns`` stems; fewer than twice that many are kept as they are. The
dots at the stems' tops (:func:`dot_cells`) are kept one a cell of a grid of
``columns`` x :data:`DOT_LEVELS` (several a pixel): what shows of dots drawn
over one another.
"""
from __future__ import annotations

import numpy as np

STEM_COLUMNS = 2048  # time columns of a stem figure (two or more a pixel column)
DOT_LEVELS = 2048  # height levels of the dots' grid (two or more a pixel row)


def stem_columns(x: np.ndarray, heights: np.ndarray, columns: int = STEM_COLUMNS
                 ) -> tuple[np.ndarray, np.ndarray]:
    """(x, heights) of the tallest stem of each column (all of them when there
    are fewer than 2 * ``columns``), in time order."""
    x = np.asarray(x, dtype=float)
    heights = np.asarray(heights, dtype=float)
    if x.size < 2 * columns:
        return x, heights
    lo, hi = float(np.min(x)), float(np.max(x))
    if not hi > lo:
        k = int(np.argmax(heights))
        return x[k:k + 1], heights[k:k + 1]
    column = np.minimum(((x - lo) / (hi - lo) * columns).astype(np.int64), columns - 1)
    order = np.lexsort((-np.nan_to_num(heights, nan=-np.inf), column))
    first = order[np.concatenate(([True], np.diff(column[order]) != 0))]
    first.sort()
    return x[first], heights[first]


def dot_cells(x: np.ndarray, y: np.ndarray, columns: int = STEM_COLUMNS,
              levels: int = DOT_LEVELS) -> tuple[np.ndarray, np.ndarray]:
    """(x, y) of the first dot of each occupied cell of a ``columns`` x
    ``levels`` grid over the dots' range (all of them when there are fewer than
    2 * ``columns``), in time order."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if x.size < 2 * columns:
        return x, y

    def cell(values: np.ndarray, count: int) -> np.ndarray:
        finite = values[np.isfinite(values)]
        if not finite.size:
            return np.zeros(values.size, dtype=np.int64)
        lo, hi = float(finite.min()), float(finite.max())
        scale = count / (hi - lo) if hi > lo else 0.0
        return np.clip(np.nan_to_num((values - lo) * scale), 0, count - 1).astype(np.int64)

    key = cell(x, columns) * levels + cell(y, levels)
    _, first = np.unique(key, return_index=True)
    first.sort()
    return x[first], y[first]


def m4(x: np.ndarray, y: np.ndarray, columns: int = STEM_COLUMNS
       ) -> tuple[np.ndarray, np.ndarray]:
    """A line of many points as a figure shows it: of each of ``columns``
    buckets of consecutive points, the first, the last, the lowest and the
    highest (all points when there are fewer than 4 * ``columns``)."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    n = x.size
    if n < 4 * columns:
        return x, y
    size = -(-n // columns)
    buckets = -(-n // size)
    padded = np.full(buckets * size, np.nan)
    padded[:n] = y
    grid = padded.reshape(buckets, size)
    nan = np.isnan(grid)
    base = np.arange(buckets) * size
    low = base + np.argmin(np.where(nan, np.inf, grid), axis=1)
    high = base + np.argmax(np.where(nan, -np.inf, grid), axis=1)
    keep = np.unique(np.concatenate((base, np.minimum(base + size - 1, n - 1), low, high)))
    return x[keep], y[keep]


#: vertices of a line Agg rasterises at a time (matplotlib's ``agg.path.chunksize``):
#: a line of a few thousand vertices that swing across the axes (a chattering
#: command, a long run's decimated curve) otherwise costs the rasteriser tens of
#: MiB of cells at once; in pieces the same pixels are drawn, one piece at a time
AGG_PATH_CHUNK = 1000


def save_figure(fig, path, **savefig_kwargs) -> None:
    """``fig.savefig(path, ...)`` with long lines rasterised in pieces
    (:data:`AGG_PATH_CHUNK`): the figure's memory bounded by its data's size."""
    import matplotlib

    with matplotlib.rc_context({"agg.path.chunksize": AGG_PATH_CHUNK}):
        fig.savefig(path, **savefig_kwargs)
