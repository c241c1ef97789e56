"""The baselines (PPC of Bechlioulis and Rovithakis, PID): laws by hand, engines, theorem.

Every gain here is away from 0 and 1, and the funnels are asymmetric where the
scenario's is, so that k versus k^2, a swapped sign or the symmetric form of T would show.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from test_compiled import _agree
from test_kernel_rhs import _compiled_rhs

import mtnftc
from mtnftc.control.baselines import PIDController, PPCController, pid_law, ppc_law, ppc_widths
from mtnftc.errors import ScenarioError
from mtnftc.scenario.files import scenario_from_dict, scenario_to_dict

PPC = {"kind": "ppc", "k": [0.7, 2.5, 4.0], "rho_inf": [1.5, 3.5], "decay": [0.6, 0.35]}
PID = {"kind": "pid", "kp": 3.7, "ki": 1.3, "kd": 0.45, "tf": 0.02}


def _with(name: str, controller: dict, **sim) -> mtnftc.Scenario:
    data = scenario_to_dict(mtnftc.load_scenario(name))
    data["controller"] = controller
    data["simulation"].update(sim)
    return scenario_from_dict(data, f"{name} with {controller['kind']}")


def test_ppc_law_by_hand():
    sc = _with("paper-example-1", PPC)
    f, ctrl = sc.funnel, sc.controller
    assert (f.s_min, f.s_max) == (0.8, 1.0)  # asymmetric: the s_min, s_max roles show
    t, x, y_d = 1.3, np.array([0.45, -0.8, 1.9]), 0.2
    rho0 = (4.2, 11.0)
    sig = ppc_law(ctrl, f, t, x, [y_d], rho0)
    # by hand, written another way: ln(s_max (s_min + lam) / (s_min (s_max - lam)))
    lam = (x[0] - y_d) / ((3.0 - 0.2) * math.exp(-1.0 * t) + 0.2)
    a1 = -0.7 * math.log(1.0 * (0.8 + lam) / (0.8 * (1.0 - lam)))
    rho2 = (4.2 - 1.5) * math.exp(-0.6 * t) + 1.5
    e2 = x[1] - a1
    a2 = -2.5 * math.log((rho2 + e2) / (rho2 - e2))
    rho3 = (11.0 - 3.5) * math.exp(-0.35 * t) + 3.5
    e3 = x[2] - a2
    v0 = -4.0 * math.log((rho3 + e3) / (rho3 - e3))
    assert float(sig.v0) == pytest.approx(v0, rel=1e-13)
    assert float(sig.named["e3"]) == pytest.approx(e3, rel=1e-13)
    assert float(sig.named["rho2"]) == pytest.approx(rho2, rel=1e-13)
    assert sig.rates == []


def test_ppc_widths_default_and_condition():
    sc = _with("paper-example-1", PPC)
    f, ctrl = sc.funnel, sc.controller
    x0, y_d0 = np.array([0.01, 0.1, 0.1]), 0.0
    lam = 0.01 / 3.0
    a1 = -0.7 * math.log((0.8 + lam) / (0.8 * (1.0 - lam)))
    e2 = 0.1 - a1
    r2 = 2 * abs(e2) + 1.5
    a2 = -2.5 * math.log((r2 + e2) / (r2 - e2))
    r3 = 2 * abs(0.1 - a2) + 3.5
    assert ppc_widths(ctrl, f, x0, y_d0) == pytest.approx((r2, r3), rel=1e-13)
    tight = replace(ctrl, rho0=(0.9 * abs(e2), 40.0), rho_inf=(0.5 * abs(e2), 3.5))
    with pytest.raises(ScenarioError, match=r"rho0\[0\].*does not contain e_2\(0\)"):
        ppc_widths(tight, f, x0, y_d0)


def test_pid_law_by_hand():
    ctrl = PIDController(kp=3.7, ki=1.3, kd=0.45, tf=0.02)
    x, states, y_d = np.array([0.6, -0.3]), np.array([0.25, 0.31]), [0.15]
    sig = pid_law(ctrl, 0.0, x, states, y_d)
    g = 0.6 - 0.15
    d = (g - 0.31) / 0.02
    assert float(sig.v0) == pytest.approx(-(3.7 * g + 1.3 * 0.25 + 0.45 * d), rel=1e-14)
    assert sig.rates[0] == pytest.approx(g) and sig.rates[1] == pytest.approx(d)


@pytest.mark.parametrize("controller", [PPC, PID], ids=["ppc", "pid"])
@pytest.mark.parametrize("name", ["paper-example-1", "paper-example-2"])
def test_compiled_law_is_the_numpy_law(name, controller):
    n = mtnftc.load_scenario(name).n
    ctl = dict(controller)
    if ctl["kind"] == "ppc":
        ctl = {**ctl, "k": ctl["k"][:n], "rho_inf": ctl["rho_inf"][: n - 1]}
        ctl["decay"] = ctl["decay"][: n - 1]
    sc = _with(name, ctl)
    loop, segments, f = _compiled_rhs(sc)
    rng = np.random.default_rng(7)
    for s, seg in enumerate(segments):
        for _ in range(3):
            t = rng.uniform(seg.start, seg.end)
            y = loop.initial_state() + rng.normal(scale=0.2, size=loop.dim)
            y[0] = float(sc.reference.evaluate(t)) + 0.4 * sc.funnel.xi(t) * rng.uniform(-1, 1)
            if ctl["kind"] == "ppc":  # keep every step's error inside its funnel
                y[1:] = 0.05 * rng.normal(size=n - 1)
            np.testing.assert_allclose(f(t, y, s), loop.rhs(t, y, seg), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("controller", [PPC, PID], ids=["ppc", "pid"])
def test_engines_agree_on_the_baselines(controller):
    com, ref = _agree(_with("paper-example-1", controller, t_final=20.0))
    assert com.status == ref.status
    names = ["pid_integral", "pid_filter"] if controller is PID else []
    assert com._loop.state_names[3:] == names
    for name in names:
        np.testing.assert_allclose(com[name], ref[name], rtol=1e-6, atol=1e-8)


def _simple_plant(k: list, rho_inf: float) -> mtnftc.Scenario:
    """A healthy, single-mode strict-feedback plant: the PPC theorem's setting."""
    data = {
        "name": "ppc-theorem",
        "plant": {
            "x0": [0.4, -0.3],
            "modes": [
                {
                    "h": ["1.5 + 0.5*sin(x1)"],
                    "l": ["0.3*x1*cos(x1)", "-0.8*x1 + 0.2*x2*sin(x1)"],
                    "hbar": [1.3],
                }
            ],
        },
        "actuators": {"rho": [1.0]},
        "reference": {"y_d": "0.8*sin(0.7*t)"},
        "funnel": {"xi_0": 1.5, "xi_inf": 0.05, "a": 1.2, "s_min": 1.0, "s_max": 1.0},
        "controller": {"kind": "ppc", "k": k, "rho_inf": rho_inf, "decay": 0.4},
        "switching": {"kind": "periodic", "dwell": 100.0},
        "simulation": {"t_final": 15.0, "output_dt": 0.005},
    }
    return scenario_from_dict(data, "ppc-theorem")


@pytest.mark.parametrize(("k", "rho_inf"), [([2.2, 3.4], 2.5), ([0.35, 0.45], 0.6)])
def test_ppc_keeps_its_funnels_where_its_theorem_applies(k, rho_inf):
    res = mtnftc.simulate(_simple_plant(k, rho_inf))
    assert res.status == "completed", res.message
    assert res.metrics["min_funnel_margin"] > 0.0
    assert np.all(np.abs(res["e2"]) < res["rho2"])  # step 2's own funnel
    tail = res.t > 10.0  # converged into the prescribed residual set
    assert np.max(np.abs(res["gamma"][tail])) < 0.05


def test_batch_runs_controllers_of_every_kind_in_one_call():
    scs = [
        _with("paper-example-1", PPC, t_final=8.0),
        mtnftc.load_scenario("paper-example-1").with_options(t_final=8.0),
        _with("paper-example-1", PID, t_final=8.0),
    ]
    batch = mtnftc.simulate_many(scs)
    for i, sc in enumerate(scs):
        one = mtnftc.simulate(sc)
        assert batch["status"][i] == one.status
        for name in ("control_energy", "min_funnel_margin"):
            assert batch[name][i] == pytest.approx(one.metrics[name], rel=1e-12)
    assert math.isnan(batch["max_betahat"][0])  # the PPC has no estimates
    assert batch["max_betahat"][1] > 0.0


@pytest.mark.parametrize(
    ("controller", "match"),
    [
        ({"kind": "lqr"}, r"controller.kind: must be one of mtn-ftc, ppc, pid"),
        ({"kind": "ppc", "k": [1.5, 2.0]}, r"controller.k: expected 3 gains"),
        ({"kind": "ppc", "k": [1.5, -2.0, 3.0]}, r"controller.k\[1\]"),
        ({"kind": "ppc", "k": 2.0, "q_m": 0.5}, r"controller: unknown key 'q_m'"),
        ({"kind": "ppc", "k": 2.0, "rho0": [0.01, 5.0]}, r"rho0.*below rho_inf"),
        (
            {"kind": "ppc", "k": 2.0, "rho_inf": 0.05, "rho0": [0.1, 50.0]},
            r"does not contain e_2\(0\)",
        ),
        ({"kind": "pid", "kp": 0.0}, r"controller.kp"),
        ({"kind": "pid", "kp": 2.0, "tf": -0.1}, r"controller.tf"),
        ({"kind": "pid"}, r"controller.kp: missing required key"),
    ],
)
def test_bad_baseline_settings_are_one_line_errors(controller, match):
    with pytest.raises(ScenarioError, match=match) as info:
        _with("paper-example-1", controller)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("controller", [PPC, {**PPC, "rho0": [3.5, 40.0]}, PID])
def test_baseline_scenarios_round_trip(controller):
    sc = _with("paper-example-1", controller)
    again = scenario_from_dict(scenario_to_dict(sc), "again")
    assert again.controller == sc.controller
    assert isinstance(again.controller, (PPCController, PIDController))


def test_tuned_pid_keeps_the_funnel_where_a_pid_can():
    from mtnftc.studies.compare import healthy, tuned_pid

    sc = mtnftc.load_scenario("paper-example-2").with_options(t_final=12.0)
    pid = tuned_pid(sc, maxiter=4)
    res = mtnftc.simulate(replace(healthy(sc), controller=pid))
    assert res.status == "completed" and res.metrics["funnel_kept"]
    assert healthy(sc).actuators.faults == () and healthy(sc).plant.external_fault is None


def test_tuned_pid_warns_where_no_pid_stabilises():
    from mtnftc.studies.compare import tuned_pid

    sc = mtnftc.load_scenario("paper-example-1").with_options(t_final=6.0)
    with pytest.warns(UserWarning, match="no PID gains in the search keep"):
        tuned_pid(sc, maxiter=2)


@pytest.mark.parametrize("controller", [PPC, PID], ids=["ppc", "pid"])
def test_sampled_baselines_agree_between_engines(controller):
    name = "paper-example-1" if controller is PPC else "paper-example-2"
    T = 0.002
    sc = _with(name, controller, t_final=6.0)
    sc = replace(sc, implementation=mtnftc.Implementation(sample_time=T, saturation=40.0))
    ref = mtnftc.simulate(sc, engine="reference")
    com = mtnftc.simulate(sc, engine="compiled")
    assert ref.status == com.status == "completed"
    assert ref.n_steps == com.n_steps
    assert np.max(np.abs(ref["y"] - com["y"])) < 1e-12
    if controller is PID:  # the first sample: I jumps by T gamma(0), f stays at gamma(0)
        gamma0 = float(ref["gamma"][0])
        assert float(ref["pid_integral"][0]) == pytest.approx(T * gamma0, rel=1e-12)
        assert float(ref["pid_filter"][0]) == pytest.approx(gamma0, rel=1e-12)
