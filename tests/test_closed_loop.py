"""The closed loop: the control law against hand computation, both paper examples over
the full horizon, integrator accuracy, the fault-unaware setting and a funnel violation.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

import mtnftc
from mtnftc import Controller, Funnel, MTNBasis, ScenarioError, load_scenario, simulate
from mtnftc.control.backstepping import control_law
from mtnftc.simulation.engines._trajectory import STATUSES
from mtnftc.simulation.engines.closed_loop import ClosedLoop

# -- the control law (14), (20), (28), (36), (45)-(49), written out by hand -----------------

FUN = Funnel(xi_0=3.0, xi_inf=0.2, a=1.0, s_min=0.8, s_max=1.0)


def _pure2(chi):
    return sum(c**2 + c**4 for c in chi)


def _funnel_terms(x1, yd, t, f=FUN):
    gamma = x1 - yd
    xi = (f.xi_0 - f.xi_inf) * math.exp(-f.a * t) + f.xi_inf
    lam = gamma / xi
    zeta = 0.5 * math.log((lam + f.s_min) / (f.s_max - lam))
    eta = 1.0 / (2.0 * xi) * (1.0 / (lam + f.s_min) + 1.0 / (f.s_max - lam))
    z1 = zeta - 0.5 * math.log(f.s_min / f.s_max)
    return gamma, zeta, eta, z1


def test_n3_errors_pure():
    qm, mu, c, lam_ = 0.8, (15.0, 8.0, 5.0), (1.0, 2.0, 0.5), (1.0, 0.5, 2.0)
    c_f, lam_f = 1.5, 0.7
    ctrl = Controller(q_m=qm, mu=mu, c=c, Lambda=lam_, c_F=c_f, Lambda_F=lam_f)
    t, x, b, b_f, yd = 0.7, (0.3, -0.2, 0.4), (0.1, 0.2, 0.3), 0.25, 0.1
    hp, ls = 2.0, 20.0

    gamma, zeta, eta, z1 = _funnel_terms(x[0], yd, t)
    ss1 = _pure2([z1])
    g1 = mu[0] * z1 + z1 * b[0] * ss1 / (2 * c[0] ** 2)
    a1 = -g1 / (qm * eta)
    z2 = x[1] - a1
    ss2 = _pure2([z1, z2])
    g2 = mu[1] * z2 + z2 * b[1] * ss2 / (2 * c[1] ** 2)
    a2 = -g2 / qm
    z3 = x[2] - a2
    ss3 = _pure2([z1, z2, z3])
    g3 = mu[2] * z3 + z3 * b[2] * ss3 / (2 * c[2] ** 2)
    v_n = -g3 / hp - ls / hp
    v_f = -(z3 + z3 * b_f * ss3 / c_f**2) / (2 * hp)
    bd = [
        -lam_[0] * b[0] + z1**2 * ss1 / (2 * c[0] ** 2),
        -lam_[1] * b[1] + z2**2 * ss2 / (2 * c[1] ** 2),
        -lam_[2] * b[2] + z3**2 * ss3 / (2 * c[2] ** 2),
    ]
    bfd = -lam_f * b_f + z3**2 * ss3 / (2 * c_f**2)

    sig = control_law(ctrl, FUN, t, np.array(x), np.array(b), b_f, [yd], hp, ls)
    assert float(sig.gamma) == pytest.approx(gamma, rel=1e-13)
    assert float(sig.zeta) == pytest.approx(zeta, rel=1e-13)
    assert float(sig.eta) == pytest.approx(eta, rel=1e-13)
    np.testing.assert_allclose(sig.z, [z1, z2, z3], rtol=1e-12)
    np.testing.assert_allclose(sig.alpha, [a1, a2], rtol=1e-12)
    np.testing.assert_allclose(sig.norm_sq, [ss1, ss2, ss3], rtol=1e-12)
    assert float(sig.v_n) == pytest.approx(v_n, rel=1e-12)
    assert float(sig.v_F) == pytest.approx(v_f, rel=1e-12)
    assert float(sig.v0) == pytest.approx(v_n + v_f, rel=1e-12)
    np.testing.assert_allclose(sig.betahat_dot, bd, rtol=1e-12)
    assert float(sig.betahat_F_dot) == pytest.approx(bfd, rel=1e-12)


def test_n2_states_pure_order3():
    qm, mu = 0.5, (25.0, 50.0)
    ctrl = Controller(q_m=qm, mu=mu, c=1.0, Lambda=1.0, basis=MTNBasis("pure", 3), inputs="states")
    f = Funnel(xi_0=2.0, xi_inf=0.1, a=0.5, s_min=1.0, s_max=1.0)
    t, x, b, b_f, yd = 1.2, (0.05, 0.3), (0.4, 0.6), 0.2, -0.05
    hp, ls = 1.0, -10.0

    _, _, eta, z1 = _funnel_terms(x[0], yd, t, f)
    p3 = lambda chi: sum(v**2 + v**4 + v**6 for v in chi)  # noqa: E731
    ss1 = p3([x[0]])
    g1 = mu[0] * z1 + z1 * b[0] * ss1 / 2
    a1 = -g1 / (qm * eta)
    z2 = x[1] - a1
    ss2 = p3([x[0], x[1]])
    g2 = mu[1] * z2 + z2 * b[1] * ss2 / 2
    v_n = -g2 / hp - ls / hp
    v_f = -(z2 + z2 * b_f * ss2) / (2 * hp)

    sig = control_law(ctrl, f, t, np.array(x), np.array(b), b_f, [yd], hp, ls)
    np.testing.assert_allclose(sig.z, [z1, z2], rtol=1e-12)
    assert float(sig.v0) == pytest.approx(v_n + v_f, rel=1e-12)
    np.testing.assert_allclose(
        sig.betahat_dot, [-b[0] + z1**2 * ss1 / 2, -b[1] + z2**2 * ss2 / 2], rtol=1e-12
    )
    assert float(sig.betahat_F_dot) == pytest.approx(-b_f + z2**2 * ss2 / 2, rel=1e-12)


def test_n2_errors_reference_full():
    qm, mu = 0.5, (3.0, 4.0)
    ctrl = Controller(
        q_m=qm,
        mu=mu,
        c=(2.0, 1.0),
        Lambda=1.0,
        basis=MTNBasis("full", 2),
        inputs="errors+reference",
    )
    assert ctrl.reference_orders() == 2
    t, x, b, b_f = 0.0, (0.2, -0.1), (1.0, 2.0), 0.5
    ref = [0.1, 0.3, -0.2]  # y_d, y_d', y_d''
    hp, ls = 3.0, 0.0

    def full2(chi):
        out = sum(v**2 for v in chi)
        out += sum((chi[i] * chi[j]) ** 2 for i in range(len(chi)) for j in range(i, len(chi)))
        return out

    _, _, eta, z1 = _funnel_terms(x[0], ref[0], t)
    ss1 = full2([z1, ref[0], ref[1]])
    g1 = mu[0] * z1 + z1 * b[0] * ss1 / (2 * 4.0)
    a1 = -g1 / (qm * eta)
    z2 = x[1] - a1
    ss2 = full2([z1, z2, ref[0], ref[1], ref[2]])
    g2 = mu[1] * z2 + z2 * b[1] * ss2 / 2
    v0 = -g2 / hp - (z2 + z2 * b_f * ss2) / (2 * hp)

    sig = control_law(ctrl, FUN, t, np.array(x), np.array(b), b_f, ref, hp, ls)
    np.testing.assert_allclose(sig.norm_sq, [ss1, ss2], rtol=1e-12)
    assert float(sig.v0) == pytest.approx(v0, rel=1e-12)


def test_vectorised_matches_pointwise():
    ctrl = Controller(q_m=0.8, mu=(15, 8, 5), c=1.0, Lambda=1.0)
    rng = np.random.default_rng(3)
    t = np.linspace(0.0, 3.0, 5)
    x = rng.normal(scale=0.1, size=(3, 5))
    b = rng.uniform(size=(3, 5))
    b_f = rng.uniform(size=5)
    yd = 0.1 * np.sin(t)
    whole = control_law(ctrl, FUN, t, x, b, b_f, [yd], 2.0, 20.0)
    for k in range(5):
        one = control_law(ctrl, FUN, t[k], x[:, k], b[:, k], b_f[k], [yd[k]], 2.0, 20.0)
        assert float(one.v0) == pytest.approx(whole.v0[k], rel=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"q_m": 0.0}, "q_m"),
        ({"q_m": -1.0}, "q_m"),
        ({"mu": (1.0,)}, "mu"),
        ({"mu": (1.0, 0.0)}, "mu[1]"),
        ({"mu": 1.0}, "mu"),
        ({"c": (1.0, 0.0)}, "c[1]"),
        ({"c": (1.0, 1.0, 1.0)}, "c"),
        ({"Lambda": (1.0, -2.0)}, "Lambda[1]"),
        ({"c_F": 0.0}, "c_F"),
        ({"Lambda_F": float("nan")}, "Lambda_F"),
        ({"inputs": "zs"}, "mtn.inputs"),
        ({"basis": "pure"}, "approximator"),
        ({"fault_aware": "yes"}, "fault_aware"),
        ({"betahat0": (-1.0, 0.0)}, "betahat0[0]"),
        ({"betahat_F0": -1.0}, "betahat_F0"),
    ],
)
def test_api_rejects(kwargs, key):
    args = {"q_m": 0.5, "mu": (1.0, 2.0), "c": 1.0, "Lambda": 1.0, **kwargs}
    with pytest.raises(ScenarioError) as info:
        Controller(**args)
    assert info.value.key == key


# -- closed-loop runs -------------------------------------------------------------------


def run(sc, **options):
    return simulate(sc, engine="reference", **options)


@pytest.fixture(scope="module")
def full_runs(example1, example2):
    return {"paper-example-1": run(example1), "paper-example-2": run(example2)}


@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper-example-1", "paper-example-2"])
def test_full_horizon(name, full_runs):
    res = full_runs[name]
    sc = res.scenario
    assert res.status == "completed", res.message
    assert res.t_end == pytest.approx(50.0)
    assert res.t[0] == 0.0 and res.t[-1] == 50.0
    assert np.all(np.diff(res.t) >= 0)
    # the funnel is kept at every output point and every accepted step
    assert np.all(res["margin"] > 0)
    assert res.step_margin.size == res.n_steps
    assert np.all(res.step_margin > 0)
    gamma = res["gamma"]
    assert np.all(gamma > res["funnel_lower"]) and np.all(gamma < res["funnel_upper"])
    # independently recomputed series
    np.testing.assert_allclose(gamma, res["y"] - sc.reference.evaluate(res.t), atol=1e-14)
    xi = (sc.funnel.xi_0 - sc.funnel.xi_inf) * np.exp(-sc.funnel.a * res.t) + sc.funnel.xi_inf
    np.testing.assert_allclose(res["funnel_upper"], sc.funnel.s_max * xi, rtol=1e-14)
    np.testing.assert_allclose(res["funnel_lower"], -sc.funnel.s_min * xi, rtol=1e-14)
    # bounded signals
    for key in res.names:
        assert np.all(np.isfinite(res[key])), key
    assert res.metrics["max_abs_state"] < 100.0
    assert max(res.metrics["max_abs_input"]) < 1e3
    # tracking: small error once the funnel has settled
    assert res.metrics["max_abs_tracking_error"] < sc.funnel.s_min * sc.funnel.xi_inf
    claims = res.claims()
    assert len(claims) == 5  # the funnel, boundedness, two faults, Assumption 1
    assert all(held for _, held, _ in claims), claims
    assert res.metrics["funnel_kept"] is True


@pytest.mark.slow
def test_example1_actuators_and_switching(full_runs):
    res = full_runs["paper-example-1"]
    t = res.t
    before, after = (t > 0.5) & (t < 14.9), (t > 15.1) & (t < 49.9)
    # rho = 1: u_j = v0; healthy v_j = u_j; from 15 s v1 = 0.5 u1 and v2 = 10
    np.testing.assert_allclose(res["u1"], res["v0"], rtol=1e-14)
    np.testing.assert_allclose(res["v1"][before], res["u1"][before], rtol=1e-14)
    np.testing.assert_allclose(res["v2"][before], res["u2"][before], rtol=1e-14)
    np.testing.assert_allclose(res["v1"][after], 0.5 * res["u1"][after], rtol=1e-14)
    np.testing.assert_allclose(res["v2"][after], 10.0, rtol=0)
    # periodic switching, dwell 4 s: mode 1 on [0, 4), 2 on [4, 8), ...
    inside = np.abs(t / 4.0 - np.round(t / 4.0)) > 1e-6
    expected = np.where(np.floor(t / 4.0) % 2 == 0, 1.0, 2.0)
    np.testing.assert_array_equal(res["sigma"][inside], expected[inside])
    np.testing.assert_array_equal(res["phase"][before], 0.0)
    np.testing.assert_array_equal(res["phase"][after], 1.0)


def _derivative(s, idx, h):
    """Fourth-order central difference of the series ``s`` at the indices ``idx``."""
    return (-s[idx + 2] + 8 * s[idx + 1] - 8 * s[idx - 1] + s[idx - 2]) / (12 * h)


@pytest.mark.slow
def test_example1_satisfies_the_plant_equations(full_runs):
    """Finite differences of the states against (1) written out for Example 1."""
    res = full_runs["paper-example-1"]
    t = res.t
    x1, x2, x3, v1, v2 = (res[k] for k in ("x1", "x2", "x3", "v1", "v2"))
    windows = [
        (1.0, 3.5, 1, False),
        (5.0, 7.5, 2, False),
        (16.2, 19.5, 1, False),
        (25.5, 27.5, 1, True),
        (28.5, 31.5, 2, True),
    ]
    for lo, hi, mode, ext in windows:
        idx = np.nonzero((t > lo) & (t < hi))[0]
        assert np.all(res["sigma"][idx] == mode)
        h = t[idx + 1] - t[idx]
        np.testing.assert_allclose(t[idx + 2] - t[idx - 2], 4 * h, rtol=1e-9)
        d = functools.partial(_derivative, idx=idx, h=h)
        a, b, c = x1[idx], x2[idx], x3[idx]
        if mode == 1:
            f1 = (0.1 * np.cos(a) + 0.8) * b + 0.1 * a * np.sin(a)
            f2 = c + 0.2 * a**2 * b
            f3 = 4 * v1[idx] + 2 * v2[idx] + 0.2 * b * c**2
        else:
            f1 = (0.1 * np.sin(a) + 1.0) * b + 0.2 * a * np.cos(a)
            f2 = c + 0.1 * a * b**2
            f3 = 2 * v1[idx] + 1 * v2[idx] + 0.1 * b**2 * c
        if ext:
            f3 = f3 + a * b * c
        for got, want in ((d(x1), f1), (d(x2), f2), (d(x3), f3)):
            scale = np.max(np.abs(want)) + 1e-3
            # the dense output of a run at rtol = 1e-6 limits this to ~2e-3
            assert np.max(np.abs(got - want)) < 5e-3 * scale


def test_segments_use_the_derived_inputs(example1):
    segs = ClosedLoop(example1).segments()
    assert segs[0].start == 0.0 and segs[-1].end == 50.0
    for seg in segs:
        hp = {(0, 1): 6.0, (0, 2): 3.0, (1, 1): 2.0, (1, 2): 1.0}[(seg.phase, seg.mode)]
        ls = {(0, 1): 0.0, (0, 2): 0.0, (1, 1): 20.0, (1, 2): 10.0}[(seg.phase, seg.mode)]
        assert (seg.h_prime, seg.locked_sum) == (hp, ls)
        assert (seg.ctrl_h_prime, seg.ctrl_locked_sum) == (hp, ls)
        assert seg.phase == (1 if seg.start >= 15.0 else 0)
        assert seg.external == (seg.start >= 25.0)


def test_fault_unaware_segments(example1_dict):
    example1_dict["controller"]["fault_aware"] = False
    sc = mtnftc.scenario_from_dict(example1_dict)
    for seg in ClosedLoop(sc).segments():
        assert seg.ctrl_h_prime == (6.0 if seg.mode == 1 else 3.0)
        assert seg.ctrl_locked_sum == 0.0
        if seg.start >= 15.0:
            assert seg.h_prime == (2.0 if seg.mode == 1 else 1.0)


@pytest.mark.slow
def test_fault_unaware_runs():
    sc = load_scenario("paper-example-1", ["controller.fault_aware=false"])
    res = run(sc, t_final=30.0)
    assert res.status in STATUSES
    assert res.status == "completed", res.message
    assert res.t_end == pytest.approx(30.0)
    assert res.metrics["funnel_kept"]


@pytest.mark.slow
@pytest.mark.parametrize(
    ("name", "t_final", "bound"),
    # measured: 1.1e-6 (Example 1, 20 s) and 1.5e-7 (Example 2, 50 s) at the default
    # rtol = 1e-6, atol = 1e-9
    [("paper-example-1", 20.0, 1e-5), ("paper-example-2", 50.0, 2e-6)],
)
def test_integrator_accuracy(name, t_final, bound, full_runs):
    sc = load_scenario(name)
    default = run(sc, t_final=t_final) if t_final != 50.0 else full_runs[name]
    # the near-exact solution from the compiled engine (its own RK45, which agrees with
    # this one to 1e-9 at equal tolerances, test_compiled.py): 0.2 s where the
    # reference engine took 10-15 s at this tolerance, with the same errors to 3 digits
    tight = simulate(sc, engine="compiled", t_final=t_final, rtol=1e-10, atol=1e-12)
    assert tight.status == default.status == "completed"
    np.testing.assert_array_equal(default.t, tight.t)  # the shared output grid
    err = np.max(np.abs(default["y"] - tight["y"]))
    assert err <= bound
    assert err > 0  # the comparison is not vacuous
    assert np.max(np.abs(default["gamma"] - tight["gamma"])) <= bound


def test_funnel_violation_is_reported():
    sc = load_scenario("paper-example-1", ["controller.mu=[0.01, 0.01, 0.01]", "funnel.a=3"])
    res = run(sc, t_final=10.0)
    assert res.status == "funnel_violated"
    t_ev = res.event["time"]
    assert 0.5 < t_ev < 2.0  # measured: 1.10 s
    assert res.t_end == pytest.approx(t_ev)
    assert res.t_end < sc.simulation.t_final
    assert f"{t_ev:.6g}" in res.message
    # the partial results are kept, up to the event, and still inside (the margin is ~0)
    assert res.t.size > 50 and res.t[-1] == pytest.approx(t_ev)
    assert np.all(np.isfinite(res["y"]))
    assert np.all(res["margin"] >= 0)
    assert res["margin"][-1] < 1e-6
    assert abs(res["gamma"][-1] - res["funnel_lower"][-1]) < 1e-6
    assert res.metrics["funnel_kept"] is False
    claims = dict((c, held) for c, held, _ in res.claims())
    assert claims["error inside the funnel at every output point and integrator step"] is False
    with pytest.raises(mtnftc.SimulationError, match="funnel_violated"):
        simulate(sc, engine="reference", throw=True, t_final=10.0)


def test_simulate_rejects_bad_options(example2):
    with pytest.raises(ScenarioError, match="engine"):
        simulate(example2, engine="warp")
    with pytest.raises(ScenarioError, match="t_final"):
        simulate(example2, engine="reference", t_final=-1.0)
    with pytest.raises(TypeError):
        simulate("paper-example-2")
