"""The compiled engine against the reference engine (the accuracy oracle).

Every run here compiles at most three scenario structures (both paper examples and
demo-4state); numba's disk cache makes later runs of the suite cheap.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import mtnftc
from mtnftc import LockInPlace, LossOfEffectiveness, PeriodicSwitching
from mtnftc.errors import ScenarioError
from mtnftc.simulation.engines import _kernels, compiled
from mtnftc.simulation.engines._layout import Seg
from mtnftc.simulation.engines._model import model_of
from mtnftc.simulation.engines._packing import segment_table
from mtnftc.simulation.engines.closed_loop import ClosedLoop


def _bound(res, rtol: float, atol: float) -> float:
    """An engine-agreement bound derived from the tolerances (both engines err by that)."""
    scale = float(np.max(np.abs(res["y"])))
    return 100.0 * (rtol * (1.0 + scale) + atol)


def _agree(sc, **kw):
    ref = mtnftc.simulate(sc, engine="reference", **kw)
    com = mtnftc.simulate(sc, engine="compiled", **kw)
    assert com.engine == "compiled (RK45)"
    assert com.status == ref.status, (com.message, ref.message)
    assert com.t.shape == ref.t.shape
    np.testing.assert_allclose(com.t, ref.t, rtol=1e-6)  # grid exact; stop times to rounding
    o = com.scenario.simulation
    assert np.max(np.abs(com["y"] - ref["y"])) <= _bound(ref, o.rtol, o.atol)
    assert abs(com.n_steps - ref.n_steps) <= max(2, 0.02 * ref.n_steps)
    return com, ref


@pytest.fixture(scope="module")
def example1():
    return mtnftc.load_scenario("paper-example-1")


@pytest.mark.parametrize("name", ["paper-example-1", "paper-example-2", "demo-4state"])
def test_engines_agree_short(name):
    sc = mtnftc.load_scenario(name)
    _agree(sc, t_final=6.0)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper-example-1", "paper-example-2", "demo-4state"])
def test_engines_agree_full_horizon(name):
    com, ref = _agree(mtnftc.load_scenario(name))
    assert com.status == "completed"
    for key in ("min_funnel_margin", "rms_tracking_error", "max_abs_state", "control_energy"):
        assert com.metrics[key] == pytest.approx(ref.metrics[key], rel=1e-6)


def test_funnel_violation_agrees(example1):
    sc = replace(
        example1,
        funnel=replace(example1.funnel, a=10.0, xi_inf=0.01),
        controller=replace(example1.controller, mu=(0.1, 0.1, 0.1)),
        plant=replace(example1.plant, x0=(1.0, 2.0, 2.0)),
    ).with_options(t_final=1.0)
    com, ref = _agree(sc)
    assert com.status == "funnel_violated"
    assert com.event["time"] == pytest.approx(ref.event["time"], rel=1e-9, abs=1e-12)
    assert com.metrics["funnel_kept"] is False
    assert com.message == ref.message


def test_divergence_bound_and_max_steps(example1):
    sc = example1.with_options(t_final=2.0)
    for kw in ({"divergence_bound": 1.0}, {"max_steps": 50}):
        ref = mtnftc.simulate(sc, engine="reference", **kw)
        com = mtnftc.simulate(sc, engine="compiled", **kw)
        assert (com.status, com.message) == (ref.status, ref.message)
        assert com.t_end == pytest.approx(ref.t_end, rel=1e-5)


@settings(
    max_examples=6, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    mu=st.tuples(*[st.floats(2.0, 20.0)] * 3),
    x1=st.floats(-0.5, 0.5),
    a=st.floats(0.5, 3.0),
    dwell=st.floats(0.3, 2.0),
    fault_time=st.floats(0.2, 2.5),
    w=st.floats(0.2, 1.0),
    vbar=st.floats(-5.0, 5.0),
    aware=st.booleans(),
    basis=st.sampled_from(["pure", "full"]),
    inputs=st.sampled_from(["errors", "states", "errors+reference"]),
)
def test_random_scenarios_agree(
    example1, mu, x1, a, dwell, fault_time, w, vbar, aware, basis, inputs
):
    # Random numbers on Example 1's structure: one compiled kernel serves them all.
    sc = replace(
        example1,
        plant=replace(example1.plant, x0=(x1, 0.0, 0.0)),
        funnel=replace(example1.funnel, a=a),
        controller=replace(
            example1.controller,
            mu=mu,
            fault_aware=aware,
            inputs=inputs,
            basis=mtnftc.MTNBasis(basis, 2),
        ),
        actuators=replace(
            example1.actuators,
            faults=(LossOfEffectiveness(1, fault_time, w), LockInPlace(2, fault_time, vbar)),
        ),
        switching=PeriodicSwitching(dwell, (1, 2)),
    ).with_options(t_final=3.0, max_steps=1500)
    ref = mtnftc.simulate(sc, engine="reference")
    if ref.status == "solver_failed":
        # Too stiff for the step budget: both engines stop, at slightly different times
        # (the step sequences of a stiff run drift apart at rounding level).
        assert mtnftc.simulate(sc, engine="compiled").status == "solver_failed"
        return
    _agree(sc)


@pytest.mark.parametrize("name", ["paper-example-1", "paper-example-2", "demo-4state"])
def test_segment_table_matches_closed_loop(name):
    sc = mtnftc.load_scenario(name)
    model = model_of(sc)
    segs = ClosedLoop(sc).segments()
    hbar = tuple(m.hbar for m in sc.plant.modes)
    table = segment_table(segs, model, hbar)
    # each mode's hbar_j from Seg.HBAR on, then the controller's stuck slots (none: -1)
    assert table.shape == (len(segs), Seg.HBAR + 2 * sc.p)
    for row, seg in zip(table, segs, strict=True):
        assert list(row[Seg.HBAR : Seg.HBAR + sc.p]) == list(hbar[seg.mode - 1])
        assert list(row[Seg.HBAR + sc.p :]) == [-1.0] * sc.p
        expected = {
            Seg.START: seg.start,
            Seg.END: seg.end,
            Seg.MODE: seg.mode,
            Seg.GROUP: model.groups[seg.mode - 1],
            Seg.OFFSET: model.offsets[seg.mode - 1],
            Seg.EXTERNAL: float(seg.external),
            Seg.H_PRIME: seg.h_prime,
            Seg.LOCKED_SUM: seg.locked_sum,
            Seg.CTRL_H_PRIME: seg.ctrl_h_prime,
            Seg.CTRL_LOCKED_SUM: seg.ctrl_locked_sum,
            Seg.PHASE: seg.phase,
            Seg.H_PRIME_RATE: 0.0,
            Seg.CTRL_H_PRIME_RATE: 0.0,
            Seg.STUCK_AT: 0.0,
        }
        assert [row[k] for k in expected] == list(expected.values())


def test_no_recompilation_with_new_numbers(example1):
    sc = example1.with_options(t_final=1.0)
    mtnftc.simulate(sc, engine="compiled")
    drv = _kernels.driver().module
    before = (len(drv.run_one.signatures), sum(drv.run_one.stats.cache_misses.values()))
    name = _kernels.load_model(sc).name
    # New numbers everywhere, the plant's and the reference's included: same shape.
    mode = replace(example1.plant.modes[0], l=("0.3*x1*sin(x1)", "0.25*x1**2*x2", "0.7*x2*x3**2"))
    other = replace(
        sc,
        plant=replace(sc.plant, modes=(mode, sc.plant.modes[1])),
        reference=mtnftc.Reference("0.4*(sin(0.7*t) + sin(0.3*t))"),
        controller=replace(sc.controller, mu=(9.0, 7.0, 4.0), c=(0.5, 1.0, 2.0)),
        actuators=replace(
            sc.actuators, faults=(LossOfEffectiveness(1, 0.3, 0.7), LockInPlace(2, 0.6, 3.0))
        ),
        switching=mtnftc.RandomSwitching(0.1, 0.4, seed=11),
        funnel=replace(sc.funnel, xi_0=2.5, s_min=0.9),
    ).with_options(t_final=1.5, rtol=1e-7, atol=1e-10)
    res = mtnftc.simulate(other, engine="compiled")
    assert res.status == "completed"
    assert _kernels.load_model(other).name == name
    after = (len(drv.run_one.signatures), sum(drv.run_one.stats.cache_misses.values()))
    assert after == before


def test_model_shape_depends_on_the_form_only(example1):
    numbers = replace(example1, controller=replace(example1.controller, mu=(1.5, 2.5, 3.5)))
    a, b = model_of(numbers), model_of(example1)
    assert a.source == b.source and a.constants.tolist() == b.constants.tolist()
    mode = replace(example1.plant.modes[0], l=("0.2*x1*sin(x1)", "0.2*x1**2*x2", "0.2*x2*x3**3"))
    other = replace(example1, plant=replace(example1.plant, modes=(mode, example1.plant.modes[1])))
    assert model_of(other).source != model_of(example1).source


def test_model_skips_the_reference_only_at_the_time_it_holds(example1):
    """The memo of y_d and its derivatives: skipped at the same time, never stale."""
    model = model_of(example1)
    namespace = {"math": math}
    exec(compile(model.source, "<model>", "exec"), namespace)  # the checked generated text
    f, n = namespace["model"], example1.n
    size = 3 * n + 1 + 4  # the terms, then the memo slots (law.model_size)
    x, p = np.array([0.3, -0.2, 0.1]), model.constants
    group, offset = model.groups[0], model.offsets[0]
    out = np.full(size, np.nan)
    steps = ((0.4, 0), (0.4, 1), (0.7, 1), (0.7, 1), (1.3, 0), (0.7, 1), (0.7, 0), (1.3, 1))
    for t, flags in steps:
        f(t, x, p, group, offset, flags, out)
        fresh = np.full(size, np.nan)
        f(t, x, p, group, offset, flags, fresh)
        k = n + 1 if flags & 1 else 1
        assert out[:k].tolist() == fresh[:k].tolist(), (t, flags)


def test_modes_of_one_shape_share_one_branch(example1):
    base = example1.plant.modes[0]
    modes = tuple(
        replace(base, h=(f"{0.1 + k / 100}*cos(x1) + 0.8", "1"), hbar=(4.0 + k, 2.0))
        for k in range(40)
    )
    sc = replace(
        example1,
        plant=replace(example1.plant, modes=modes),
        switching=PeriodicSwitching(0.2, tuple(range(1, 41))),
    )
    model = model_of(sc)
    assert set(model.groups) == {0}
    assert model.source.count("group ==") == 1
    res = mtnftc.simulate(sc, engine="compiled", t_final=2.0)
    ref = mtnftc.simulate(sc, engine="reference", t_final=2.0)
    assert res.status == ref.status == "completed"
    assert np.max(np.abs(res["y"] - ref["y"])) < 1e-6


def test_generated_constants_round_trip(example1):
    mode = replace(example1.plant.modes[0], l=("0.1234567890123456789*x1", "0", "0"))
    sc = replace(example1, plant=replace(example1.plant, modes=(mode, example1.plant.modes[1])))
    assert float("0.1234567890123456789") in model_of(sc).constants.tolist()


def test_auto_falls_back_visibly(example1):
    sc = example1.with_options(t_final=0.5, method="RK23")
    with pytest.warns(UserWarning, match="falling back to the reference engine"):
        res = mtnftc.simulate(sc)
    assert res.engine.startswith("reference (RK23), fallback")
    with pytest.raises(ScenarioError, match="RK23"):
        mtnftc.simulate(sc, engine="compiled")


def test_auto_falls_back_when_numba_is_missing(example1, monkeypatch):
    def no_numba():
        raise ImportError("No module named 'numba'")

    monkeypatch.setattr(compiled, "driver", no_numba)
    with pytest.warns(UserWarning, match="numba is not available"):
        res = mtnftc.simulate(example1, t_final=0.5)
    assert "fallback" in res.engine
    assert res.status == "completed"


def test_auto_uses_compiled_without_warning(example1):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = mtnftc.simulate(example1, t_final=0.5)
    assert res.engine == "compiled (RK45)"


def test_bad_engine_options(example1):
    with pytest.raises(ScenarioError, match="dt"):
        mtnftc.simulate(example1, engine="compiled", method="RK4")
    with pytest.raises(ScenarioError, match="reference engine has no RK4"):
        mtnftc.simulate(example1, engine="reference", method="RK4", dt=0.01)
    with pytest.raises(ScenarioError, match="adaptive steps only"):
        mtnftc.simulate(example1, engine="reference", dt=0.01)
    with pytest.raises(ScenarioError, match="dt: must be > 0"):
        mtnftc.simulate(example1, engine="compiled", method="RK4", dt=-1.0)


def test_result_is_complete(example1):
    res = mtnftc.simulate(example1, engine="compiled", t_final=2.0)
    ref = mtnftc.simulate(example1, engine="reference", t_final=2.0)
    assert res.names == ref.names
    assert res.n_rhs == ref.n_rhs
    assert res.step_t.shape == ref.step_t.shape
    # Rounding-level differences in the error estimate move the steps a little.
    np.testing.assert_allclose(res.step_t, ref.step_t, rtol=1e-4)


def test_max_step_and_buffer_growth(example1):
    sc = example1.with_options(t_final=0.5, max_step=1e-3)
    com, ref = _agree(sc)
    assert com.n_steps == ref.n_steps >= 500
    # More accepted steps than the first buffer holds (16384): it grows, nothing is lost.
    big = mtnftc.simulate(example1, engine="compiled", t_final=2.0, max_step=1e-4)
    assert big.status == "completed"
    assert big.n_steps >= 20_000
    assert big.step_t.size == big.n_steps
    assert np.all(np.diff(big.step_t) > 0)


@pytest.mark.parametrize("engine", ["compiled", "reference"])
def test_nan_right_hand_side_at_a_segment_start_is_diverged(engine):
    # x1 < 0 when the external fault E = sqrt(x1) starts at 25 s: the first step size
    # would be NaN and the step loop would never end. Now: a status, partial results.
    sc = mtnftc.load_scenario("paper-example-1", ["plant.external_fault.E=sqrt(x1)"])
    res = mtnftc.simulate(sc, engine=engine)
    assert res.status == "diverged"
    assert res.message == "the closed-loop right-hand side is not finite at t = 25 (dx3/dt)"
    assert res.t_end == 25.0
    assert res.event["signal"] == "dx3/dt"
    assert res.t[0] == 0.0 and res.t.size > 2000  # the run up to the fault is kept


def test_rejected_steps_count_toward_max_steps(example1):
    # Every attempt counts: a budget smaller than the attempts of the first seconds stops
    # the run even where few steps are accepted.
    sc = example1.with_options(t_final=20.0)
    full = mtnftc.simulate(sc, engine="compiled")
    budget = full.n_steps + full.n_rejected // 2
    for engine in ("compiled", "reference"):
        res = mtnftc.simulate(sc, engine=engine, max_steps=budget)
        assert res.status == "solver_failed", engine
        assert "step attempts" in res.message
        assert res.n_steps + res.n_rejected <= budget + 1


@pytest.mark.parametrize(
    ("source", "word"),
    [
        ("import os\ndef model(t, x, p, group, offset, flags, out):\n    pass", "one function"),
        (
            "def model(t, x, p, group, offset, flags, out):\n    out[0] = __import__('os')",
            "__import__",
        ),
        ("def model(t, x, p, group, offset, flags, out):\n    out[0] = math.__class__", "attr"),
        ("def model(t, x, p, group, offset, flags, out):\n    out[0] = [t][0]", "List"),
        ("def model(t, x, p, group, offset, flags, out):\n    out[0] = open", "open"),
    ],
)
def test_generated_model_text_is_checked_before_it_runs(source, word):
    from mtnftc.simulation.engines._model import _check_printed

    with pytest.raises(ValueError, match=word):
        _check_printed(source)


def test_model_takes_sympy_objects_only():
    from mtnftc.simulation.engines._model import _lift

    with pytest.raises(TypeError, match="SymPy expression"):
        _lift(["__import__('os').system('true')"], "_m")
