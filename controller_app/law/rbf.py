"""Gaussian RBF network of Lemma 1, (1): f(s) ≈ Wᵀ φ(s).

Inputs are squashed elementwise, s̃_i = tanh(s_i / scale_i) ∈ (−1, 1), so
no Gaussian vanishes on any finite input (the raw s_u and s_r of the paper
mix metres, radians and newtons; unscaled, every φ_j would be ~0 and the
networks would learn nothing). The centres lie on the diagonal,
c_j = γ_j·(1, …, 1) with γ_j = linspace(−c, c, N) (the usual layout of
adaptive-NN papers; the paper gives none), and

    φ_j(s) = exp(−‖s̃ − c_j‖² / η²)
           = exp(−(S2 − 2 γ_j S1 + d γ_j²) / η²),   S1 = Σ s̃_i, S2 = Σ s̃_i²,

so one evaluation costs d tanh and N exp (no numpy per sample). Appending
one input (Lemma 2: s_r = [s̄_r, δ]) multiplies every φ_j by a factor ≤ 1.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from operator import mul
from typing import TYPE_CHECKING

import numpy as np

from hil.common.jit import kernel

if TYPE_CHECKING:
    from controller_app.law.params import RbfParams


class RbfNetwork:
    """Feature map φ(s) with diagonal centres (the weights are controller state)."""

    def __init__(self, params: RbfParams) -> None:
        if params.neurons < 1 or not (params.width > 0.0 and math.isfinite(params.width)):
            raise ValueError("RBF needs >= 1 neuron and a finite width > 0")
        if not (params.centre_span >= 0.0 and math.isfinite(params.centre_span)):
            raise ValueError("RBF centre_span must be finite and >= 0")
        self.neurons = params.neurons
        self.inv_width_sq = 1.0 / (params.width * params.width)
        n = params.neurons
        self.gammas = [(-params.centre_span + 2.0 * params.centre_span * j / (n - 1))
                       if n > 1 else 0.0 for j in range(n)]
        self._b = [2.0 * g * self.inv_width_sq for g in self.gammas]
        self._g2 = [g * g * self.inv_width_sq for g in self.gammas]
        # [b_0 … b_(N−1), g2_0 … g2_(N−1)]: what rbf_features reads
        self.constants = tuple(self._b + self._g2)

    @staticmethod
    def squash(values: Sequence[float], scales: Sequence[float]) -> list[float]:
        return [math.tanh(v / s) for v, s in zip(values, scales)]

    def features_from_sums(self, s1: float, s2: float, dims: int) -> list[float]:
        """φ from S1 = Σ s̃_i, S2 = Σ s̃_i² of a ``dims``-dimensional squashed input."""
        out = [0.0] * self.neurons
        rbf_features(out, 0, self.constants, 0, self.neurons, self.inv_width_sq, s1, s2, dims)
        return out

    def features(self, values: Sequence[float], scales: Sequence[float]) -> np.ndarray:
        """φ(s) for a raw input vector (reference implementation, for tests)."""
        if len(values) != len(scales):
            raise ValueError("input and scale vectors differ in length")
        s = np.tanh(np.asarray(values, dtype=float) / np.asarray(scales, dtype=float))
        centres = np.asarray(self.gammas)[:, None] * np.ones(len(values))[None, :]
        d = s[None, :] - centres
        return np.exp(-np.sum(d * d, axis=1) * self.inv_width_sq)


@kernel
def rbf_features(out, out_at, constants, constants_at, neurons, inv_width_sq, s1, s2, dims):
    """φ_j = exp(b_j S1 − d g2_j − S2/η²) into ``out[out_at:out_at + N]``, with
    ``constants[constants_at:]`` = [b_0 … b_(N−1), g2_0 … g2_(N−1)] of
    :attr:`RbfNetwork.constants` (a kernel, :mod:`hil.common.jit`). Returns 0."""
    c = s2 * inv_width_sq
    for j in range(neurons):
        out[out_at + j] = math.exp(constants[constants_at + j] * s1
                                   - dims * constants[constants_at + neurons + j] - c)
    return 0


def dot(a: Sequence[float], b: Sequence[float]) -> float:
    return sum(map(mul, a, b))
