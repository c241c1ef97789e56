"""Controllers side by side: the ablations, mtnftc.compare and mtnftc compare."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from click.testing import CliRunner

import mtnftc
from mtnftc.cli import cli
from mtnftc.errors import ScenarioError
from mtnftc.simulation.engines.closed_loop import ClosedLoop
from mtnftc.studies.compare import basis_terms, compare, windows


@pytest.fixture(scope="module")
def example1():
    return mtnftc.load_scenario("paper-example-1").with_options(t_final=30.0)


def _law(sc, t=17.5, seed=4):
    """The control signals at a random state of the segment holding ``t``."""
    loop = ClosedLoop(sc)
    seg = next(s for s in loop.segments() if s.start <= t < s.end)
    rng = np.random.default_rng(seed)
    y = loop.initial_state() + rng.normal(scale=0.2, size=loop.dim)
    y[sc.n :] = np.abs(y[sc.n :]) + 0.7
    return loop, seg, y, loop.control(t, y, seg)


def test_no_vf_removes_46_and_48(example1):
    sc = replace(example1, controller=replace(example1.controller, external_fault_term=False))
    loop, seg, y, off = _law(sc)
    _, _, _, on = _law(example1)
    assert off.v_F == 0.0 and off.betahat_F_dot == 0.0
    assert on.v_F != 0.0 and on.betahat_F_dot != 0.0
    assert off.v_n == on.v_n  # (45) is untouched
    assert off.v0 == pytest.approx(on.v0 - on.v_F, rel=1e-15)
    assert loop.rhs(17.5, y, seg)[2 * sc.n] == 0.0


def test_no_lock_leaves_the_locked_sum_out(example1):
    # From 15 s actuator 2 is locked at 10: (45) is -(g_n + locked sum) / h'.
    sc = replace(example1, controller=replace(example1.controller, locked_compensation=False))
    seg_on = next(s for s in ClosedLoop(example1).segments() if s.start <= 17.5 < s.end)
    seg_off = next(s for s in ClosedLoop(sc).segments() if s.start <= 17.5 < s.end)
    assert seg_on.ctrl_locked_sum != 0.0 and seg_off.ctrl_locked_sum == 0.0
    assert seg_off.ctrl_h_prime == seg_on.ctrl_h_prime  # it still knows the phase's h'
    _, _, _, on = _law(example1)
    _, _, _, off = _law(sc)
    assert off.v_n - on.v_n == pytest.approx(seg_on.ctrl_locked_sum / seg_on.ctrl_h_prime)


@pytest.mark.parametrize("flag", ["external_fault_term", "locked_compensation"])
def test_ablations_agree_on_both_engines(example1, flag):
    sc = replace(example1, controller=replace(example1.controller, **{flag: False}))
    com = mtnftc.simulate(sc, engine="compiled")
    ref = mtnftc.simulate(sc, engine="reference")
    assert com.status == ref.status
    assert com.n_steps == ref.n_steps
    np.testing.assert_allclose(com["y"], ref["y"], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(com["betahat"], ref["betahat"], rtol=1e-9, atol=1e-12)
    if flag == "external_fault_term":
        assert np.all(com["betahat"] == sc.controller.betahat_F0)
        assert np.all(com["v_F"] == 0.0)


def test_compare_table(example1):
    cmp = compare(example1, ["mtn-ftc", "no-vF", "rbf"], timing=False)
    rows = {r["controller"]: r for r in cmp.rows}
    assert list(rows) == ["mtn-ftc", "no-vF", "rbf"]
    paper = cmp.results["mtn-ftc"]
    assert rows["mtn-ftc"]["min margin"] == paper.metrics["min_funnel_margin"]
    assert (
        rows["mtn-ftc"]["adaptive parameters"] == 4 and rows["no-vF"]["adaptive parameters"] == 3
    )
    # pure MTN of order 2: step i has i inputs and 2 i terms, 2 + 4 + 6 in all; RBF 9^i
    assert rows["mtn-ftc"]["basis terms"] == 12
    assert rows["rbf"]["basis terms"] == 9 + 81 + 729 == basis_terms(cmp.results["rbf"].scenario)
    # the rms windows: settle time, then cut at the faults at 15 and 25 s
    spans = windows(paper.scenario)
    assert [round(a, 6) for a, _ in spans] == [round(np.log(100.0), 6), 15.0, 25.0]
    t, g = paper.t, paper["gamma"]
    inside = (t >= 15.0) & (t < 25.0)
    assert rows["mtn-ftc"]["rms error [15, 25) s"] == pytest.approx(
        np.sqrt(np.mean(g[inside] ** 2)), rel=1e-12
    )
    u = np.vstack([paper["u1"], paper["u2"]])
    tv = np.sum(np.abs(np.diff(u, axis=1))) / (t[-1] - t[0])
    assert rows["mtn-ftc"]["TV(u) per s"] == pytest.approx(tv, rel=1e-12)
    assert "| mtn-ftc |" in cmp.markdown()
    assert cmp.csv().splitlines()[0].startswith("controller,status,stopped at [s],funnel kept")


def test_compare_rejections(example1):
    with pytest.raises(ScenarioError, match="unknown controller 'lqr'"):
        compare(example1, ["lqr"])
    ppc = replace(example1, controller=mtnftc.PPCController(k=(2.5, 3.5, 4.5)))
    with pytest.raises(ScenarioError, match="controller is the ppc baseline: the ablations"):
        compare(ppc, ["no-vF"])
    with pytest.raises(ScenarioError, match="given twice"):
        compare(example1, ["rbf", "rbf"])
    with pytest.raises(ScenarioError, match="a label is"):
        compare(example1, [], variants={"bad label": ["controller.mu[0]=3"]})
    with pytest.raises(ScenarioError, match=r"controller\.mu"):
        compare(example1, [], variants={"v": ["controller.mu=[1]"]})


def test_compare_command(tmp_path):
    out = tmp_path / "cmp"
    args = [
        "compare",
        "paper-example-1",
        "--set",
        "simulation.t_final=6",
        "--controllers",
        "mtn-ftc,unaware",
        "--variant",
        'wide:controller.approximator={kind="rbf", centres={low=-8, high=8, num=5}, width=2.5}',
        "--out",
        str(out),
        "--json",
    ]
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 0, res.output
    rows = json.loads(res.stdout)  # progress lines go to stderr
    assert [r["controller"] for r in rows] == ["mtn-ftc", "unaware", "wide"]
    assert rows[0]["ns per evaluation"] > 0
    names = {p.name for p in out.iterdir()}
    assert {"table.md", "table.csv", "compare.json", "funnel.png", "inputs.png"} <= names
    wide = mtnftc.load_scenario(out / "scenario-wide.toml")
    assert wide.controller.basis == mtnftc.RBFNetwork((-8.0, -4.0, 0.0, 4.0, 8.0), 2.5)
    again = CliRunner().invoke(cli, args)
    assert again.exit_code == 2 and "not empty" in again.output
    assert CliRunner().invoke(cli, [*args, "--force"]).exit_code == 0
    bad = CliRunner().invoke(cli, [*args[:-3], "--variant", "nolabel", "--out", str(tmp_path)])
    assert bad.exit_code == 2 and "LABEL:KEY=VALUE" in bad.output


def test_the_cli_default_is_the_library_default():
    # the CLI repeats the list (importing compare would slow its start-up): keep them equal
    from mtnftc.cli import cli
    from mtnftc.studies.compare import DEFAULT

    option = next(p for p in cli.commands["compare"].params if p.name == "controllers")
    assert option.default.split(",") == list(DEFAULT)
