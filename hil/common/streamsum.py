"""Sums of streamed values, bit for bit the sums numpy gives for the whole array.

``np.sum`` of a contiguous float64 array is a pairwise sum whose tree depends
only on the array's length n (numpy's ``pairwise_sum``, loops_utils.h): a
block of at most 128 values is summed by eight accumulators (values k, k+8,
k+16, ... into accumulator k), combined as ((r0+r1)+(r2+r3))+((r4+r5)+(r6+r7)),
then the remainder after the last multiple of 8 one by one (fewer than 8
values: one by one from 0); a longer block is split at n/2 rounded down to a
multiple of 8 and its halves' sums are added. :class:`PairwiseSum` is told n
first and then fed the values in order, in chunks of any size: it sums each
block as it completes and combines them in the tree's order, with a memory of
one block and the tree's depth. Its result equals ``np.sum`` of the same n
values exactly (``tests/unit/test_streamsum.py``).

:class:`SpilledSum` is for a sum whose count is known only at the end (the
values of a selection): the values go to a temporary file and are summed by a
:class:`PairwiseSum` when the count is known; memory stays one chunk.
"""
from __future__ import annotations

import tempfile
from collections.abc import Iterator

import numpy as np

PW_BLOCKSIZE = 128  # numpy's pairwise block (loops_utils.h)
_UNROLL = 8


def _program(n: int) -> Iterator[int]:
    """The pairwise tree of n values in post-order: a block's length (> 0), or
    0 for "add the two sums on top"."""
    if n <= PW_BLOCKSIZE:
        yield n
        return
    half = n // 2
    half -= half % _UNROLL
    yield from _program(half)
    yield from _program(n - half)
    yield 0


def _block_sums(blocks: np.ndarray) -> np.ndarray:
    """numpy's sum of each row of ``blocks`` (k, L), L <= 128, as its block loop
    does it: the same additions in the same order (elementwise float64 adds)."""
    k, length = blocks.shape
    if length < _UNROLL:
        res = np.zeros(k)
        for i in range(length):
            res = res + blocks[:, i]
        return res
    r = blocks[:, :_UNROLL].copy()
    whole = length - length % _UNROLL
    for i in range(_UNROLL, whole, _UNROLL):
        r += blocks[:, i:i + _UNROLL]
    res = ((r[:, 0] + r[:, 1]) + (r[:, 2] + r[:, 3])) + ((r[:, 4] + r[:, 5]) + (r[:, 6] + r[:, 7]))
    for i in range(whole, length):
        res = res + blocks[:, i]
    return res


class PairwiseSum:
    """``np.sum`` of ``n`` float64 values fed in order (module docstring)."""

    def __init__(self, n: int) -> None:
        if n < 0:
            raise ValueError(f"PairwiseSum of {n} values")
        self.n = n
        self.fed = 0
        self._ops = _program(n) if n else iter(())
        self._next: int | None = next(self._ops, None)
        self._buffer = np.zeros(0)
        self._stack: list[float] = []

    def add(self, values: np.ndarray) -> None:
        values = np.asarray(values, dtype=np.float64).ravel()
        if self.fed + values.size > self.n:
            raise ValueError(f"PairwiseSum: more than the {self.n} values announced")
        self.fed += values.size
        buffer = np.concatenate((self._buffer, values)) if self._buffer.size else values
        offset = 0
        while self._next is not None:
            # the blocks the buffer completes, then the additions between them
            starts, lengths = [], []
            op: int | None = self._next
            pending: list[int] = []
            position = offset
            while op is not None and (op == 0 or position + op <= buffer.size):
                pending.append(op)
                if op:
                    starts.append(position)
                    lengths.append(op)
                    position += op
                op = next(self._ops, None)
            if not pending:
                break
            self._next = op
            sums = np.empty(len(starts))
            lengths_a = np.asarray(lengths)
            starts_a = np.asarray(starts)
            for length in np.unique(lengths_a).tolist():
                which = np.flatnonzero(lengths_a == length)
                rows = starts_a[which][:, None] + np.arange(length)[None, :]
                sums[which] = _block_sums(buffer[rows])
            k = 0
            stack = self._stack
            for op in pending:
                if op:
                    stack.append(float(sums[k]))
                    k += 1
                else:
                    right = stack.pop()
                    stack.append(stack.pop() + right)
            offset = position
        self._buffer = buffer[offset:].copy()

    def result(self) -> float:
        """The sum (all n values fed); 0.0 for n = 0, as ``np.sum`` of nothing."""
        if self.fed != self.n:
            raise ValueError(f"PairwiseSum: {self.fed} values fed of the {self.n} announced")
        if self.n == 0:
            return 0.0
        return 0.0 + self._stack[-1]  # numpy adds the block sum to the identity 0


class SpilledSum:
    """A pairwise sum (``np.sum`` bit for bit) of values whose count is known
    only at the end: spilled to a temporary file, summed by :meth:`result`."""

    CHUNK = 1 << 16

    def __init__(self) -> None:
        self._file = tempfile.TemporaryFile()
        self.count = 0

    def add(self, values: np.ndarray) -> None:
        values = np.ascontiguousarray(values, dtype=np.float64).ravel()
        if values.size:
            self._file.write(values.tobytes())
            self.count += values.size

    def result(self) -> float:
        total = PairwiseSum(self.count)
        self._file.seek(0)
        while True:
            data = self._file.read(8 * self.CHUNK)
            if not data:
                break
            total.add(np.frombuffer(data, dtype=np.float64))
        self._file.close()
        return total.result()


class ChunkBuffer:
    """Float64 columns appended chunk by chunk to a temporary file and read back
    in order (a second pass over a few columns of a run, memory one chunk)."""

    def __init__(self, width: int) -> None:
        self.width = width
        self._file = tempfile.TemporaryFile()
        self.rows = 0

    def add(self, *columns: np.ndarray) -> None:
        block = np.column_stack([np.asarray(c, dtype=np.float64) for c in columns])
        if block.shape[1] != self.width:
            raise ValueError(f"ChunkBuffer of {self.width} columns given {block.shape[1]}")
        self._file.write(np.ascontiguousarray(block).tobytes())
        self.rows += block.shape[0]

    def chunks(self, rows: int = 1 << 14) -> Iterator[np.ndarray]:
        """(k, width) blocks in order."""
        self._file.seek(0)
        size = 8 * self.width
        while True:
            data = self._file.read(size * rows)
            if not data:
                return
            yield np.frombuffer(data, dtype=np.float64).reshape(-1, self.width)

    def close(self) -> None:
        self._file.close()


__all__ = ["ChunkBuffer", "PairwiseSum", "SpilledSum"]
