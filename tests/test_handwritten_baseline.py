"""The hand-written baseline of the benchmarks agrees with the reference engine."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

import mtnftc

PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "handwritten_ex1.py"


@pytest.fixture(scope="module")
def baseline():
    spec = importlib.util.spec_from_file_location("handwritten_ex1", PATH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("t_final", [6.0, 26.0])  # a switch; then the faults and E too
def test_same_trajectory_as_the_reference_engine(baseline, t_final):
    t, y, nfev = baseline._run(t_final)
    sc = mtnftc.load_scenario("paper-example-1", [f"simulation.t_final={t_final}"])
    res = mtnftc.simulate(sc, engine="reference")
    assert res.status == "completed"
    assert t[0] == 0.0 and t[-1] == t_final and np.all(np.diff(t) > 0)
    assert t.size == round(t_final / 0.01) + 1
    ref = baseline.reference_on_grid(res, t)
    assert np.max(np.abs(y[0] - ref)) < 1e-8
    for name, row in (("x2", 1), ("betahat_3", 5), ("betahat", 6)):
        index = np.searchsorted(res.t, t)
        assert np.max(np.abs(y[row] - res[name][index])) < 1e-6 * (1 + np.max(np.abs(y[row])))
    assert nfev == res.n_rhs  # the same RK45 steps


def test_data_matches_the_scenario(baseline, example1):
    sc = example1
    assert baseline.X0 == tuple(sc.plant.x0)
    assert baseline.T_FINAL == sc.simulation.t_final
    assert baseline.OUTPUT_DT == sc.simulation.output_dt
    assert (baseline.RTOL, baseline.ATOL) == (sc.simulation.rtol, sc.simulation.atol)
    rows = {(r["phase"], r["mode"]): r for r in sc.derived()}
    for (phase, mode), row in rows.items():
        assert baseline.h_prime(mode, phase) == pytest.approx(row["h_prime"])
        assert baseline.locked_sum(mode, phase) == pytest.approx(row["locked_sum"])
    assert [s[0] for s in baseline.segments()[1:]] == sc.breakpoints()
