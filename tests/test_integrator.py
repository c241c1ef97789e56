"""The compiled integrators: methods as data, convergence order, SciPy's steps, exact solutions."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import scipy.integrate
from scipy.integrate import DOP853, RK45

import mtnftc
from mtnftc import LossOfEffectiveness, PeriodicSwitching
from mtnftc.simulation.engines import _kernels
from mtnftc.simulation.engines._packing import _opt
from mtnftc.simulation.engines._tableau import METHODS, tableau
from mtnftc.simulation.engines.closed_loop import ClosedLoop
from mtnftc.simulation.engines.reference import output_grid


def compiled_rhs(sc, segment: int):
    """Return ``f(t, y)``: the compiled closed-loop right-hand side on one segment."""
    from mtnftc.simulation.engines._packing import pack, resolve_method

    loaded = _kernels.load_model(sc)
    p = pack(sc, *resolve_method(sc), loaded.model)
    rhs_at = _kernels.driver().module.rhs_at

    def f(t, y):
        dy = np.empty((1, y.size))
        rhs_at(
            float(t),
            np.ascontiguousarray(y, dtype=float),
            p.fpar,
            p.gains,
            p.ipar,
            p.segs,
            p.act,
            segment,
            p.mpar,
            loaded.address,
            dy,
        )
        return dy[0]

    return f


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


def test_tableaus_are_scipys():
    rk45, dop853 = tableau("RK45"), tableau("DOP853")
    np.testing.assert_array_equal(rk45.A[:, :5], RK45.A)
    np.testing.assert_array_equal(rk45.B, RK45.B)
    np.testing.assert_array_equal(rk45.C, RK45.C)
    np.testing.assert_array_equal(rk45.E, RK45.E)
    np.testing.assert_array_equal(rk45.P, RK45.P)
    np.testing.assert_array_equal(dop853.A[:12, :12], DOP853.A[:12, :12])
    np.testing.assert_array_equal(dop853.A[13:, :], DOP853.A_EXTRA)
    np.testing.assert_array_equal(dop853.C[13:], DOP853.C_EXTRA)
    np.testing.assert_array_equal(dop853.E, DOP853.E5)
    np.testing.assert_array_equal(dop853.E3, DOP853.E3)
    np.testing.assert_array_equal(dop853.P, DOP853.D)
    assert rk45.error_exponent == -1 / (RK45.error_estimator_order + 1)
    assert dop853.error_exponent == -1 / (DOP853.error_estimator_order + 1)
    with pytest.raises(mtnftc.ScenarioError, match="RK23"):
        tableau("RK23")


def test_rk4_hermite_dense_output_is_cubic_hermite():
    # Q = K^T P must give y_old + h (f0 x + (3d - 2f0 - f1) x^2 + (f0 + f1 - 2d) x^3).
    rng = np.random.default_rng(3)
    K = rng.normal(size=(5, 3))
    tab = tableau("RK4")
    d = tab.B @ K[:4]
    f0, f1 = K[0], K[4]
    np.testing.assert_allclose((K.T @ tab.P)[:, 0], f0)
    np.testing.assert_allclose((K.T @ tab.P)[:, 1], 3 * d - 2 * f0 - f1)
    np.testing.assert_allclose((K.T @ tab.P)[:, 2], f0 + f1 - 2 * d)


@pytest.mark.parametrize(
    ("method", "order", "steps"),
    [
        ("RK4", 4, [0.1, 0.05, 0.025, 0.0125]),
        ("RK45", 5, [0.1, 0.05, 0.025, 0.0125]),
        ("DOP853", 8, [0.2, 0.1, 0.05]),
    ],
)
def test_fixed_step_order(smooth, method, order, steps):
    exact = _final_state(
        mtnftc.simulate(smooth, engine="compiled", method="DOP853", rtol=1e-13, atol=1e-15)
    )
    errors = []
    for dt in steps:
        res = mtnftc.simulate(smooth, engine="compiled", method=method, dt=float(dt))
        assert res.status == "completed"
        assert res.n_steps == round(smooth.simulation.t_final / dt)
        errors.append(np.max(np.abs(_final_state(res) - exact)))
    slope = np.polyfit(np.log(steps), np.log(errors), 1)[0]
    assert slope == pytest.approx(order, abs=0.5)


def test_fixed_step_counts(smooth):
    res = mtnftc.simulate(smooth, engine="compiled", method="RK4", dt=0.01)
    assert res.engine == "compiled (RK4, fixed dt = 0.01)"
    assert res.n_rhs == 1 + 4 * res.n_steps  # f(t0), then FSAL: 4 per step
    assert res.n_rejected == 0


@pytest.mark.parametrize("method", ["RK45", "DOP853"])
@pytest.mark.parametrize("name", ["paper-example-1", "paper-example-2"])
def test_adaptive_steps_are_scipys(method, name):
    # Same tableau, norm, initial step, controller and dense output: SciPy's steps.
    sc = mtnftc.load_scenario(name).with_options(t_final=20.0, method=method)
    com = mtnftc.simulate(sc, engine="compiled")
    ref = mtnftc.simulate(sc, engine="reference")
    assert com.engine == f"compiled ({method})"
    counts = np.array([com.n_steps, com.n_rejected, com.n_rhs])
    expected = np.array([ref.n_steps, ref.n_rejected, ref.n_rhs])
    if method == "RK45":
        assert counts.tolist() == expected.tolist()
    else:
        # DOP853 takes many rejected steps here, each decided by whether a stage left the
        # funnel (ln of a negative): a discrete test of the last bits, which libm's last bits
        # move (glibc picks its FMA or SSE2 exp/log by CPU, NumPy its own SIMD loops on
        # AVX-512 machines). Accepted steps and evaluations agree within 2 % on every machine
        # tried; the rejections, a fraction of the steps, within 10 % (281 to 293 seen).
        np.testing.assert_allclose(counts[[0, 2]], expected[[0, 2]], rtol=0.02)
        np.testing.assert_allclose(counts[1], expected[1], rtol=0.10)
    # The two right-hand sides differ in rounding (the same formulas, other operation
    # orders), which moves the step sizes slightly through the error estimate.
    if method == "RK45":
        np.testing.assert_allclose(com.step_t, ref.step_t, rtol=1e-4)
    assert com.t.shape == ref.t.shape
    assert np.max(np.abs(com["y"] - ref["y"])) < 1e-6


@pytest.mark.parametrize("method", ["RK45", "DOP853"])
def test_integrator_is_scipys_on_the_same_rhs(smooth, method):
    # SciPy's solver on the compiled right-hand side itself: the same steps, to rounding.
    sc = smooth.with_options(t_final=3.9, output_dt=3.9, method=method, rtol=1e-8, atol=1e-11)
    com = mtnftc.simulate(sc, engine="compiled")
    f = compiled_rhs(sc, segment=0)
    solver = getattr(scipy.integrate, method)(
        f, 0.0, ClosedLoop(sc).initial_state(), 3.9, rtol=1e-8, atol=1e-11
    )
    times = []
    while solver.status == "running":
        solver.step()
        times.append(solver.t)
    assert len(times) == com.n_steps
    assert solver.nfev == com.n_rhs
    # Equal to the last bits but for the order of the stage sums (SciPy's np.dot): the
    # error estimate's cancellation makes that ~1e-8 in the step sizes.
    np.testing.assert_allclose(com.step_t, times, rtol=1e-6)
    final = np.array([com[k][-1] for k in ClosedLoop(sc).state_names])
    np.testing.assert_allclose(final, solver.y, rtol=1e-9, atol=1e-12)


def test_fixed_steps_hit_every_breakpoint():
    sc = mtnftc.load_scenario("paper-example-1").with_options(t_final=9.0)
    res = mtnftc.simulate(sc, engine="compiled", method="RK4", dt=0.003)
    steps = set(res.step_t.tolist())
    for t in sc.breakpoints():
        assert t in steps


def test_output_grid_is_the_reference_grid():
    sc = mtnftc.load_scenario("paper-example-2").with_options(t_final=7.3, output_dt=0.07)
    opt = _opt(sc, tableau("RK45"), 0.0)
    grid = output_grid(7.3, 0.07)
    grid_time = _kernels.driver().module.grid_time
    ours = np.array([grid_time(k, opt) for k in range(grid.size)])
    np.testing.assert_array_equal(ours, grid)


def _quiet(lam, lam_f, b0, bf0):
    """x(0) = 0, y_d = 0, nothing locked: x stays 0 and betahat_i(t) = betahat_i(0) e^(-L_i t)."""
    sc = mtnftc.load_scenario("paper-example-1")
    return replace(
        sc,
        plant=replace(sc.plant, x0=(0.0, 0.0, 0.0)),
        reference=mtnftc.Reference("0"),
        controller=replace(
            sc.controller,
            Lambda=lam,
            Lambda_F=lam_f,
            betahat0=b0,
            betahat_F0=bf0,
            c=(0.7, 1.3, 2.2),
            c_F=0.6,
            mu=(12.0, 7.0, 4.5),
        ),
        actuators=replace(
            sc.actuators,
            faults=(LossOfEffectiveness(1, 1.3, 0.4), LossOfEffectiveness(2, 2.9, 0.6)),
        ),
        switching=PeriodicSwitching(0.7, (1, 2)),
    ).with_options(t_final=4.0, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize(
    ("engine", "method", "dt"),
    [
        ("compiled", "RK45", None),
        ("compiled", "DOP853", None),
        ("compiled", "RK4", 0.002),
        ("reference", "RK45", None),
        ("reference", "DOP853", None),
    ],
)
def test_exact_solution_through_switches_and_faults(engine, method, dt):
    lam, lam_f, b0, bf0 = (1.3, 0.7, 2.1), 0.45, (0.8, 1.7, 2.2), 1.3
    res = mtnftc.simulate(_quiet(lam, lam_f, b0, bf0), engine=engine, method=method, dt=dt)
    assert res.status == "completed"
    t = res.t
    for i in range(3):
        assert np.max(np.abs(res[f"x{i + 1}"])) < 1e-12
        exact = b0[i] * np.exp(-lam[i] * t)
        np.testing.assert_allclose(res[f"betahat_{i + 1}"], exact, rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(res["betahat"], bf0 * np.exp(-lam_f * t), rtol=1e-7, atol=1e-12)


def test_every_method_is_known():
    assert set(METHODS) == {"RK45", "DOP853", "RK4"}
