"""Gaussian RBF network of Lemma 1, (1): f(s) ≈ Wᵀ φ(s).

Inputs are squashed elementwise, s̃_i = tanh(s_i / scale_i) ∈ (−1, 1), so
every Gaussian stays away from zero on any finite input (the raw s_u and
s_r of the paper mix metres, radians and newtons). φ_j(s) =
exp(−‖s̃ − c_j‖² / η²) with fixed centres c_j.
"""
from __future__ import annotations

import math

import numpy as np

from controller_app.law.params import RbfParams


def diagonal_centres(neurons: int, dims: int, span: float) -> np.ndarray:
    """c_j = linspace(−span, span, neurons)_j · (1, …, 1): the usual layout of
    adaptive-NN papers (the paper does not give its centres)."""
    return np.repeat(np.linspace(-span, span, neurons)[:, None], dims, axis=1)


class RbfNetwork:
    """Feature map φ(s) for a fixed input dimension (no weights inside:
    the weights are controller state)."""

    def __init__(self, scales: tuple[float, ...], params: RbfParams) -> None:
        if any(not (s > 0.0 and math.isfinite(s)) for s in scales):
            raise ValueError(f"RBF input scales must be finite and > 0: {scales}")
        if params.neurons < 1 or not params.width > 0.0:
            raise ValueError("RBF needs >= 1 neuron and width > 0")
        self.inv_scales = 1.0 / np.asarray(scales, dtype=float)
        self.dims = len(scales)
        self.centres = diagonal_centres(params.neurons, self.dims, params.centre_span)
        self.inv_width_sq = 1.0 / (params.width * params.width)
        # the last coordinate of every centre, for the factorised extension
        # φ(s̄, s_extra) = φ̄(s̄)·exp(−(s̃_extra − c_j,extra)²/η²) (Lemma 2)
        self.extra_centres = np.linspace(-params.centre_span, params.centre_span,
                                         params.neurons)

    def squash(self, s: np.ndarray) -> np.ndarray:
        return np.tanh(s * self.inv_scales)

    def features(self, s: np.ndarray) -> np.ndarray:
        """φ(s), shape (neurons,). Values in (0, 1]."""
        d = self.squash(s) - self.centres
        return np.exp(-np.einsum("ij,ij->i", d, d) * self.inv_width_sq)

    def extended(self, phi_bar: np.ndarray, extra_value: float, extra_scale: float) -> np.ndarray:
        """φ of the input vector extended by one coordinate (e.g. δ), from
        φ̄ of the shorter vector: ‖φ‖ ≤ ‖φ̄‖ elementwise (Lemma 2, (2))."""
        e = math.tanh(extra_value / extra_scale) - self.extra_centres
        return phi_bar * np.exp(-(e * e) * self.inv_width_sq)
