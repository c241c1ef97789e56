"""A system that is not in the paper, n = 4, p = 3, s = 3, built in code from the parts."""

from __future__ import annotations

import numpy as np
import pytest

from mtnftc import (
    ActuatorFaults,
    Controller,
    ExternalFault,
    Funnel,
    LockInPlace,
    LossOfEffectiveness,
    Mode,
    MTNBasis,
    PeriodicSwitching,
    Plant,
    RandomSwitching,
    Reference,
    Scenario,
    SimulationOptions,
    scenario_to_dict,
    scenario_to_toml,
    simulate,
)
from mtnftc.simulation.engines.closed_loop import ClosedLoop

MODES = (
    Mode(
        h=("1 + 0.2*cos(x1)", "0.9 + 0.1*x1**2/(1 + x1**2)", "1"),
        l=("0.2*sin(x1)", "0.1*x1*x2", "-0.3*x3 + 0.1*x1*x2*x3", "0.1*x4*sin(x1)"),
        hbar=(1.0, 2.0, 0.5),
    ),
    Mode(
        h=("1.5", "1 + 0.1*sin(x2)**2", "1.2 + 0.1*cos(x3)"),
        l=("-0.2*x1", "0.3*x2*cos(x1)", "0.05*x3**3", "-x4 + 0.2*x1*x3"),
        hbar=(2.0, 1.0, 1.0),
    ),
    Mode(
        h=("1", "1", "0.9"),
        l=("0.1*x1**2", "-0.1*x2 + 0.1*x1", "0.2*x2*x3", "0.1*tanh(x4)*x2"),
        hbar=(0.5, 1.5, 2.0),
    ),
)


def build(switching=None, t_final=20.0, **controller):
    gains = {
        "q_m": 0.8,
        "mu": (6.0, 5.0, 4.0, 3.0),
        "c": 1.0,
        "Lambda": 1.0,
        "basis": MTNBasis("pure", 2),
        **controller,
    }
    return Scenario(
        name="four-state",
        plant=Plant(
            modes=MODES,
            x0=(0.1, 0.0, 0.0, 0.0),
            external_fault=ExternalFault("0.3*sin(x1) + 0.2*x2*x4", 10.0),
        ),
        actuators=ActuatorFaults(
            rho=(1.0, 0.8, 1.2),
            faults=(
                LossOfEffectiveness(actuator=1, time=5.0, w=0.4),
                LockInPlace(actuator=3, time=8.0, value=-0.5),
                LossOfEffectiveness(actuator=2, time=12.0, w=0.7),
            ),
        ),
        reference=Reference("0.3*sin(0.6*t) + 0.2*cos(0.2*t) - 0.2"),
        funnel=Funnel(xi_0=1.5, xi_inf=0.1, a=0.8, s_min=1.0, s_max=0.8),
        controller=Controller(**gains),
        switching=switching or PeriodicSwitching(dwell=2.5, sequence=(1, 3, 2)),
        simulation=SimulationOptions(t_final=t_final),
    )


def test_structure_and_derived_inputs():
    sc = build()
    assert (sc.n, sc.p, sc.s) == (4, 3, 3)
    rows = {(r["phase"], r["mode"]): (r["h_prime"], r["locked_sum"]) for r in sc.derived()}
    rho = (1.0, 0.8, 1.2)
    w = {0: (1, 1, 1), 1: (0.4, 1, 1), 2: (0.4, 1, 0), 3: (0.4, 0.7, 0)}
    for (phase, k), (hp, ls) in rows.items():
        hbar = MODES[k - 1].hbar
        assert hp == pytest.approx(sum(w[phase][j] * hbar[j] * rho[j] for j in range(3)))
        assert ls == pytest.approx(hbar[2] * -0.5 if phase >= 2 else 0.0)
    assert sorted({r["phase"] for r in sc.derived()}) == [0, 1, 2, 3]
    assert sc.breakpoints()[:6] == [2.5, 5.0, 7.5, 8.0, 10.0, 12.0]
    segs = ClosedLoop(sc).segments()
    assert [s.mode for s in segs[:5]] == [1, 3, 2, 1, 1]  # 7.5 s: switch, 8 s: fault
    assert ClosedLoop(sc).dim == 9


@pytest.mark.slow
def test_completes_inside_the_funnel():
    res = simulate(build(), engine="reference")
    assert res.status == "completed", res.message
    assert res.t_end == pytest.approx(20.0)
    assert np.all(res["margin"] > 0) and np.all(res.step_margin > 0)
    assert all(held for _, held, _ in res.claims()), res.claims()
    assert res.metrics["max_abs_state"] < 100.0
    # the three actuators fail as scheduled
    t = res.t
    late = t > 12.5
    np.testing.assert_allclose(res["v3"][late], -0.5)
    np.testing.assert_allclose(res["v2"][late], 0.7 * res["u2"][late], rtol=1e-13)
    np.testing.assert_allclose(res["v1"][late], 0.4 * res["u1"][late], rtol=1e-13)
    np.testing.assert_allclose(res["u2"], 0.8 * res["v0"], rtol=1e-13)
    assert set(np.unique(res["sigma"])) == {1.0, 2.0, 3.0}


@pytest.mark.slow
def test_random_switching_full_basis_completes():
    sc = build(
        switching=RandomSwitching(min_dwell=0.5, max_dwell=2.0, seed=11, s=3),
        basis=MTNBasis("full", 2),
        inputs="errors+reference",
        t_final=10.0,
    )
    res = simulate(sc, engine="reference")
    assert res.status == "completed", res.message
    assert res.metrics["funnel_kept"]


def test_round_trips_through_toml(tmp_path):
    from mtnftc import load_scenario

    sc = build()
    path = tmp_path / "four.toml"
    path.write_text(scenario_to_toml(sc), encoding="utf-8")
    assert scenario_to_dict(load_scenario(path)) == scenario_to_dict(sc)
