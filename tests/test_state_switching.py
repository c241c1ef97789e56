"""State-dependent switching: regions, hysteresis, dwell time, the Zeno cap, both engines.

The switch instants are events located on the step's interpolant, so where a region is
left its condition must read exactly its threshold there (plus or minus the
hysteresis), in both engines, and the two engines must agree on every instant.
"""

from __future__ import annotations

import numpy as np
import pytest

import mtnftc
from mtnftc.errors import ScenarioError
from mtnftc.scenario.files import scenario_from_dict, scenario_to_dict
from mtnftc.simulation.plotting import switching_times
from mtnftc.system.switching import StateSwitching, parse_condition


def _example1(switching: dict, t_final: float = 20.0) -> mtnftc.Scenario:
    data = scenario_to_dict(mtnftc.load_scenario("paper-example-1"))
    data["switching"] = switching
    data["simulation"]["t_final"] = t_final
    return scenario_from_dict(data, "state-switched example 1")


def _sliding(**switching) -> mtnftc.Scenario:
    """Two modes whose drifts point at x1 = 0.5 from both sides: a sliding surface."""
    data = {
        "name": "sliding",
        "plant": {
            "x0": [0.1, 0.0],
            "modes": [
                {"h": ["1.0"], "l": ["4*x1", "0.5*x1"], "hbar": [1.0]},
                {"h": ["1.0"], "l": ["-4*x1", "-0.5*x1"], "hbar": [1.0]},
            ],
        },
        "actuators": {"rho": [1.0]},
        "reference": {"y_d": "0.5"},
        "funnel": {"xi_0": 2.0, "xi_inf": 0.1, "a": 1.0, "s_min": 1.0, "s_max": 1.0},
        "controller": {"q_m": 0.8, "mu": [3.0, 3.0]},
        "switching": {
            "kind": "state",
            "regions": [{"mode": 2, "when": "x1 > 0.5"}, {"mode": 1}],
            **switching,
        },
        "simulation": {"t_final": 6.0},
    }
    return scenario_from_dict(data, "sliding")


def _both(sc):
    ref = mtnftc.simulate(sc, engine="reference")
    com = mtnftc.simulate(sc, engine="compiled")
    assert com.status == ref.status, (com.message, ref.message)
    assert com.t.shape == ref.t.shape
    np.testing.assert_allclose(com.t, ref.t, rtol=0, atol=1e-9)
    assert np.max(np.abs(com["y"] - ref["y"])) < 1e-8
    np.testing.assert_array_equal(com["sigma"], ref["sigma"])
    return ref, com


def test_switches_where_the_condition_crosses_its_threshold_with_hysteresis():
    sc = _example1(
        {
            "kind": "state",
            "regions": [{"mode": 2, "when": "x1 + 0.5*x2 > 0.2"}, {"mode": 1}],
            "hysteresis": 0.035,
        }
    )
    for res in _both(sc):
        times = switching_times(res)
        assert times.size >= 2
        sigma = res["sigma"]
        for t in times:
            k = int(np.searchsorted(res.t, t))  # the piece's end (the switch) is at res.t[k]
            g = res["x1"][k] + 0.5 * res["x2"][k] - 0.2
            before, after = sigma[k], sigma[k + 1]
            expected = 0.035 if (before, after) == (1.0, 2.0) else -0.035
            assert g == pytest.approx(expected, abs=1e-9)
            assert before != after


def test_engines_agree_with_a_dwell_time_and_faults():
    sc = _example1(
        {
            "kind": "state",
            "regions": [{"mode": 1, "when": "x2 < -0.05"}, {"mode": 2}],
            "min_dwell": 0.75,
        },
        t_final=30.0,
    )
    ref, _ = _both(sc)
    times = switching_times(ref)
    assert times.size >= 3
    assert np.min(np.diff(times)) >= 0.75 - 1e-12


def test_a_chattering_switch_ends_as_zeno_in_both_engines():
    ref, com = _both(_sliding(max_switches=25))
    assert ref.status == "zeno"
    assert "more than max_switches = 25 switches" in com.message


def test_hysteresis_and_dwell_stop_the_chattering():
    for settings in ({"hysteresis": 0.01}, {"min_dwell": 0.05}):
        ref, com = _both(_sliding(**settings))
        assert ref.status == "completed"
        times = switching_times(com)
        gap = settings.get("min_dwell", 0.0)
        assert times.size > 10 and np.min(np.diff(times)) >= gap - 1e-12


def test_a_batch_runs_state_switched_variants():
    base = _sliding(hysteresis=0.01)
    batch = mtnftc.simulate_many(base, {"switching.hysteresis": [0.01, 0.03]})
    for i, h in enumerate((0.01, 0.03)):
        one = mtnftc.simulate(_sliding(hysteresis=h))
        assert batch["status"][i] == one.status
        assert batch["control_energy"][i] == pytest.approx(one.metrics["control_energy"])


def test_conditions_parse_to_g():
    import sympy as sp

    x1, x2 = sp.symbols("x1 x2", real=True)
    assert sp.simplify(parse_condition("x1 > 0.2", "k") - (x1 - 0.2)) == 0
    assert sp.simplify(parse_condition("2*x2 <= x1**2", "k") - (x1**2 - 2 * x2)) == 0
    sw = StateSwitching(((2, "x1 > 0.2"), (3, "x2 < 0"), (1, None)), hysteresis=0.1)
    assert sw.region_of(np.array([-0.3, 0.4])) == 1
    assert sw.stay(np.array([-0.05, 0.4]), 0) == (pytest.approx(0.05), -1)
    assert sw.stay(np.array([0.25, 0.4]), 1) == (pytest.approx(-0.15), 0)


@pytest.mark.parametrize(
    ("switching", "match"),
    [
        ({"regions": [{"mode": 2, "when": "x1 > 0"}]}, r"regions\[0\]\.when: the last region"),
        ({"regions": [{"mode": 2}, {"mode": 1}]}, r"regions\[0\]\.when: only the last"),
        ({"regions": [{"mode": 2, "when": "x1 + 1"}, {"mode": 1}]}, "one comparison"),
        ({"regions": [{"mode": 2, "when": "0 < x1 < 1"}, {"mode": 1}]}, "one comparison"),
        ({"regions": [{"mode": 2, "when": "x1 == 1"}, {"mode": 1}]}, ">, >=, < or <="),
        ({"regions": [{"mode": 2, "when": "x5 > 1"}, {"mode": 1}]}, "names the state x5"),
        ({"regions": [{"mode": 2, "when": "y > 1"}, {"mode": 1}]}, "regions\\[0\\]\\.when"),
        (  # user text is parsed, never evaluated
            {"regions": [{"mode": 2, "when": "__import__('os').getpid() > 0"}, {"mode": 1}]},
            "regions\\[0\\]\\.when",
        ),
        ({"regions": [{"mode": 3, "when": "x1 > 1"}, {"mode": 1}]}, "names mode 3"),
        ({"regions": [{"mode": 2, "when": "x1 > 1"}, {"mode": 1}], "hysteresis": -1}, "hyst"),
        ({"regions": [{"mode": 2, "when": "x1 > 1"}, {"mode": 1}], "max_switches": 0}, "max_"),
        ({"regions": [{"mode": 2, "when": "x1 > 1", "then": 3}, {"mode": 1}]}, "unknown key"),
    ],
)
def test_bad_state_switching_is_a_one_line_error(switching, match):
    with pytest.raises(ScenarioError, match=match) as info:
        _example1({"kind": "state", **switching})
    assert "\n" not in str(info.value)


def test_state_switching_round_trips():
    sc = _sliding(hysteresis=0.02, min_dwell=0.1, max_switches=77)
    again = scenario_from_dict(scenario_to_dict(sc), "again")
    assert again.switching == sc.switching
    assert again.switching.conditions == sc.switching.conditions
