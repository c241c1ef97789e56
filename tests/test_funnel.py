"""The funnel (9)-(12), (14): transform, inverse, eta, z1, margin, xi."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mtnftc import Funnel, ScenarioError

F = Funnel(xi_0=3.0, xi_inf=0.2, a=1.0, s_min=0.8, s_max=1.0)
ASYM = Funnel(xi_0=2.0, xi_inf=0.5, a=0.3, s_min=0.4, s_max=1.7)


@pytest.mark.parametrize("funnel", [F, ASYM])
def test_round_trip(funnel):
    t = np.linspace(0.0, 20.0, 41)[:, None]
    lam = np.linspace(-funnel.s_min, funnel.s_max, 51)[1:-1][None, :]
    gamma = lam * funnel.xi(t)
    back = funnel.gamma_of_zeta(funnel.zeta(gamma, t), t)
    np.testing.assert_allclose(back, gamma, rtol=1e-10, atol=1e-12)


def test_zeta_hand_values():
    # zeta = 1/2 ln((lam + s_min) / (s_max - lam)) with lam = gamma / xi.
    t, gamma = 0.5, 0.3
    xi = (3.0 - 0.2) * math.exp(-0.5) + 0.2
    lam = gamma / xi
    assert F.xi(t) == pytest.approx(xi, rel=1e-15)
    assert F.zeta(gamma, t) == pytest.approx(0.5 * math.log((lam + 0.8) / (1.0 - lam)), rel=1e-14)
    assert F.z1(gamma, t) == pytest.approx(
        0.5 * math.log((lam + 0.8) / (1.0 - lam)) - 0.5 * math.log(0.8 / 1.0), rel=1e-14
    )


@pytest.mark.parametrize("funnel", [F, ASYM])
@pytest.mark.parametrize("t", [0.0, 0.7, 5.0, 30.0])
@pytest.mark.parametrize("lam", [-0.35, 0.0, 0.2, 0.9 / 1.0 * 0.3])
def test_eta_is_derivative_of_zeta(funnel, t, lam):
    gamma = lam * funnel.xi(t)
    h = 1e-6 * funnel.xi(t)
    fd = (funnel.zeta(gamma + h, t) - funnel.zeta(gamma - h, t)) / (2 * h)
    assert funnel.eta(gamma, t) == pytest.approx(fd, rel=1e-7)
    assert funnel.eta(gamma, t) > 0


def test_eta_hand_value():
    t, gamma = 1.0, -0.1
    xi = 2.8 * math.exp(-1.0) + 0.2
    lam = gamma / xi
    expected = 1.0 / (2 * xi) * (1.0 / (lam + 0.8) + 1.0 / (1.0 - lam))
    assert F.eta(gamma, t) == pytest.approx(expected, rel=1e-14)


@pytest.mark.parametrize("funnel", [F, ASYM])
def test_z1_zero_at_zero_error(funnel):
    t = np.linspace(0, 10, 11)
    np.testing.assert_allclose(funnel.z1(np.zeros_like(t), t), 0.0, atol=1e-15)
    # and zeta(0) itself is 1/2 ln(s_min/s_max), not 0, when the funnel is asymmetric
    assert funnel.zeta(0.0, 0.0) == pytest.approx(0.5 * math.log(funnel.s_min / funnel.s_max))


def test_xi_limits_and_derivative():
    assert F.xi(0.0) == pytest.approx(3.0, rel=1e-15)
    assert F.xi(60.0) == pytest.approx(0.2, rel=1e-12)
    assert F.xi(np.inf) == 0.2
    t, h = 1.3, 1e-6
    assert F.xi_dot(t) == pytest.approx((F.xi(t + h) - F.xi(t - h)) / (2 * h), rel=1e-8)
    assert F.lower(0.0) == pytest.approx(-0.8 * 3.0)
    assert F.upper(0.0) == pytest.approx(1.0 * 3.0)
    assert F.settle_time(0.01) == pytest.approx(math.log(100.0))


def test_margin_values():
    xi0 = 3.0
    # centre of the funnel (lam = (s_max - s_min)/2) has margin 1/2
    centre = 0.5 * (1.0 - 0.8) * xi0
    assert F.margin(centre, 0.0) == pytest.approx(0.5)
    assert F.margin(0.0, 0.0) == pytest.approx(0.8 / 1.8)
    assert F.margin(1.0 * xi0, 0.0) == pytest.approx(0.0, abs=1e-15)
    assert F.margin(-0.8 * xi0, 0.0) == pytest.approx(0.0, abs=1e-15)
    assert F.margin(2.0 * xi0, 0.0) < 0
    assert F.margin(-1.0 * xi0, 0.0) < 0


def test_nan_outside():
    for gamma in (3.0001, 10.0, -2.41, -100.0):
        assert np.isnan(F.zeta(gamma, 0.0)) or np.isinf(F.zeta(gamma, 0.0))
    assert np.isnan(F.zeta(np.array([5.0, -5.0]), 0.0)).all()
    assert np.isfinite(F.zeta(np.array([2.9, -2.3]), 0.0)).all()


@pytest.mark.parametrize(
    ("kwargs", "key", "word"),
    [
        ({"xi_0": 0.2}, "xi_0", "xi_inf"),
        ({"xi_0": 0.1}, "xi_0", "xi_inf"),
        ({"xi_inf": 0.0}, "xi_inf", "> 0"),
        ({"a": 0.0}, "a", "> 0"),
        ({"a": -1.0}, "a", "> 0"),
        ({"s_min": 0.0}, "s_min", "> 0"),
        ({"s_max": -1.0}, "s_max", "> 0"),
        ({"xi_0": float("nan")}, "xi_0", "finite"),
        ({"a": float("inf")}, "a", "finite"),
        ({"a": "1"}, "a", "number"),
        ({"a": True}, "a", "number"),
    ],
)
def test_api_rejects(kwargs, key, word):
    args = {"xi_0": 3.0, "xi_inf": 0.2, "a": 1.0, "s_min": 0.8, "s_max": 1.0, **kwargs}
    with pytest.raises(ScenarioError) as info:
        Funnel(**args)
    assert info.value.key == key
    assert word in str(info.value)
