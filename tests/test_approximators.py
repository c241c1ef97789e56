"""RBF and fuzzy grid networks: their norm, their settings, and both engines with them."""

from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_kernel_rhs import check_random_states

import mtnftc
from mtnftc.control.approximators import FuzzyBasis, RBFNetwork, grid_centres
from mtnftc.errors import ScenarioError
from mtnftc.scenario.files import scenario_to_toml

CENTRES = (-1.7, -0.45, 0.3, 1.15)
WIDTH = 0.65


def _textbook_rbf(chi, centres, width):
    """S^T S from the nodes themselves: exp(-||Z - c_l||^2 / w^2) over the whole grid."""
    total = 0.0
    for node in itertools.product(centres, repeat=len(chi)):
        s = np.exp(-np.sum((np.asarray(chi) - np.asarray(node)) ** 2) / width**2)
        total += s * s
    return total


def _textbook_fuzzy(chi, centres, width):
    """S^T S of the normalised rule firing strengths, memberships not rescaled."""
    strengths = [
        np.prod([np.exp(-((z - c) ** 2) / width**2) for z, c in zip(chi, rule, strict=True)])
        for rule in itertools.product(centres, repeat=len(chi))
    ]
    phi = np.asarray(strengths) / np.sum(strengths)
    return float(np.sum(phi * phi))


@pytest.mark.parametrize("q", [1, 2, 3])
def test_norm_is_the_sum_over_the_grid(q):
    rng = np.random.default_rng(q)
    chi = rng.normal(scale=1.3, size=(q, 6))
    rbf, fuzzy = RBFNetwork(CENTRES, WIDTH), FuzzyBasis(CENTRES, WIDTH)
    for k in range(chi.shape[1]):
        z = chi[:, k]
        assert rbf.norm_sq(z) == pytest.approx(_textbook_rbf(z, CENTRES, WIDTH), rel=1e-13)
        assert fuzzy.norm_sq(z) == pytest.approx(_textbook_fuzzy(z, CENTRES, WIDTH), rel=1e-13)
    for net in (rbf, fuzzy):  # the nodes themselves, and their number
        features = net.features(chi)
        assert features.shape == (len(CENTRES) ** q, 6) == (net.size(q), 6)
        np.testing.assert_allclose(np.sum(features**2, axis=0), net.norm_sq(chi), rtol=1e-13)
    np.testing.assert_allclose(np.sum(fuzzy.features(chi), axis=0), 1.0, rtol=1e-14)


def test_fuzzy_norm_stays_finite_far_from_the_grid():
    # exp(-(60 / 0.65)^2) underflows to 0 for every centre: rescaled, the nearest rule
    # fires alone on that input, whose factor is then 1.
    fuzzy = FuzzyBasis(CENTRES, WIDTH)
    far, near = np.array([60.0, 0.2]), np.array([0.2])
    assert fuzzy.norm_sq(far) == pytest.approx(fuzzy.norm_sq(near), rel=1e-14)
    assert RBFNetwork(CENTRES, WIDTH).norm_sq(far) == 0.0


def test_grid_and_default_width():
    assert grid_centres(-1.0, 2.0, 4) == (-1.0, 0.0, 1.0, 2.0)
    assert RBFNetwork((-1.0, 0.5, 2.0)).width == pytest.approx(1.5)
    assert FuzzyBasis((0.25,), 0.4).size(3) == 1


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: RBFNetwork(()), "1 to 64 centres"),
        (lambda: RBFNetwork(tuple(range(65))), "1 to 64 centres"),
        (lambda: FuzzyBasis((0.5, 0.5)), "distinct"),
        (lambda: RBFNetwork((0.5,)), "give the width"),
        (lambda: RBFNetwork((0.0, 1.0), -0.5), "must be > 0"),
        (lambda: FuzzyBasis((0.0, float("nan")), 1.0), "finite"),
        (lambda: grid_centres(1.0, 1.0, 3), "must be > low"),
        (lambda: grid_centres(0.0, 1.0, 0), ">= 1"),
    ],
)
def test_bad_networks(make, match):
    with pytest.raises(ScenarioError, match=match):
        make()


def _with(sc, table: str):
    return mtnftc.load_scenario(
        sc, overrides=[f"controller.approximator={table}"], unset=["controller.mtn"]
    )


def test_scenario_file_tables_round_trip(tmp_path):
    sc = _with("paper-example-1", '{kind="fuzzy", centres={low=-2, high=2, num=5}, width=0.8}')
    assert sc.controller.basis == FuzzyBasis((-2.0, -1.0, 0.0, 1.0, 2.0), 0.8)
    (tmp_path / "fuzzy.toml").write_text(scenario_to_toml(sc), encoding="utf-8")
    again = mtnftc.load_scenario(tmp_path / "fuzzy.toml")
    assert again.controller == sc.controller
    listed = _with("paper-example-1", '{kind="rbf", centres=[-1.5, 0.25, 2.0], inputs="states"}')
    assert listed.controller.basis == RBFNetwork((-1.5, 0.25, 2.0), 1.75)
    assert listed.controller.inputs == "states"
    # The MTN through the new table is the old [controller.mtn].
    old = mtnftc.load_scenario("paper-example-1", overrides=["controller.mtn.order=3"])
    new = _with("paper-example-1", '{kind="mtn", basis="pure", order=3}')
    assert new.controller == old.controller
    assert "[controller.mtn]" in scenario_to_toml(old)


@pytest.mark.parametrize(
    ("table", "match"),
    [
        ('{kind="tree"}', "controller.approximator.kind: must be one of mtn, rbf, fuzzy"),
        ('{kind="rbf"}', "controller.approximator.centres: missing required key"),
        ('{kind="rbf", centres=[0.0, 1.0], order=3}', "unknown key 'order'"),
        ('{kind="rbf", centres={low=0, high=1}}', "centres.num: missing required key"),
        ('{kind="fuzzy", centres=[0.0, 1.0], width=0}', "approximator.width: must be > 0"),
        ('{kind="rbf", centres="wide"}', "approximator.centres: expected a list"),
    ],
)
def test_scenario_file_rejections(table, match):
    with pytest.raises(ScenarioError, match=match):
        _with("paper-example-1", table)


def test_both_tables_are_refused():
    with pytest.raises(ScenarioError, match="not both"):
        mtnftc.load_scenario("paper-example-1", overrides=['controller.approximator={kind="mtn"}'])


gain = st.floats(0.15, 0.85) | st.floats(1.2, 9.0)


@settings(max_examples=20, deadline=None)
@given(
    name=st.sampled_from(["paper-example-1", "paper-example-2", "demo-4state"]),
    kind=st.sampled_from([RBFNetwork, FuzzyBasis]),
    centres=st.lists(st.floats(-3.0, 3.0), min_size=1, max_size=7, unique=True),
    width=gain,
    mu=gain,
    c=gain,
    inputs=st.sampled_from(["errors", "states", "errors+reference", "states+reference"]),
    seed=st.integers(0, 2**32 - 1),
)
def test_compiled_rhs_is_the_numpy_rhs(name, kind, centres, width, mu, c, inputs, seed):
    base = mtnftc.load_scenario(name)
    n = base.n
    sc = replace(
        base,
        controller=replace(
            base.controller,
            mu=tuple(mu * (1 + 0.3 * i) for i in range(n)),
            c=tuple(c * (1 + 0.2 * i) for i in range(n)),
            basis=kind(tuple(centres), width),
            inputs=inputs,
        ),
    )
    check_random_states(sc, seed, scale=0.3)


@pytest.mark.parametrize(
    "table",
    [
        '{kind="rbf", centres={low=-6, high=6, num=9}, width=1.5}',
        '{kind="rbf", centres={low=-2, high=2, num=5}, width=1.5, inputs="states"}',
    ],
)
def test_engines_agree_on_a_run(table):
    sc = _with("paper-example-1", table).with_options(t_final=8.0)
    com = mtnftc.simulate(sc, engine="compiled")
    ref = mtnftc.simulate(sc, engine="reference")
    assert com.status == ref.status == "completed"
    assert com.n_steps == ref.n_steps
    for name in ("y", "x3", "betahat_2", "betahat"):
        np.testing.assert_allclose(com[name], ref[name], rtol=1e-9, atol=1e-12, err_msg=name)
    np.testing.assert_allclose(com["v0"], ref["v0"], rtol=1e-9, atol=1e-9)
    batch = mtnftc.simulate_many(sc, {"controller.mu[0]": [sc.controller.mu[0], 11.5]})
    assert batch["n_steps"][0] == com.n_steps
    assert batch["min_funnel_margin"][0] == pytest.approx(
        com.metrics["min_funnel_margin"], rel=1e-12
    )
