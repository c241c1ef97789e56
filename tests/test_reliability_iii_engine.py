"""Reliability III (issue 22), the engines' part: numbers that overflowed, hid or were chosen.

Each case is checked against an independent expectation (the reference engine, a
recurrence or formula written here, or the generator's pure-Python text in
docs/implementation.md), in both engines where both run it.

| case | before | now | test |
|---|---|---|---|
| Example 1 at 1 kHz, `quantisation = 1e-20` | compiled: diverged at 0.11 s (int64 floor overflowed); reference: completed | both complete, the same steps and outputs | `test_fine_quantisation_is_computed_in_floats` |
| PPC on Example 2 (k = 2, 8), 50 s | inner error e2 at 99.8 % of its funnel, not reported; "all claims held" | `min_inner_funnel_margin` [0.0011] (both engines, batches too) and a claim line for the inner funnels | `test_ppc_inner_funnel_margins_are_metrics`, `test_a_long_ppc_run_reports_its_tight_inner_funnel` |
| PPC on Example 1 starting at its step-2 funnel's edge | `solver_failed: Required step size ...`, "[held] error inside the funnel" | the message names e2 and rho2, `event["inner_funnel"] = 2`, no claim held | `test_a_failure_at_an_inner_edge_names_the_funnel` |
| PPC on Example 1 with equal gains (2, 2, 2) | `solver_failed: more than max_steps`, "[held] error inside the funnel" | the message names e3 and rho3; no claim held | `test_equal_gains_stall_at_the_third_funnel` |
| Example 1 / 2 at T = 3 ms, peak abs(u) | 10.92 / 5.22 (the 0.01 s grid) | 38.09 / 5.45: the held commands at every sample (energy: their exact integral) | `test_held_commands_are_measured_at_their_samples` |
| Example 1 at 1 kHz over 50 s, peak abs(u) | 57.73 (grid) | 58.00, what every sample shows | `test_held_commands_are_measured_at_their_samples` |
| a sampled run failing between output points | "status: PARTIAL: solver_failed at t=0 s", message "at t = 0.00438632" | the status line at t=0.00438632 s, "at the last output point (t = 0 s)", no claim held | `test_the_status_line_gives_the_time_the_message_gives` |
| saturation with a 50 %-effective actuator | only `sat(w u + V)` | `saturation_on = "command"`: `w sat(u) + V`; default unchanged | `test_saturation_on_the_command_or_the_output` |
| Example 1, 100 Hz, saturation 25, rate 3000 | the held u1 at -32.7 at the second sample, 192 after the fault | kept in [-25, 25], then [-50, 50] (w = 0.5); the locked actuator's free | `test_the_rate_limited_state_stays_where_the_saturation_passes_it` |
| the same at rate 300 | diverged at 0.45 s, actuator 1 delivering -7.1 while the law commanded +2.5e15 | diverges at 0.48 s (the estimates wind up: the paper's laws have no guard), delivering +20, the law's way | `test_a_slow_actuator_no_longer_delivers_against_the_law` |
| the rate limiter's start | always at rest (u = 0) | `rate_limit_start = "first_command"`: u_0 = rho v0_0 | `test_the_rate_limiter_can_start_at_the_first_command` |
| the noise generator | documented as "murmur3 finaliser, Box-Muller" | exact pure-Python text in docs/implementation.md, equal to both engines' | `test_the_documented_noise_generator_is_the_engines` |
| the actuator and sensor settings in `mtnftc export` | (none) | not exported, and none changes the exported code (the host's hardware) | `test_the_actuator_settings_do_not_reach_the_exported_controller` |

Each row's test fails without its fix (checked against the tree before it: the noise
generator's row fails without the documented text it reads).
"""  # noqa: E501 (the table's rows)

from __future__ import annotations

import math
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from test_sampled import _agree

import mtnftc
from mtnftc.control.baselines import PPCController, ppc_law, ppc_widths
from mtnftc.errors import ScenarioError
from mtnftc.export.core import controller_data, export_files
from mtnftc.output import summary_text
from mtnftc.scenario.files import scenario_from_dict, scenario_to_dict
from mtnftc.simulation.engines.kernel.sampling import floor_float, gauss, quantise
from mtnftc.system.implementation import Implementation

DOCS = Path(__file__).resolve().parents[1] / "docs" / "implementation.md"


@pytest.fixture(scope="module")
def ex1():
    return mtnftc.load_scenario("paper-example-1")


def _with(sc, **settings):
    return replace(sc, implementation=Implementation(**settings))


def _faults_at(sc, t):
    """``sc`` with its actuator faults moved to ``t``."""
    faults = tuple(replace(f, time=t) for f in sc.actuators.faults)
    return replace(sc, actuators=replace(sc.actuators, faults=faults))


def _samples(res, T):
    """Return the sample instants of a run on an output grid of step T, and their points.

    At a segment boundary the grid holds two points at one time; the later one is after
    the sample. ``t_final`` is no sample (the run ends there).
    """
    t = res.t
    last = np.flatnonzero(np.diff(t) > 0)
    return t[last], last


def _no_claim_held(res):
    assert not any(held for _, held, _ in res.claims())
    assert "[held]" not in summary_text(res)


# -- 1. quantisation in floats ------------------------------------------------------------


def test_fine_quantisation_is_computed_in_floats(ex1):
    assert floor_float(1e300) == 1e300 and floor_float(-2.5) == -3.0
    assert math.isnan(floor_float(math.nan)) and floor_float(-math.inf) == -math.inf
    x, q = 0.0123, 1e-20  # x / q = 1.23e18: past 2^52, its own floor
    assert quantise(x, q) == q * (x / q + 0.5)
    assert quantise(0.01237, 2.5e-3) == 0.0125
    sc = _with(ex1, sample_time=0.001, quantisation=1e-20).with_options(t_final=0.15)
    com, ref = _agree(sc)  # the compiled engine diverged at 0.11 s
    assert com.status == ref.status == "completed"


# -- 2. the PPC's inner funnels -----------------------------------------------------------


def _ppc(name, **ctrl):
    return replace(mtnftc.load_scenario(name), controller=PPCController(**ctrl))


def _inner_margins(res):
    """The inner funnels' smallest margins over the output points, from the series."""
    n = res.scenario.n
    ratios = [np.abs(res[f"e{i}"] / res[f"rho{i}"]) for i in range(2, n + 1)]
    return [0.5 * (1.0 - float(np.max(r))) for r in ratios]


def test_ppc_inner_funnel_margins_are_metrics():
    sc = _ppc("demo-4state", k=(1.7, 6.5, 27.0, 110.0)).with_options(t_final=3.0)
    com, ref = mtnftc.simulate(sc, engine="compiled"), mtnftc.simulate(sc, engine="reference")
    assert com.status == ref.status == "completed"
    got = com.metrics["min_inner_funnel_margin"]
    np.testing.assert_allclose(got, ref.metrics["min_inner_funnel_margin"], rtol=1e-5)
    points = _inner_margins(ref)
    for step, (margin, seen) in enumerate(zip(got, points, strict=True), start=2):
        assert 0.0 < margin <= seen + 1e-12, step  # the steps between the points count too
        assert margin == pytest.approx(seen, rel=0.05), step
    batch = mtnftc.simulate_many(
        [sc, mtnftc.load_scenario("demo-4state").with_options(t_final=3.0)]
    )
    np.testing.assert_allclose(batch["min_inner_funnel_margin"][0], got, rtol=1e-12)
    assert np.isnan(batch["min_inner_funnel_margin"][1]).all()  # the paper's has none
    paper = mtnftc.simulate(mtnftc.load_scenario("demo-4state").with_options(t_final=0.1))
    assert "min_inner_funnel_margin" not in paper.metrics


def test_a_long_ppc_run_reports_its_tight_inner_funnel():
    res = mtnftc.simulate(_ppc("paper-example-2", k=(2.0, 8.0)), engine="compiled")
    assert res.status == "completed"
    (margin,) = res.metrics["min_inner_funnel_margin"]
    (seen,) = _inner_margins(res)
    assert margin <= seen and seen == pytest.approx(0.5 * (1 - 0.99755), rel=1e-3)
    claim = [c for c in res.claims() if "inner error" in c[0]]
    assert claim and claim[0][1] and f"e2 {margin:.3g}" in claim[0][2]
    assert "inner funnels: e2 0.001" in summary_text(res)


def _at_the_edge(ex1):
    """Example 1's PPC with step 2's funnel starting 1e-7 (relative) outside e_2(0)."""
    ctrl = PPCController(k=(2.0, 8.0, 32.0), rho_inf=0.05)
    rho0 = ppc_widths(ctrl, ex1.funnel, ex1.plant.x0, float(ex1.reference.evaluate(0.0)))
    e2 = (rho0[0] - 0.05) / 2.0  # the default rho0 is 2 |e_2(0)| + rho_inf
    ctrl = replace(ctrl, rho0=(e2 * (1.0 + 1e-7), 1000.0))
    return replace(ex1, controller=ctrl).with_options(t_final=1.0, max_steps=500)


def test_a_failure_at_an_inner_edge_names_the_funnel(ex1):
    sc = _at_the_edge(ex1)
    tail = ", with the PPC's inner error e2 at the edge of its funnel rho2"
    runs = [mtnftc.simulate(sc, engine=e) for e in ("compiled", "reference")]
    for res in runs:
        assert res.status == "solver_failed" and res.message.endswith(tail), res.message
        assert res.event["inner_funnel"] == 2
        assert res.metrics["min_inner_funnel_margin"][0] < 1e-6
        _no_claim_held(res)
    assert runs[0].message == runs[1].message
    assert mtnftc.simulate_many([sc])["message"][0] == runs[0].message


def test_equal_gains_stall_at_the_third_funnel(ex1):
    sc = replace(ex1, controller=PPCController(k=(2.0, 2.0, 2.0)))
    res = mtnftc.simulate(sc.with_options(t_final=6.0, max_steps=4000), engine="compiled")
    assert res.status == "solver_failed"
    assert res.message.startswith("more than max_steps = 4000 step attempts")
    assert res.message.endswith("with the PPC's inner error e3 at the edge of its funnel rho3")
    assert res.metrics["min_inner_funnel_margin"][1] < 1e-6 < res.metrics["min_funnel_margin"]
    _no_claim_held(res)


# -- 3. held signals at their samples; the status line ------------------------------------


def _holds(res, T):
    """Return the sample instants ``k T`` of a run and an output point inside each hold.

    The output grid must be finer than ``T``: the point is the first one past ``t_k + T / 8``,
    inside ``(t_k, t_{k+1})``, where the held values are those of sample ``k``.
    """
    tk = T * np.arange(math.ceil(res.t_end / T - 1e-9))
    inside = np.searchsorted(res.t, tk + T / 8)
    assert np.all(res.t[inside] < tk + T)
    return tk, inside


@pytest.mark.parametrize("name", ["paper-example-1", "paper-example-2"])
def test_held_commands_are_measured_at_their_samples(name):
    T = 0.003  # most samples fall between the 0.01 s output points
    sc = _with(mtnftc.load_scenario(name), sample_time=T).with_options(t_final=333 * T)
    fine = mtnftc.simulate(sc.with_options(output_dt=T / 4), engine="compiled")
    tk, inside = _holds(fine, T)
    u = np.stack([fine[f"u{j}"][inside] for j in (1, 2)])  # the held commands, sample by sample
    peak = np.max(np.abs(u), axis=1)
    energy = float(np.sum(np.sum(u**2, axis=0) * np.diff(np.append(tk, fine.t_end))))
    for engine in ("compiled", "reference"):
        m = mtnftc.simulate(sc, engine=engine).metrics
        np.testing.assert_array_equal(m["max_abs_input"], peak)
        assert m["control_energy"] == pytest.approx(energy, rel=1e-12)
        assert m["max_abs_actuator_output"] == pytest.approx(list(peak), rel=1e-12)
    batch = mtnftc.simulate_many([sc])
    np.testing.assert_array_equal(batch["max_abs_input"][0], peak)
    assert batch["control_energy"][0] == pytest.approx(energy, rel=1e-12)
    if name == "paper-example-1":  # the case: the whole horizon at 1 kHz
        sc = _with(mtnftc.load_scenario(name), sample_time=0.001)
        m = mtnftc.simulate(sc, engine="compiled").metrics
        fine = mtnftc.simulate(sc.with_options(output_dt=0.0005), engine="compiled")
        assert m["max_abs_input"][0] == np.max(np.abs(fine["u1"])) == pytest.approx(58.00008)


def _blows_up():
    """Example 1 with x3' = 200 x3^3 from x3(0) = 1, at 1 kHz: fails at t = 0.0044."""
    data = scenario_to_dict(mtnftc.load_scenario("paper-example-1"))
    data["plant"]["x0"] = [0.01, 0.1, 1.0]
    for mode in data["plant"]["modes"]:
        mode["l"][2] = "200*x3**3"
    data["simulation"]["t_final"] = 0.05
    data["implementation"] = {"sample_time": 0.001}
    return scenario_from_dict(data, "blow-up")


def test_the_status_line_gives_the_time_the_message_gives():
    for engine in ("compiled", "reference"):
        res = mtnftc.simulate(_blows_up(), engine=engine)
        assert res.status == "solver_failed" and res.t_end == 0.0  # no output point since
        stop = float(re.search(r"at t = (\S+)$", res.message).group(1))
        assert res.stop_time == res.event["time"] == pytest.approx(stop, rel=1e-5)
        text = summary_text(res)
        assert f"status: PARTIAL: solver_failed at t={stop:.6g} s (of 0.05 s)" in text
        assert "at the last output point (t = 0 s): gamma 0.01" in text
        _no_claim_held(res)


# -- 4. actuator semantics ----------------------------------------------------------------


@pytest.mark.parametrize(("on", "s"), [("output", 12.0), ("command", 20.0)])
def test_saturation_on_the_command_or_the_output(ex1, on, s):
    # Above the lock value, 10; on the command, 12 leaves too little: the run diverges.
    sc = _with(_faults_at(ex1, 0.3), saturation=s, saturation_on=on).with_options(t_final=1.0)
    com, ref = _agree(sc)
    for res in (com, ref):
        after = res.t > 0.3  # actuator 1 at w = 0.5
        u, v = res["u1"][after], res["v1"][after]
        expect = 0.5 * np.clip(u, -s, s) if on == "command" else np.clip(0.5 * u, -s, s)
        np.testing.assert_allclose(v, expect, rtol=1e-15, atol=0.0)
        assert np.max(np.abs(u)) > 2 * s  # the clip bites
        assert np.max(np.abs(v)) == (s / 2 if on == "command" else s)
    data = scenario_to_dict(sc)
    assert data["implementation"].get("saturation_on") == (None if on == "output" else on)
    assert scenario_from_dict(data).implementation == sc.implementation


@pytest.mark.parametrize(
    ("settings", "match"),
    [
        ({"saturation": 20.0, "saturation_on": "input"}, r"saturation_on: must be one of"),
        ({"saturation_on": "command"}, r"saturation_on: 'command' changes how.*saturation"),
        ({"sample_time": 0.01, "rate_limit_start": "first_command"}, r"rate_limit_start:.*"),
        ({"sample_time": 0.01, "rate_limit": 5.0, "rate_limit_start": 1}, r"must be one of"),
    ],
)
def test_the_new_settings_are_checked(settings, match):
    with pytest.raises(ScenarioError, match=match):
        Implementation(**settings)


def _held(v0, rate, T, low, high, start):
    """The rate limiter written out: slew towards v0_k by rate T, kept in [low_k, high_k]."""
    out, u = [], start
    for k, target in enumerate(v0):
        u = u + min(max(target - u, -rate * T), rate * T)
        u = min(max(u, low[k]), high[k])
        out.append(u)
    return np.array(out)


def test_the_rate_limited_state_stays_where_the_saturation_passes_it(ex1):
    T, s, rate, tf = 0.01, 25.0, 3000.0, 0.5  # faults: v1 = 0.5 u1, v2 locked at 10
    settings = {"sample_time": T, "saturation": s, "rate_limit": rate}
    sc = _with(_faults_at(ex1, tf), **settings).with_options(t_final=1.0, output_dt=T)
    com, ref = _agree(sc)
    for res in (com, ref):
        t, last = _samples(res, T)
        v0 = res["v0"][last]
        healthy = t < tf - 1e-12
        lo1 = np.where(healthy, -s, -s / 0.5)  # (-s - V) / w, V = 0
        lo2 = np.where(healthy, -s, -np.inf)  # locked: no command has an effect
        u1 = _held(v0, rate, T, lo1, -lo1, 0.0)
        u2 = _held(v0, rate, T, lo2, -lo2, 0.0)
        np.testing.assert_array_equal(res["u1"][last], u1)
        np.testing.assert_array_equal(res["u2"][last], u2)
        assert np.max(np.abs(u1[healthy])) == s < np.max(np.abs(v0[healthy]))  # it bites
        assert np.max(np.abs(u2[~healthy])) > s  # the locked one's is free


def test_a_slow_actuator_no_longer_delivers_against_the_law(ex1):
    # At 3 per sample the run still diverges (the estimates wind up), but the actuator,
    # no longer wound up beyond its limit, pushes the way the law asks.
    sc = _with(ex1, sample_time=0.01, saturation=25.0, rate_limit=300.0)
    for engine in ("compiled", "reference"):
        res = mtnftc.simulate(sc.with_options(t_final=1.0), engine=engine)
        assert res.status == "diverged" and res.stop_time == pytest.approx(0.48)
        values = res.event["values"]
        assert values["v0"] > 1e8 and 0.0 < values["v1"] <= 25.0  # was -7.1 at 0.45 s


@pytest.mark.parametrize("start", ["rest", "first_command"])
def test_the_rate_limiter_can_start_at_the_first_command(ex1, start):
    T, rate = 0.01, 40.0
    sc = _with(ex1, sample_time=T, rate_limit=rate, rate_limit_start=start)
    com, ref = _agree(sc.with_options(t_final=0.1, output_dt=T))
    for res in (com, ref):
        _, last = _samples(res, T)
        v0 = res["v0"][last]
        first = v0[0] if start == "first_command" else 0.0 + min(max(v0[0], -0.4), 0.4)
        inf = np.full(v0.size, np.inf)
        expect = _held(v0[1:], rate, T, -inf, inf, first)
        assert res["u1"][last][0] == first
        np.testing.assert_array_equal(res["u1"][last][1:], expect)
    data = scenario_to_dict(sc)
    assert data["implementation"].get("rate_limit_start") == (None if start == "rest" else start)


def _documented_noise():
    """Run the generator's pure-Python text from docs/implementation.md (our own docs)."""
    text = DOCS.read_text(encoding="utf-8")
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    (block,) = [b for b in blocks if "def gauss(" in b]
    namespace: dict = {}
    exec(compile(block, str(DOCS), "exec"), namespace)  # the project's own text, never a user's
    return namespace


def test_the_documented_noise_generator_is_the_engines():
    doc = _documented_noise()
    rng = np.random.default_rng(22)
    seeds = [0, 1, 2**32 - 1, *rng.integers(0, 2**32, 5).tolist()]
    for seed in seeds:
        for k in [0, 1, 7, 9_999_999, *rng.integers(0, 2**32, 3).tolist()]:
            for i in range(4):
                assert doc["gauss"](seed, k, i) == gauss(seed, k, i)
    # Both engines' controllers see the documented readings: the PPC holds no state, so
    # the held command of sample k is its law at the reading of x(t_k).
    T, std, q, seed = 0.01, (0.003, 0.02), 1e-3, 40499
    base = mtnftc.load_scenario("paper-example-2")
    sc = _with(_ppc("paper-example-2", k=(2.0, 8.0)), sample_time=T, noise=list(std))
    sc = replace(sc, implementation=replace(sc.implementation, quantisation=q, noise_seed=seed))
    sc = sc.with_options(t_final=0.2, output_dt=T)
    rho0 = sc.controller.constants(sc)  # the PPC's rho_i(0)
    for engine in ("compiled", "reference"):
        res = mtnftc.simulate(sc, engine=engine)
        t, last = _samples(res, T)
        for k, (tk, j) in enumerate(zip(t[:-1], last[:-1], strict=True)):  # t_final: none
            x = [doc["reading"](float(res[f"x{i + 1}"][j]), std[i], q, seed, k, i) for i in (0, 1)]
            y_d = [float(base.reference.evaluate(tk))]
            v0 = float(ppc_law(sc.controller, sc.funnel, tk, np.array(x), y_d, rho0).v0)
            assert res["v0"][j] == pytest.approx(v0, rel=1e-13, abs=1e-13), (engine, k)


@pytest.mark.parametrize("lang", ["c", "python"])
def test_the_actuator_settings_do_not_reach_the_exported_controller(ex1, lang):
    plain = export_files(controller_data(_with(ex1, sample_time=0.01)), lang, "ctrl")
    host = {"saturation": 30.0, "saturation_on": "command", "rate_limit": 500.0}
    host |= {"rate_limit_start": "first_command", "noise": 1e-3, "quantisation": 1e-4}
    host["measurement_delay"] = 0.02
    chosen = _with(ex1, sample_time=0.01, **host)
    assert export_files(controller_data(chosen), lang, "ctrl") == plain
