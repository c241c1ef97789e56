"""The MTN middle layer (Lemma 1): sizes, feature values and S^T S."""

from __future__ import annotations

from math import comb

import numpy as np
import pytest

from mtnftc import MTNBasis, ScenarioError


@pytest.mark.parametrize("q", [1, 2, 3, 5])
@pytest.mark.parametrize("m", [1, 2, 3, 4])
def test_sizes(q, m):
    pure, full = MTNBasis("pure", m), MTNBasis("full", m)
    assert pure.size(q) == q * m
    assert full.size(q) == comb(q + m, m) - 1
    assert pure.exponents(q).shape == (q * m, q)
    assert full.exponents(q).shape == (comb(q + m, m) - 1, q)
    assert pure.features(np.ones(q)).shape == (q * m,)
    # full: every monomial of total degree 1..m exactly once
    exps = full.exponents(q)
    assert len({tuple(r) for r in exps}) == len(exps)
    assert set(exps.sum(axis=1)) == set(range(1, m + 1))


def test_pure_features_by_hand():
    a, b = 2.0, -3.0
    got = MTNBasis("pure", 3).features([a, b])
    np.testing.assert_allclose(got, [a, b, a**2, b**2, a**3, b**3])


def test_full_features_by_hand():
    a, b = 2.0, -3.0
    got = MTNBasis("full", 2).features([a, b])
    expected = {a, b, a * a, a * b, b * b}
    assert sorted(got.tolist()) == sorted(expected)
    assert len(got) == 5
    got3 = MTNBasis("full", 2).features([a, b, 0.5])
    expected3 = [a, b, 0.5, a * a, a * b, a * 0.5, b * b, b * 0.5, 0.25]
    assert sorted(got3.tolist()) == sorted(expected3)


@pytest.mark.parametrize("kind", ["pure", "full"])
@pytest.mark.parametrize("m", [1, 2, 3, 5])
def test_norm_sq_is_sum_of_squares(kind, m):
    rng = np.random.default_rng(1)
    basis = MTNBasis(kind, m)
    for q in (1, 2, 4):
        chi = rng.normal(size=(q, 7))
        feats = basis.features(chi)
        np.testing.assert_allclose(basis.norm_sq(chi), np.sum(feats**2, axis=0), rtol=1e-12)
        # single point
        one = chi[:, 0]
        assert basis.norm_sq(one) == pytest.approx(float(np.sum(basis.features(one) ** 2)))


def test_pure_norm_sq_by_hand():
    a, b = 0.5, 2.0
    expected = a**2 + b**2 + a**4 + b**4
    assert MTNBasis("pure", 2).norm_sq([a, b]) == pytest.approx(expected)
    expected_full = a**2 + b**2 + a**4 + (a * b) ** 2 + b**4
    assert MTNBasis("full", 2).norm_sq([a, b]) == pytest.approx(expected_full)


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"kind": "mixed"}, "basis"),
        ({"order": 0}, "order"),
        ({"order": 13}, "order"),
        ({"order": 2.5}, "order"),
        ({"order": "2"}, "order"),
        ({"order": True}, "order"),
    ],
)
def test_api_rejects(kwargs, key):
    with pytest.raises(ScenarioError) as info:
        MTNBasis(**kwargs)
    assert info.value.key == key


def test_too_many_terms():
    with pytest.raises(ScenarioError, match="exceeds"):
        MTNBasis("full", 12).exponents(40)
