"""Sweep specs: axes, combinations, seeds and the checks of every key path (no simulation)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from mtnftc.errors import ScenarioError
from mtnftc.studies.sweep.paths import check_path
from mtnftc.studies.sweep.spec import plan_from_dict
from mtnftc.studies.sweep.variants import variants

EX1 = "paper-example-1"


def _plan(axes, **top):
    return plan_from_dict({"scenario": EX1, "axis": axes, **top})


def test_product_is_itertools_product_first_axis_slowest():
    plan = _plan(
        [
            {"path": "actuators.faults[0].time", "values": [5.0, 10.0]},
            {"path": "actuators.faults[0].w", "range": {"start": 0.2, "stop": 1.0, "num": 3}},
            {"path": "funnel.a", "range": {"start": 0.1, "stop": 10.0, "num": 3, "scale": "log"}},
        ]
    )
    assert plan.total == 18
    got = variants(plan, 0, 18)["values"]
    rows = list(zip(*got.values(), strict=True))
    expected = itertools.product([5.0, 10.0], np.linspace(0.2, 1.0, 3), [0.1, 1.0, 10.0])
    for row, want in zip(rows, expected, strict=True):
        np.testing.assert_allclose(row, want, rtol=1e-15)
    # any range of ids gives the same values as the whole
    part = variants(plan, 7, 11)["values"]
    assert part["actuators.faults[0].w"] == got["actuators.faults[0].w"][7:11]


def test_zip_and_its_lengths():
    plan = _plan(
        [
            {"path": "actuators.faults[0].time", "values": [5.0, 10.0, 12.0]},
            {"path": "funnel.a", "values": [1.0, 2.0, 3.0]},
        ],
        combine="zip",
    )
    assert plan.total == 3
    assert variants(plan, 0, 3)["values"]["funnel.a"] == [1.0, 2.0, 3.0]
    with pytest.raises(ScenarioError, match=r"zipped axes need equal lengths: .* has 3, .* has 2"):
        _plan(
            [
                {"path": "funnel.a", "values": [1.0, 2.0, 3.0]},
                {"path": "funnel.xi_0", "values": [3.0, 4.0]},
            ],
            combine="zip",
        )


def test_seeds_are_spawned_children_of_the_master_seed_and_draws_follow():
    plan = _plan(
        [
            {"path": "actuators.faults[0].time", "uniform": [2.0, 20.0]},
            {"path": "actuators.faults[0].w", "choice": [0.25, 0.5, 0.75]},
        ],
        monte_carlo=5,
        seed=1234,
    )
    assert plan.total == 5
    v = variants(plan, 0, 5)
    children = np.random.SeedSequence(1234).spawn(5)
    for i, child in enumerate(children):
        assert v["seed"][i] == int(child.generate_state(1, np.uint64)[0] >> np.uint64(1))
        rng = np.random.default_rng(child)
        assert v["values"]["actuators.faults[0].time"][i] == rng.uniform(2.0, 20.0)
        assert v["values"]["actuators.faults[0].w"][i] == [0.25, 0.5, 0.75][rng.integers(3)]
    assert variants(plan, 3, 5)["seed"].tolist() == v["seed"][3:].tolist()
    assert _plan([{"path": "funnel.a", "uniform": [1.0, 2.0]}]).seed == 0  # the default


def test_monte_carlo_repeats_each_point():
    plan = _plan([{"path": "funnel.a", "values": [1.0, 2.0]}], monte_carlo=3)
    v = variants(plan, 0, plan.total)
    assert v["point"].tolist() == [0, 0, 0, 1, 1, 1]
    assert v["repeat"].tolist() == [0, 1, 2, 0, 1, 2]
    assert v["values"]["funnel.a"] == [1.0, 1.0, 1.0, 2.0, 2.0, 2.0]
    assert len(set(v["seed"].tolist())) == 6


def test_latin_hypercube_is_stratified_on_every_axis():
    n = 40
    plan = _plan(
        [
            {"path": "actuators.faults[0].time", "uniform": [0.0 + 1.0, 41.0]},
            {"path": "funnel.a", "range": {"start": 0.5, "stop": 4.5, "num": 2}},
        ],
        combine="lhs",
        samples=n,
        seed=3,
    )
    v = variants(plan, 0, n)["values"]
    strata_t = np.floor(np.asarray(v["actuators.faults[0].time"]) - 1.0).astype(int)
    strata_a = np.floor((np.asarray(v["funnel.a"]) - 0.5) / 4.0 * n).astype(int)
    assert sorted(strata_t) == list(range(n))  # one point in each of n equal strata
    assert sorted(strata_a) == list(range(n))
    again = variants(plan, 10, 12)["values"]  # any range of ids: the same points
    assert again["funnel.a"] == v["funnel.a"][10:12]


def test_sobol_points_in_bounds_and_integers_and_normal():
    plan = _plan(
        [
            {"path": "controller.mtn.order", "integers": [1, 3]},
            {"path": "funnel.a", "normal": {"mean": 2.0, "std": 0.1}},
            {"path": "actuators.faults[0].w", "loguniform": [0.1, 1.0]},
        ],
        combine="sobol",
        samples=64,
    )
    v = variants(plan, 0, 64)["values"]
    assert set(v["controller.mtn.order"]) == {1, 2, 3}
    assert 0.1 <= min(v["actuators.faults[0].w"]) and max(v["actuators.faults[0].w"]) <= 1.0
    a = np.asarray(v["funnel.a"])
    assert abs(a.mean() - 2.0) < 0.02 and 0.07 < a.std() < 0.13
    assert plan.group_paths == ("controller.mtn.order",)  # structural: grouped


@pytest.mark.parametrize(
    ("axes", "top", "message"),
    [
        (
            [{"path": "switching.seed", "values": [1, 2]}],
            {},
            "switching.seed: this scenario switches periodically; seeds exist for random "
            "switching",
        ),
        (
            [{"path": "actuators.faults[2].time", "values": [1.0]}],
            {},
            "actuators.faults[2]: the scenario has 2 faults",
        ),
        (
            [{"path": "actuators.faults[1].w", "values": [0.5]}],
            {},
            "actuators.faults[1].w: this fault is a lock-in-place; w exists for "
            "loss-of-effectiveness and bias faults",
        ),
        (
            [{"path": "plant.modes[2].hbar[0]", "values": [1.0]}],
            {},
            "plant.modes[2]: the scenario has 2 modes",
        ),
        (
            [{"path": "controller.mu[3]", "values": [1.0]}],
            {},
            "controller.mu[3]: the scenario has 3 values here",
        ),
        (
            [{"path": "funnel.b", "values": [1.0]}],
            {},
            "funnel.b: no such key (allowed: a, s_max, s_min, xi_0, xi_inf)",
        ),
        (
            [{"path": "switching.dwell", "values": [1.0]}],
            {"set": ['switching={kind="random", min_dwell=0.5, max_dwell=2.0, seed=0}']},
            "switching.dwell: this scenario switches randomly; dwells exist for periodic",
        ),
        (
            [{"path": "funnel.a", "uniform": [2.0, 1.0]}],
            {},
            "axis[0].uniform: expected low < high",
        ),
        ([{"path": "funnel.a"}], {}, "axis[0]: give exactly one of values, range"),
        ([{"path": "funnel.a", "values": [1.0]}], {"combine": "lhs"}, "samples: combine = 'lhs'"),
        ([{"path": "funnel.a", "values": [1.0]}], {"samples": 4}, "samples: only for combine"),
        ([{"path": "funnel.a", "values": [1.0]}], {"nope": 1}, "unknown key 'nope'"),
        (
            [{"path": "funnel.a", "values": [1.0]}, {"path": "funnel.a", "values": [2.0]}],
            {},
            "axis[1].path: funnel.a is swept twice",
        ),
    ],
)
def test_every_path_is_checked_with_a_reason(axes, top, message):
    with pytest.raises(ScenarioError) as info:
        _plan(axes, **top)
    assert message in str(info.value)
    assert str(info.value).startswith("<api>: ")
    assert "\n" not in str(info.value)


def test_a_path_valid_only_in_some_groups_names_them():
    axes = [
        {
            "path": "switching",
            "values": [
                {"kind": "random", "min_dwell": 0.5, "max_dwell": 2.0, "seed": 0},
                {"kind": "periodic", "dwell": 3.0},
            ],
        },
        {"path": "switching.min_dwell", "values": [0.5, 1.0]},
    ]
    with pytest.raises(
        ScenarioError,
        match=r"switching.min_dwell: this scenario switches "
        r"periodically; .* \(in the variants where switching = \{kind",
    ):
        _plan(axes)
    plan = _plan(axes[:1])
    assert plan.group_paths == ("switching",) and not plan.seed_switching


def test_missing_external_fault_is_explained():
    data = {"plant": {"x0": [0.0], "modes": []}}
    assert check_path(data, "plant.external_fault.time") == (
        "plant.external_fault",
        "the scenario has no external fault",
    )
    assert check_path(data, "plant.external_fault", leaf_may_be_new=True) is None
    assert check_path(data, "plant.x0[a]")[1].startswith("not a valid key path")


def test_base_scenario_errors_name_the_key():
    with pytest.raises(ScenarioError, match=r"scenario: cannot load .*no such file"):
        plan_from_dict({"scenario": "no-such-scenario.toml"})
    with pytest.raises(ScenarioError, match="scenario: missing required key"):
        plan_from_dict({"axis": []})
    with pytest.raises(ScenarioError, match=r"the base scenario is invalid: .*funnel\.a"):
        plan_from_dict({"scenario": EX1, "set": ["funnel.a=-1"]})


def test_a_fault_optional_key_left_unset_may_vary():
    from mtnftc import load_scenario, scenario_to_dict

    data = scenario_to_dict(load_scenario("paper-example-1"))
    # the loss of effectiveness has no ramp, no until: both may be swept
    for key in ("ramp", "until", "period", "repeat"):
        assert check_path(data, f"actuators.faults[0].{key}") is None
    assert check_path(data, "actuators.faults[1].until") is None
    where, why = check_path(data, "actuators.faults[1].ramp")  # a lock has no ramp
    assert where == "actuators.faults[1].ramp" and why.startswith("no such key")
