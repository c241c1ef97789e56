"""The compiled integrators: tableau, convergence order, step control like SciPy's RK45."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import RK45

import mtnftc
from mtnftc.engines import _kernel
from mtnftc.engines._packing import pack, resolve_method
from mtnftc.engines._trajectory import FUNNEL_EVENT_MARGIN
from mtnftc.engines.reference import output_grid


@pytest.fixture(scope="module")
def smooth():
    """Example 1's structure with a wide, slow funnel and soft gains: a non-stiff loop
    on one segment (no breakpoint before t = 4), where the asymptotic order shows."""
    sc = mtnftc.load_scenario("paper-example-1")
    return replace(
        sc,
        funnel=replace(sc.funnel, xi_0=10.0, xi_inf=5.0, a=0.1),
        controller=replace(sc.controller, mu=(2.0, 2.0, 2.0)),
    ).with_options(t_final=2.0, output_dt=1.0)


def _final_state(res) -> np.ndarray:
    n = res.scenario.n
    names = [f"x{i}" for i in range(1, n + 1)]
    names += [f"betahat_{i}" for i in range(1, n + 1)] + ["betahat"]
    return np.array([res[name][-1] for name in names])


def test_tableau_is_scipys_rk45():
    np.testing.assert_array_equal(_kernel.RK_C, RK45.C)
    np.testing.assert_array_equal(_kernel.RK_A, RK45.A)
    np.testing.assert_array_equal(_kernel.RK_B, RK45.B)
    np.testing.assert_array_equal(_kernel.RK_E, RK45.E)
    np.testing.assert_array_equal(_kernel.RK_P, RK45.P)
    assert _kernel.ERROR_EXPONENT == -1 / (RK45.error_estimator_order + 1)
    assert _kernel.FUNNEL_EVENT_MARGIN == FUNNEL_EVENT_MARGIN  # the kernel keeps a copy


@pytest.mark.parametrize(("method", "order"), [("RK4", 4), ("DOPRI5", 5)])
def test_fixed_step_order(smooth, method, order):
    exact = _final_state(mtnftc.simulate(smooth, engine="compiled", rtol=1e-13, atol=1e-15))
    steps = np.array([0.1, 0.05, 0.025, 0.0125])
    errors = []
    for dt in steps:
        res = mtnftc.simulate(smooth, engine="compiled", method=method, dt=float(dt))
        assert res.status == "completed"
        assert res.n_steps == round(smooth.simulation.t_final / dt)
        errors.append(np.max(np.abs(_final_state(res) - exact)))
    slope = np.polyfit(np.log(steps), np.log(errors), 1)[0]
    assert slope == pytest.approx(order, abs=0.4)
    # Halving the step divides the error by about 2^order.
    assert errors[-2] / errors[-1] == pytest.approx(2.0**order, rel=0.3)


def test_fixed_step_counts(smooth):
    res = mtnftc.simulate(smooth, engine="compiled", method="RK4", dt=0.01)
    assert res.engine == "compiled (RK4, fixed dt = 0.01)"
    assert res.n_rhs == 1 + 4 * res.n_steps  # f(t0), then FSAL: 4 per step
    assert res.n_rejected == 0


def test_adaptive_steps_match_scipy(smooth):
    # Same tableau, norm, initial step and controller: the same accepted steps.
    com = mtnftc.simulate(smooth, engine="compiled")
    ref = mtnftc.simulate(smooth, engine="reference")
    assert com.n_steps == ref.n_steps
    assert com.n_rhs == ref.n_rhs
    np.testing.assert_allclose(com.step_t, ref.step_t, rtol=1e-9)


def test_fixed_steps_hit_every_breakpoint():
    sc = mtnftc.load_scenario("paper-example-1").with_options(t_final=9.0)
    res = mtnftc.simulate(sc, engine="compiled", method="RK4", dt=0.003)
    steps = set(res.step_t.tolist())
    for t in sc.breakpoints():
        assert t in steps


def test_output_grid_is_the_reference_grid():
    sc = mtnftc.load_scenario("paper-example-2").with_options(t_final=7.3, output_dt=0.07)
    opt = pack(sc).opt
    grid = output_grid(7.3, 0.07)
    ours = np.array([_kernel.grid_time(k, opt) for k in range(grid.size)])
    np.testing.assert_array_equal(ours, grid)


def test_resolve_method():
    sc = mtnftc.load_scenario("paper-example-1")
    assert resolve_method(sc, None, None) == ("DOPRI5", 0.0)
    assert resolve_method(sc, "DOPRI5", 0.01) == ("DOPRI5-fixed", 0.01)
    assert resolve_method(sc, "RK4", 0.02) == ("RK4", 0.02)
