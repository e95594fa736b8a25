"""RBF network (1) and Lemma 2 as implemented (rbf.py)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller_app.law.params import RbfParams
from controller_app.law.rbf import RbfNetwork, dot

NET = RbfNetwork(RbfParams())
SCALES = (2.0, 0.5, 1.0, 1000.0)
finite = st.floats(-1e6, 1e6, allow_nan=False)


def fast(values, scales, net=NET):
    sq = RbfNetwork.squash(values, scales)
    return np.array(net.features_from_sums(sum(sq), sum(x * x for x in sq), len(sq)))


@given(st.lists(finite, min_size=4, max_size=4))
def test_fast_sum_form_equals_the_reference_gaussians(values):
    np.testing.assert_allclose(fast(values, SCALES), NET.features(values, SCALES),
                               rtol=1e-9, atol=1e-300)


@given(st.lists(finite, min_size=4, max_size=4), finite)
def test_lemma_2_appending_an_input_never_increases_the_norm(values, extra):
    phi_bar = fast(values, SCALES)
    phi = fast([*values, extra], (*SCALES, 0.1))
    assert np.all(phi <= phi_bar * (1.0 + 1e-12))
    assert np.linalg.norm(phi) <= np.linalg.norm(phi_bar) * (1.0 + 1e-12)


@settings(max_examples=50)
@given(st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=13, max_size=13))
def test_squashed_gaussians_never_vanish_on_finite_input(values):
    """tanh squashing keeps every s̃ in (−1, 1): φ_j ≥ exp(−d (1+c)²/η²) > 0."""
    phi = fast(values, (1.0,) * 13)
    p = RbfParams()
    floor = math.exp(-13 * (1.0 + p.centre_span) ** 2 / p.width ** 2)
    assert np.all(phi >= floor * (1 - 1e-9)) and np.all(phi <= 1.0)


def test_centres_and_width_as_documented():
    net = RbfNetwork(RbfParams(neurons=11, centre_span=1.0, width=0.7))
    assert net.gammas[0] == -1.0 and net.gammas[-1] == 1.0 and len(net.gammas) == 11
    assert net.gammas[5] == pytest.approx(0.0)
    assert net.features([0.0] * 3, (1.0,) * 3)[5] == pytest.approx(1.0)


@pytest.mark.parametrize("bad", [{"neurons": 0}, {"width": 0.0}, {"width": math.nan},
                                 {"centre_span": -1.0}])
def test_bad_rbf_parameters_are_rejected(bad):
    with pytest.raises(ValueError):
        RbfNetwork(RbfParams(**bad))


def test_dot():
    assert dot([1.0, 2.0], [3.0, 4.0]) == 11.0
