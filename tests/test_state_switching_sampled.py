"""State-dependent switching with sampled-data control (issue 10), both engines.

The plant switches at the located instant, also between two samples; the held command
keeps driving the plant (the new mode's ``hbar``) until the controller's next sample,
which sees the mode then in force. A sample instant within ``SAMPLE_TOL * T`` of a
switch is taken once, at the switch if it comes after it. Runs are short.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from test_state_switching import _sliding as continuous_sliding

import mtnftc
from mtnftc.scenario.files import (
    load_scenario,
    scenario_from_dict,
    scenario_to_dict,
    scenario_to_toml,
)
from mtnftc.simulation.engines._layout import SAMPLE_TOL
from mtnftc.simulation.engines.closed_loop import ClosedLoop
from mtnftc.simulation.plotting import switching_times
from mtnftc.system.implementation import Implementation

HBAR = (1.0, 2.5)  # the hand plant's modes differ only in hbar


def _hand(when: str = "x1 > 0.2", T: float = 0.05, t_final: float = 1.0, **settings):
    """x1' = x2, x2' = hbar_k u: between samples x2 is linear in t and x1 quadratic."""
    switching = {"kind": "state", "regions": [{"mode": 2, "when": when}, {"mode": 1}]}
    switching.update({k: settings.pop(k) for k in ("hysteresis", "min_dwell") if k in settings})
    data = {
        "name": "hand",
        "plant": {
            "x0": [0.0, 0.0],
            "modes": [{"h": ["1.0"], "l": ["0", "0"], "hbar": [hbar]} for hbar in HBAR],
        },
        "actuators": {"rho": [1.0]},
        "reference": {"y_d": "0.5"},
        "funnel": {"xi_0": 2.0, "xi_inf": 0.1, "a": 1.0, "s_min": 1.0, "s_max": 1.0},
        "controller": {"q_m": 0.8, "mu": [3.0, 3.0]},
        "switching": switching,
        "simulation": {"t_final": t_final, "output_dt": settings.pop("output_dt", T)},
        "implementation": {"sample_time": T, **settings},
    }
    return scenario_from_dict(data, "hand")


def _sliding(T: float = 0.02, **switching):
    """test_state_switching's sliding plant (drifts towards x1 = 0.5), 3 s, sampled every T."""
    data = scenario_to_dict(continuous_sliding(**switching))
    data["simulation"]["t_final"] = 3.0
    data["implementation"] = {"sample_time": T}
    return scenario_from_dict(data, "sliding")


def _example1(when: str, hysteresis: float, t_final: float = 4.0, **implementation):
    """Example 1 switched by a region, its faults at 1.5555 s (inside a sample interval)."""
    data = scenario_to_dict(mtnftc.load_scenario("paper-example-1"))
    data["switching"] = {
        "kind": "state",
        "regions": [{"mode": 2, "when": when}, {"mode": 1}],
        "hysteresis": hysteresis,
    }
    for fault in data["actuators"]["faults"]:
        fault["time"] = 1.5555
    data["simulation"]["t_final"] = t_final
    data["implementation"] = {"sample_time": 0.01, **implementation}
    return scenario_from_dict(data, "sampled, state-switched example 1")


def _agree(sc):
    """Run both engines; the same points, switch instants to 1e-8, states to the tolerance."""
    ref = mtnftc.simulate(sc, engine="reference")
    com = mtnftc.simulate(sc, engine="compiled")
    assert com.status == ref.status, (com.message, ref.message)
    assert com.message == ref.message
    assert com.t.shape == ref.t.shape
    np.testing.assert_allclose(com.t, ref.t, rtol=0, atol=1e-8)
    np.testing.assert_allclose(switching_times(com), switching_times(ref), rtol=0, atol=1e-8)
    np.testing.assert_array_equal(com["sigma"], ref["sigma"])
    o, names = sc.simulation, [*ClosedLoop(sc).state_names[: sc.n], "v0", "u1"]
    for name in names + [n for n in ("betahat", "betahat_2") if n in ref.names]:
        scale = float(np.max(np.abs(ref[name])))
        bound = 100.0 * (o.rtol * (1.0 + scale) + o.atol)  # as test_sampled's _agree
        assert abs(com[name][-1] - ref[name][-1]) <= bound, name
        assert np.max(np.abs(com[name] - ref[name])) <= bound, name
    assert com.n_steps == ref.n_steps and com.n_rhs == ref.n_rhs
    return ref, com


def _state_at(res, loop: ClosedLoop, j: int, x_from: int | None = None) -> np.ndarray:
    """The closed-loop state at output point ``j`` (its ``x`` from point ``x_from``)."""
    names = [*loop.state_names[: loop.dim - loop.held_count], "v0"]
    names += [f"u{i + 1}" for i in range(loop.p)]
    y = np.array([res[name][j] for name in names])
    if x_from is not None:
        y[: loop.n] = [res[f"x{i + 1}"][x_from] for i in range(loop.n)]
    return y


def _inside(times, T):
    """The instants farther than the tolerance from every sample instant."""
    k = np.floor(times / T + 0.5)
    return times[np.abs(k * T - times) > 10 * SAMPLE_TOL * T]


# -- both engines ----------------------------------------------------------------------


def test_engines_agree_with_switches_between_samples_and_faults():
    h = 0.02
    ref, com = _agree(_example1("x2 > 0.3", h))
    times = switching_times(ref)
    assert times.size >= 8 and _inside(times, 0.01).size == times.size
    for res in (ref, com):
        for t in switching_times(res):  # the switch ends a piece at res.t[k]; then the next
            k = int(np.searchsorted(res.t, t))
            before, after = res["sigma"][k], res["sigma"][k + 1]
            assert res["x2"][k] - 0.3 == pytest.approx(h if after == 2.0 else -h, abs=1e-9)
            assert before != after


def test_a_batch_runs_sampled_state_switched_variants():
    base = _hand("x1 > 0.2", hysteresis=0.05)
    batch = mtnftc.simulate_many(base, {"switching.hysteresis": [0.05, 0.02]}, threads=1)
    for i, h in enumerate((0.05, 0.02)):
        one = mtnftc.simulate(_hand("x1 > 0.2", hysteresis=h))
        assert batch["status"][i] == one.status == "completed"
        assert batch["control_energy"][i] == pytest.approx(one.metrics["control_energy"])


# -- the held command across a switch, by hand -----------------------------------------


@pytest.mark.parametrize("engine", ["reference", "compiled"])
def test_a_switch_between_samples_by_hand(engine):
    """The switch instant and the next sample's x from the quadratic x1, the linear x2."""
    T, h, c = 0.0625, 0.05, 0.2  # binary fractions: the grid points hit the samples exactly
    res = mtnftc.simulate(_hand(f"x1 > {c}", T, hysteresis=h, output_dt=T / 4), engine=engine)
    assert res.status == "completed"
    (t_sw,) = switching_times(res)
    k = math.floor(t_sw / T)
    (i,) = np.flatnonzero(res.t == k * T)  # the grid point, after the sample
    (j,) = np.flatnonzero(res.t == (k + 1) * T)
    x1, x2, u = res["x1"][i], res["x2"][i], res["u1"][i]
    assert u != 0.0 and 1e-3 < t_sw - k * T < T - 1e-3  # well inside the interval
    # In mode 1 until x1 = c + h: 0.5 hbar_1 u tau^2 + x2 tau + x1 - (c + h) = 0.
    a, b, d = 0.5 * HBAR[0] * u, x2, x1 - (c + h)
    roots = np.roots([a, b, d])
    tau = min(r.real for r in roots if abs(r.imag) < 1e-12 and r.real > 0)
    assert t_sw == pytest.approx(k * T + tau, abs=1e-10)
    # Then mode 2 with the same held command: x2's slope jumps from hbar_1 u to hbar_2 u.
    rest = T - tau
    x2_sw = x2 + HBAR[0] * u * tau
    assert res["x2"][j] == pytest.approx(x2_sw + HBAR[1] * u * rest, abs=1e-10)
    assert res["x1"][j] == pytest.approx(
        c + h + x2_sw * rest + 0.5 * HBAR[1] * u * rest**2, abs=1e-10
    )
    # The held command is constant over the interval, on both sides of the switch.
    span = (res.t >= k * T) & (res.t < (k + 1) * T)
    assert np.unique(res["sigma"][span]).tolist() == [1.0, 2.0]
    assert span.sum() >= 6  # the grid points and both ends of the switch
    for name in ("v0", "u1", "v1", "betahat"):
        assert np.all(res[name][span] == res[name][i]), name
    assert res["v0"][j] != res["v0"][i]  # the next sample changes it


# -- a sample instant and a switch at the same time ------------------------------------


def _switch_at_sample(offset: float, engine: str):
    """Run the hand plant with the threshold set so that it switches ``offset`` after 5 T.

    Until the switch the run does not depend on the threshold: x at 5 T is read from a
    run that switches later.
    """
    T, k = 0.05, 5
    probe = mtnftc.simulate(_hand("x1 > 0.3", T), engine="reference")
    (i,) = np.flatnonzero(np.abs(probe.t - k * T) < 1e-12)
    c = float(probe["x1"][i] + probe["x2"][i] * offset)
    sc = _hand(f"x1 > {c!r}", T)
    return sc, mtnftc.simulate(sc, engine=engine), k * T


@pytest.mark.parametrize("engine", ["reference", "compiled"])
@pytest.mark.parametrize("fraction", [-0.6, 0.0, 0.6, 3.0])
def test_a_sample_at_a_switch_is_taken_once_in_the_mode_then_in_force(engine, fraction):
    """Within the tolerance before k T: sampled at the switch, in the new mode; after it
    (or at it, to rounding, once sampled): not sampled again, the old mode seen."""
    T = 0.05
    tol = SAMPLE_TOL * T
    sc, res, t_k = _switch_at_sample(fraction * tol, engine)
    (t_sw,) = switching_times(res)
    assert t_sw - t_k == pytest.approx(fraction * tol, abs=0.02 * tol)
    # One sample per instant 0, T, ..., t_final - T: the estimates take 20 values.
    assert np.unique(res["betahat"]).size == round(sc.simulation.t_final / T)
    near = np.flatnonzero(np.abs(res.t - t_k) <= 4 * tol)
    before = near[0] - 1  # a point of the previous sample interval
    (post,) = [j for j in near if res["betahat"][j] != res["betahat"][before]][:1]
    assert np.all(res["betahat"][near[near >= post]] == res["betahat"][post])  # no 2nd jump
    mode = int(res["sigma"][post])
    assert mode == (2 if fraction < 0 else 1 if fraction > 0 else mode)
    assert res.t[post] == (t_sw if mode == 2 else t_k)
    loop = ClosedLoop(sc)
    y_pre = _state_at(res, loop, before, x_from=post)  # x then, the rest held since before
    held = loop.dim - loop.held_count  # v0_held's index
    seg = loop.segments()[0]
    v0 = {m: loop.sample(res.t[post], y_pre, loop.with_mode(seg, m))[held] for m in (1, 2)}
    assert res["v0"][post] == pytest.approx(v0[mode], rel=1e-12, abs=1e-14)
    assert abs(v0[1] - v0[2]) > 1e-3  # the mode does make a difference


@pytest.mark.parametrize("engine", ["reference", "compiled"])
def test_two_boundaries_near_one_sample_take_it_once(engine):
    """A fault at 0.3 s (30 T) and its detection 2e-9 s later: two segment starts within
    the tolerance (1e-8 s) of one sample, which was taken twice before take_sample."""
    ex1 = mtnftc.load_scenario("paper-example-1")
    faults = tuple(replace(f, time=0.3) for f in ex1.actuators.faults)
    sc = replace(
        ex1,
        actuators=replace(ex1.actuators, faults=faults),
        implementation=Implementation(sample_time=0.01, detection_delay=2e-9),
    ).with_options(t_final=0.5)
    res = mtnftc.simulate(sc, engine=engine)
    assert res.status == "completed"
    assert np.unique(res["betahat"]).size == np.unique(res["betahat_1"]).size == 50


@pytest.mark.parametrize("fraction", [-0.6, 0.6])
def test_engines_agree_where_a_switch_meets_a_sample(fraction):
    T = 0.05
    sc, _, _ = _switch_at_sample(fraction * SAMPLE_TOL * T, "reference")
    _agree(sc)


# -- dwell time, the Zeno cap, noise ---------------------------------------------------


def test_min_dwell_with_sampling():
    sc = _sliding(T=0.02, min_dwell=0.05)
    ref, com = _agree(sc)
    assert ref.status == "completed"
    times = switching_times(com)
    gaps = np.diff(times)
    assert times.size > 10 and np.min(gaps) >= 0.05 - 1e-12
    at_dwell_end = times[1:][np.abs(gaps - 0.05) < 1e-12]  # met during the dwell time
    assert at_dwell_end.size > 10 and _inside(at_dwell_end, 0.02).size == at_dwell_end.size
    assert np.any(np.abs(gaps - 0.05) > 1e-3)  # and located as events too


def test_a_chattering_sampled_switch_ends_as_zeno():
    ref, com = _agree(_sliding(T=0.02, max_switches=25))
    assert ref.status == "zeno"
    assert "more than max_switches = 25 switches" in com.message
    assert np.count_nonzero(np.diff(ref["sigma"])) == 25  # at one instant: x1 = 0.5
    assert ref["x1"][-1] == pytest.approx(0.5, abs=1e-12) and ref.t[-1] < 0.5


@pytest.mark.parametrize(
    "settings",
    [
        {"sample_time": 0.01},
        {"sample_time": 0.002, "quantisation": 0.001, "measurement_delay": 0.004},
    ],
    ids=["noise", "noise-quantised-delayed"],
)
def test_noise_does_not_switch_the_plant_but_reaches_the_controller(settings):
    """The plant switches on the true state, the controller samples the noisy one."""
    h, std = 0.01, 0.02  # noise twice the hysteresis
    noise = {"noise": [0.001, std, 0.001], "noise_seed": 7}
    sc = _example1("x2 > 0.3", h, t_final=2.0, **settings, **noise)
    ref, _ = _agree(sc)
    T = settings["sample_time"]
    plain = mtnftc.simulate(_example1("x2 > 0.3", h, t_final=2.0, sample_time=T))
    assert ref.status == plain.status == "completed"
    times = switching_times(ref)
    assert times.size >= 4
    for t in times:  # the true x2 is at the threshold +- h at every switch
        k = int(np.searchsorted(ref.t, t))
        after = ref["sigma"][k + 1]
        assert ref["x2"][k] - 0.3 == pytest.approx(h if after == 2.0 else -h, abs=1e-9)
    assert np.max(np.abs(ref["v0"] - np.interp(ref.t, plain.t, plain["v0"]))) > 1e-3


# -- scenario files --------------------------------------------------------------------


def test_sampled_state_switching_round_trips_through_the_scenario_file(tmp_path):
    sc = _hand("x1 > 0.2", 0.05, hysteresis=0.05, min_dwell=0.02, noise=0.001, rate_limit=50.0)
    path = tmp_path / "hand.toml"
    path.write_text(scenario_to_toml(sc), encoding="utf-8")
    again = load_scenario(path)
    assert again.switching == sc.switching and again.implementation == sc.implementation
    a, b = mtnftc.simulate(sc), mtnftc.simulate(again)
    assert a.status == b.status == "completed"
    np.testing.assert_array_equal(switching_times(a), switching_times(b))
    np.testing.assert_array_equal(a["v0"], b["v0"])
