"""SimulationResult and metrics: series, definitions, determinism, JSON."""

from __future__ import annotations

import json

import numpy as np
import pytest

import mtnftc


@pytest.fixture(scope="module")
def short_run():
    sc = mtnftc.load_scenario("paper-example-1", ["simulation.t_final=6"])
    return mtnftc.simulate(sc, engine="reference")


def test_required_series_in_order(short_run):
    expected = [
        "y",
        "y_d",
        "gamma",
        "funnel_lower",
        "funnel_upper",
        "sigma",
        "x1",
        "x2",
        "x3",
        "u1",
        "u2",
        "v1",
        "v2",
        "v0",
        "v_F",
        "z1",
        "z2",
        "z3",
        "betahat_1",
        "betahat_2",
        "betahat_3",
        "betahat",
    ]
    assert short_run.names[: len(expected)] == expected
    for name in ["t", *expected]:
        assert short_run[name].shape == short_run.t.shape


def test_breakpoints_appear_on_both_sides(short_run):
    # periodic switching every 4 s: the time 4 appears twice, once per mode
    at = np.flatnonzero(short_run.t == 4.0)
    assert at.size == 2
    assert list(short_run["sigma"][at]) == [1.0, 2.0]
    # the state is continuous across the switch, the mode-dependent input is not
    assert short_run["x3"][at[0]] == short_run["x3"][at[1]]


def test_series_obey_their_definitions(short_run):
    r = short_run
    np.testing.assert_allclose(r["gamma"], r["y"] - r["y_d"], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(r["y"], r["x1"])
    np.testing.assert_allclose(r["v0"], r["u1"])  # rho = 1
    healthy = r.t < 15
    np.testing.assert_allclose(r["v1"][healthy], r["u1"][healthy])
    t = np.linspace(0, 6, 7)
    np.testing.assert_allclose(
        0.5 * (np.sin(0.5 * t) + np.sin(0.25 * t)),
        np.interp(t, r.t, r["y_d"]),
        atol=1e-12,
    )


def test_metrics_match_independent_computation(short_run):
    r, m = short_run, short_run.metrics
    u2 = r["u1"] ** 2 + r["u2"] ** 2
    energy = np.sum(0.5 * (u2[1:] + u2[:-1]) * np.diff(r.t))
    assert m["control_energy"] == pytest.approx(energy, rel=1e-12)
    settled = r.t >= np.log(100.0) / 1.0
    assert m["max_abs_tracking_error"] == pytest.approx(np.max(np.abs(r["gamma"][settled])))
    assert m["rms_tracking_error"] == pytest.approx(np.sqrt(np.mean(r["gamma"][settled] ** 2)))
    lam = r["gamma"] / r["xi"]
    margin = np.minimum(lam + 0.8, 1.0 - lam) / 1.8
    assert m["min_funnel_margin"] <= np.min(margin) + 1e-15
    assert m["funnel_kept"] is True
    assert m["max_abs_input"] == [
        pytest.approx(np.max(np.abs(r["u1"]))),
        pytest.approx(np.max(np.abs(r["u2"]))),
    ]
    assert m["max_abs_state"] == pytest.approx(max(np.max(np.abs(r[f"x{i}"])) for i in (1, 2, 3)))
    assert m["n_steps"] == r.n_steps > 0
    assert m["n_rhs"] >= 6 * m["n_steps"]


def test_metrics_json_is_strict_json(short_run):
    text = short_run.metrics_json()
    data = json.loads(text)  # strict parser: no NaN tokens
    assert data["status"] == "completed"
    assert "NaN" not in text and "Infinity" not in text


def test_same_scenario_gives_bit_identical_metrics():
    overrides = [
        "simulation.t_final=3",
        'switching={kind = "random", min_dwell = 0.3, max_dwell = 0.9, seed = 11}',
    ]
    a = mtnftc.simulate(mtnftc.load_scenario("paper-example-1", overrides), engine="reference")
    b = mtnftc.simulate(mtnftc.load_scenario("paper-example-1", overrides), engine="reference")
    assert a.metrics_json() == b.metrics_json()
    np.testing.assert_array_equal(a["y"], b["y"])


def test_unknown_series_names_the_available_ones(short_run):
    with pytest.raises(KeyError, match="available: t, y"):
        short_run["nope"]
