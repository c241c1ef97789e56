"""A warm run: what a Scenario's runs share is prepared once, and the results do not change.

``simulate()`` of the compiled engine keeps a scenario's method, model, segments and
packed arrays while the Scenario object lives (it is frozen), and builds the metrics
dict of a result when it is first read.
"""

from __future__ import annotations

import gc

import numpy as np

import mtnftc
from mtnftc.simulation.engines import compiled
from mtnftc.simulation.engines.closed_loop import ClosedLoop
from mtnftc.simulation.metrics import compute_metrics


def _arrays(res) -> list[np.ndarray]:
    return [res.t, res.step_t, *(res[name] for name in res.names)]


def test_a_second_run_of_a_scenario_reuses_its_preparation_and_agrees():
    sc = mtnftc.load_scenario("paper-example-2").with_options(t_final=3.5)
    first = mtnftc.simulate(sc, engine="compiled")
    prepared = compiled._prepare(ClosedLoop(sc))
    second = mtnftc.simulate(sc, engine="compiled")
    assert compiled._prepare(ClosedLoop(sc)) is prepared
    for a, b in zip(_arrays(first), _arrays(second), strict=True):
        np.testing.assert_array_equal(a, b)
    assert first.metrics == second.metrics
    # another scenario (other options) is prepared for itself
    other = sc.with_options(t_final=2.5)
    assert compiled._prepare(ClosedLoop(other)) is not prepared
    assert mtnftc.simulate(other, engine="compiled").t_end == 2.5


def test_a_prepared_scenario_is_dropped_with_it():
    sc = mtnftc.load_scenario("paper-example-2").with_options(t_final=1.25)
    mtnftc.simulate(sc, engine="compiled")
    key = id(sc)
    assert key in compiled._PREPARED
    del sc
    gc.collect()
    assert key not in compiled._PREPARED


def test_the_metrics_are_made_when_first_read_and_are_the_same():
    sc = mtnftc.load_scenario("paper-example-1").with_options(t_final=2.0)
    res = mtnftc.simulate(sc, engine="compiled")
    assert "metrics" not in vars(res)
    expected = compute_metrics(res, res._folded)
    assert res.metrics == expected and "metrics" in vars(res)
    assert res.metrics["n_rhs"] == res.n_rhs and res.metrics["status"] == "completed"
