"""Falsification (mtnftc.falsify, mtnftc falsify): the search, the robustness, the files.

The hand-built system (``LOCK``): two states, two actuators of gain 1, ``y_d = 0`` from
``x = 0``. Actuator 1 locks at ``value`` from ``time``; the fault-aware controller cancels
the lock with actuator 2, which delivers at most 2.5 (``implementation.saturation``).
Below 2.5 the error stays exactly 0 (robustness 1/2, the funnel's centre); above it the
surplus drives ``x1`` out of the funnel: the violation region is known exactly.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
import os
import sys

import numpy as np
import pytest
from click.testing import CliRunner

pytest.importorskip("cma")
pytest.importorskip("rtamt")

import mtnftc
from mtnftc.cli import cli
from mtnftc.studies.falsify import evaluate as falsify_evaluate
from mtnftc.studies.falsify.evaluate import Evaluator
from mtnftc.studies.falsify.output import reproduce, worst_scenario
from mtnftc.studies.falsify.robustness import (
    StlMonitor,
    funnel_robustness,
    merged_series,
)
from mtnftc.studies.falsify.run import run_search
from mtnftc.studies.falsify.spec import (
    SwitchingSearch,
    falsify_plan_from_dict,
    rewrite_numbers,
)

LOCK = """name = "lock"
[plant]
x0 = [0.0, 0.0]
[[plant.modes]]
h = ["1"]
l = ["0", "0"]
hbar = [1, 1]
[[plant.modes]]
h = ["1"]
l = ["0", "0"]
hbar = [1, 1]
[actuators]
rho = [1, 1]
[[actuators.faults]]
actuator = 1
kind = "lock_in_place"
time = 2.0
value = 0.0
[reference]
y_d = "0"
[funnel]
xi_0 = 1.0
xi_inf = 0.1
a = 2.0
s_min = 1.0
s_max = 1.0
[controller]
q_m = 0.8
mu = [2, 2]
c = 1.0
Lambda = 1.0
[controller.mtn]
basis = "pure"
order = 1
inputs = "errors"
[switching]
kind = "periodic"
dwell = 4.0
sequence = [1, 2]
[implementation]
saturation = [10, 2.5]
[simulation]
t_final = 6.0
output_dt = 0.1
"""


@pytest.fixture
def lock(tmp_path):
    path = tmp_path / "lock.toml"
    path.write_text(LOCK, encoding="utf-8")
    return path


def _spec(lock, high: float, **extra) -> dict:
    return {
        "scenario": str(lock),
        "param": [
            {"path": "actuators.faults[0].value", "bounds": [0.0, high]},
            {"path": "actuators.faults[0].time", "bounds": [0.5, 3.0]},
        ],
        "budget": 24,
        "population": 6,
        **extra,
    }


def test_each_optimiser_finds_the_known_violation(lock):
    # the region is a sixth of the values; CMA-ES (seed 0) first lands in it at run 25
    res = run_search(falsify_plan_from_dict(_spec(lock, 3.0, budget=36)))
    assert res.falsified and res.status == "complete"
    for name, info in res.optimisers.items():
        assert info["falsified"], name
        first = next(r for r in res.rows if r["optimiser"] == name and r["robustness"] < 0)
        assert first["simulation"] == info["simulations_to_falsify"]
        assert first["actuators.faults[0].value"] > 2.5  # inside the known region
        assert first["status"] == "funnel_violated"
        # it stops at the end of the generation that falsified
        assert first["simulation"] <= info["simulations"] < first["simulation"] + 6
    kept = [r for r in res.rows if r["robustness"] >= 0]
    assert kept and all(r["actuators.faults[0].value"] <= 2.5 for r in kept)
    assert all(r["robustness"] == 0.5 for r in kept)  # the error stays exactly 0


def test_none_found_where_there_is_none(lock):
    res = run_search(falsify_plan_from_dict(_spec(lock, 2.4, budget=10)))
    assert not res.falsified
    assert {name: info["simulations"] for name, info in res.optimisers.items()} == {
        "cma": 10,
        "de": 10,
        "random": 10,
        "sobol": 10,
    }
    assert {r["robustness"] for r in res.rows} == {0.5}


def test_seeded_reruns_are_identical(lock):
    plan = falsify_plan_from_dict(_spec(lock, 3.0, stop_when_falsified=False, budget=8))
    a, b = run_search(plan), run_search(plan)
    keys = ("optimiser", "robustness", "actuators.faults[0].value", "actuators.faults[0].time")
    assert [[r[k] for k in keys] for r in a.rows] == [[r[k] for k in keys] for r in b.rows]
    c = run_search(falsify_plan_from_dict(_spec(lock, 3.0, budget=8, seed=3)))
    assert [r["actuators.faults[0].value"] for r in c.rows] != [
        r["actuators.faults[0].value"] for r in a.rows
    ]


def test_funnel_robustness_is_the_min_margin_of_the_series():
    spec = {
        "scenario": "paper-example-1",
        "set": ["simulation.t_final=3", "simulation.output_dt=0.05"],
        "param": [{"path": "plant.x0[0]", "bounds": [-0.4, 0.4]}],
        "switching": {"pieces": 3, "min_dwell": 0.3, "max_dwell": 1.5},
    }
    plan = falsify_plan_from_dict(spec)
    ev = Evaluator(plan)
    ev.start("random")
    points = np.array([[0.1, 0.3, 0.7, 0.2], [0.8, 0.6, 0.1, 0.9]])
    robustness = ev.evaluate(points)
    for u, rob in zip(points, robustness, strict=True):
        sc = mtnftc.scenario_from_dict(plan.candidate_dict(u))
        res = mtnftc.simulate(sc)
        assert res.status == "completed"
        f = sc.funnel
        steps = res.step_series()
        on_points = f.margin(res["gamma"], res.t)
        on_steps = f.margin(steps["gamma"], res.step_t)
        expected = min(on_points.min(), on_steps.min())
        assert rob == pytest.approx(expected, rel=1e-12, abs=1e-15)
        assert 0 < rob < 0.5


def test_violation_robustness_is_negative_and_earlier_is_lower():
    assert funnel_robustness("completed", 0.31, 7.0, 7.0) == 0.31
    late = funnel_robustness("funnel_violated", 1e-9, 6.3, 7.0)
    early = funnel_robustness("diverged", math.nan, 1.4, 7.0)
    assert early < late < 0
    assert late == pytest.approx(-(1e-9 + 0.7 / 7.0))
    assert math.isnan(funnel_robustness("invalid", math.nan, math.nan, 7.0))


def test_stl_robustness_by_hand():
    sc = mtnftc.load_scenario("paper-example-1")
    t = np.array([0.0, 1.0, 2.0, 3.0])
    g = np.array([0.1, 0.2, 0.6, 0.1])
    always = StlMonitor("always[0,2](abs(gamma) < 0.5)", sc)
    assert always.robustness_of(t, {"gamma": g}) == pytest.approx(0.5 - 0.6)  # at t = 2
    ever = StlMonitor("eventually(gamma > 0.55)", sc)
    assert ever.robustness_of(t, {"gamma": g}) == pytest.approx(0.6 - 0.55)
    # RTAMT judges the samples inside the window (t = 0, 1), not a value between them:
    # the robustness is that of the output points and integrator steps
    window = StlMonitor("always[0,1.5](abs(gamma) < 0.35)", sc)
    assert window.robustness_of(t, {"gamma": g}) == pytest.approx(0.35 - 0.2)


def test_merged_series_keeps_both_sides_of_a_jump():
    t, out = merged_series(
        np.array([0.0, 1.0, 1.0, 2.0]),
        {"u1": np.array([0.0, 1.0, 5.0, 5.0])},
        np.array([0.5, 1.0]),
        {"u1": np.array([0.5, 1.0])},
    )
    assert np.all(np.diff(t) > 0)
    assert out["u1"].tolist() == [0.0, 0.5, 1.0, 5.0, 5.0]
    assert t[3] == pytest.approx(1.0, abs=1e-8)


def test_stl_spec_falsified_and_reproduced(lock):
    # the lock is cancelled by actuator 2: u2 = -value, so |u2| < 2 fails above 2
    spec = _spec(lock, 2.4, budget=6, optimisers=["random"])  # the funnel is kept
    spec["specification"] = "always(abs(u2) < 2)"
    res = mtnftc.falsify(spec)  # nothing written
    assert res.falsified
    assert res.worst_values["actuators.faults[0].value"] > 2.0
    assert res.worst_robustness == pytest.approx(
        2.0 - res.worst_values["actuators.faults[0].value"], abs=1e-6
    )
    _, again = reproduce(res, worst_scenario(res))
    assert again == res.worst_robustness


def test_worst_case_file_reproduces_its_robustness(lock, tmp_path):
    out = tmp_path / "out"
    spec = _spec(lock, 3.0, budget=6, optimisers=["sobol", "cma"])
    spec["switching"] = {"pieces": 3, "min_dwell": 0.5, "max_dwell": 3.0}
    res = mtnftc.falsify(spec, out)
    for name in ("worst.toml", "robustness.csv", "robustness.png", "summary.json", "spec.toml"):
        assert (out / name).is_file(), name
    assert (out / "worst" / "report.html").is_file()
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["worst"]["robustness"] == res.worst_robustness
    sc = mtnftc.load_scenario(out / "worst.toml")
    assert sc.switching.times == tuple(res.worst_values["switching"]["times"])
    run = mtnftc.simulate(sc)
    again = funnel_robustness(
        run.status, run.metrics["min_funnel_margin"], run.stop_time, sc.simulation.t_final
    )
    assert again == res.worst_robustness == res.reproduced_robustness
    lines = (out / "robustness.csv").read_text(encoding="utf-8").splitlines()
    assert len(lines) == 1 + len(res.rows) and lines[0].startswith("optimiser,simulation")


def test_worst_toml_is_the_user_s_file_and_mtnftc_run_reproduces_it(tmp_path):
    """worst.toml: the base file with only the searched and set keys changed."""
    user = LOCK.replace("[switching]", "# the user's own comment\n[switching]")
    user = user.replace('y_d = "0"', 'y_d = "0*sin(t)"  # kept as written')
    base = tmp_path / "mine.toml"
    base.write_text(user, encoding="utf-8")
    spec = _spec(base, 3.0, budget=6, optimisers=["sobol"])
    spec["set"] = ["controller.c=1.5"]
    spec["switching"] = {"pieces": 3, "min_dwell": 0.5, "max_dwell": 3.0}
    out = tmp_path / "out"
    res = mtnftc.falsify(spec, out)
    text = (out / "worst.toml").read_text(encoding="utf-8")
    assert "# the user's own comment\n[switching]" in text
    assert 'y_d = "0*sin(t)"  # kept as written' in text
    assert 'kind = "schedule"' in text and "dwell" not in text  # the searched schedule
    assert "c = 1.5" in text and 'name = "lock-worst"' in text
    assert "xi_0 = 1.0\nxi_inf = 0.1" in text  # untouched lines as the user wrote them
    resolved = (out / "worst-resolved.toml").read_text(encoding="utf-8")
    assert "# the user's own comment" not in resolved and "[implementation]" in resolved
    same = mtnftc.load_scenario(out / "worst-resolved.toml")
    assert mtnftc.scenario_to_toml(mtnftc.load_scenario(out / "worst.toml")) == (
        mtnftc.scenario_to_toml(same)
    )
    run = CliRunner().invoke(cli, ["run", str(out / "worst.toml"), "--out", str(tmp_path / "r")])
    assert run.exit_code in (0, 3), run.output  # 3: a partial run, as a falsified one is
    metrics = json.loads((tmp_path / "r" / "metrics.json").read_text(encoding="utf-8"))
    again = funnel_robustness(
        metrics["status"], metrics["min_funnel_margin"], metrics["t_end"], same.simulation.t_final
    )
    assert again == res.worst_robustness == res.reproduced_robustness


def test_ctrl_c_keeps_the_best_found_so_far(lock, monkeypatch):
    real, calls = falsify_evaluate.Evaluator._run_group, []

    def interrupted_at_the_third(self, base, points, columns):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(self, base, points, columns)

    monkeypatch.setattr(falsify_evaluate.Evaluator, "_run_group", interrupted_at_the_third)
    res = mtnftc.falsify(_spec(lock, 2.4, optimisers=["random", "sobol"]))
    assert res.status == "interrupted"
    assert len(res.rows) == 12 and list(res.optimisers) == ["random"]
    assert res.worst_robustness == 0.5 and res.worst_point is not None


def test_switching_schedule_respects_the_dwell_bounds():
    sw = SwitchingSearch(pieces=5, min_dwell=0.4, max_dwell=2.0, modes=(1, 2, 3))
    assert sw.size == 1 + 4 + 4
    u = np.array([0.99, 0.0, 1.0, 0.5, 0.25, 0.0, 0.99, 0.6, 0.1])
    table = sw.table(u, t_final=3.0)
    assert table["times"] == pytest.approx([0.0, 0.4, 2.4])  # the next would pass t_final
    assert table["modes"] == [3, 1, 3]  # 3 -> the first other (1) -> the second other (3)


def test_numbers_inside_expressions():
    assert rewrite_numbers("0.5*(sin(0.5*t) + sin(0.25*t))", {2: 0.3}) == (
        "0.5*(sin(0.5*t) + sin((0.3)*t))"
    )
    spec = {
        "scenario": "paper-example-1",
        "param": [
            {"path": "reference.y_d[1]", "bounds": [0.4, 0.6]},
            {"path": "plant.external_fault.scale", "bounds": [0.5, 2.0]},
        ],
    }
    plan = falsify_plan_from_dict(spec)
    items = dict(plan.expression_items(np.array([0.5, 0.0])))
    assert items["reference.y_d"] == "0.5*(sin((0.5)*t) + sin(0.25*t))"
    assert items["plant.external_fault.E"] == "0.5*(x1*x2*x3)"


def test_a_number_of_y_d_runs_one_batch_per_structure(lock):
    spec = {
        "scenario": str(lock),
        "param": [{"path": "reference.y_d[0]", "bounds": [-0.05, 0.05]}],
        "optimisers": ["random"],
        "budget": 3,
    }
    res = run_search(falsify_plan_from_dict(spec))
    assert res.batch_calls == 3 and len(res.rows) == 3  # three structures, three calls
    assert all(0.25 < r["robustness"] < 0.5 for r in res.rows)  # the error starts off 0
    sc = worst_scenario(res)
    assert sc.reference.evaluate(0.0) == pytest.approx(res.worst_values["reference.y_d[0]"])


def test_a_missing_package_is_one_line(lock, monkeypatch):
    monkeypatch.setitem(sys.modules, "rtamt", None)  # import rtamt raises ImportError
    spec = _spec(lock, 2.4, specification="always(abs(u2) < 9)")
    with pytest.raises(mtnftc.ScenarioError, match=r"specification: .*needs rtamt: pip install"):
        falsify_plan_from_dict(spec)
    monkeypatch.setitem(sys.modules, "cma", None)
    with pytest.raises(mtnftc.ScenarioError, match=r"optimisers: .*cma package: pip install"):
        run_search(falsify_plan_from_dict(_spec(lock, 2.4, optimisers=["cma"])))


BAD = [
    (
        '[[param]]\npath = "actuators.faults[5].time"\nbounds = [0, 1]\n',
        "param[0].path",
        "2 faults",
    ),
    ('[[param]]\npath = "funnel.xi_zero"\nbounds = [0, 1]\n', "param[0].path", "no such key"),
    ('[[param]]\npath = "funnel.a"\nbounds = [2, 2]\n', "param[0].bounds", "empty bounds"),
    ('[[param]]\npath = "funnel.a"\nbounds = [3, 1]\n', "param[0].bounds", "empty bounds"),
    (
        'specification = "always(abs(q9) < 1)"\n[[param]]\npath = "funnel.a"\nbounds = [1, 2]\n',
        "specification",
        "unknown signal 'q9'",
    ),
    (
        'specification = "always(abs(gamma) <"\n[[param]]\npath = "funnel.a"\nbounds = [1, 2]\n',
        "specification",
        "not a valid STL formula",
    ),
    (
        "[switching]\npieces = 3\nmin_dwell = 2.0\nmax_dwell = 1.0\n",
        "switching.max_dwell",
        "empty",
    ),
    ("budget = 5\n", "param", "nothing to search"),
    (
        '[[param]]\npath = "simulation.t_final"\nbounds = [5, 9]\n',
        "param[0].path",
        "not the adversary's",
    ),
    ('[[param]]\npath = "controller.mtn.order"\nbounds = [1, 3]\n', "param[0].path", "structure"),
    (
        'optimisers = ["nelder"]\n[[param]]\npath = "funnel.a"\nbounds = [1, 2]\n',
        "optimisers",
        "unknown optimiser",
    ),
]


@pytest.mark.parametrize(("body", "key", "reason"), BAD, ids=[b[2] for b in BAD])
def test_bad_specs_one_line_exit_2_nothing_written(tmp_path, body, key, reason):
    spec = tmp_path / "bad.toml"
    spec.write_text(f'scenario = "paper-example-1"\n{body}', encoding="utf-8")
    out = tmp_path / "out"
    res = CliRunner().invoke(cli, ["falsify", str(spec), "--out", str(out)])
    assert res.exit_code == 2, res.output
    lines = res.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("mtnftc: error: "), res.stderr
    assert f"bad.toml: {key}" in lines[0] and reason in lines[0], lines[0]
    assert not out.exists()


def test_cli_exit_status_and_line(lock, tmp_path):
    spec = tmp_path / "f.toml"
    spec.write_text(
        f'scenario = {json.dumps(str(lock))}\nbudget = 6\noptimisers = ["random"]\n'
        '[[param]]\npath = "actuators.faults[0].value"\nbounds = [2.6, 3.0]\n',
        encoding="utf-8",
    )
    res = CliRunner().invoke(cli, ["falsify", str(spec), "--out", str(tmp_path / "o")])
    assert res.exit_code == 1, res.output
    assert "FALSIFIED (first run below 0: random at 1)" in res.stdout
    res = CliRunner().invoke(cli, ["falsify", str(spec), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "not empty" in res.stderr


def test_cma_restarts_start_as_a_new_strategy_would():
    # the evaluated options reused for a restart give the strategy cma would make anew,
    # with the restart's own seed (a copy of cma's random function would drop the seed)
    import cma

    from mtnftc.studies.falsify import search

    def asks(options):
        es = cma.CMAEvolutionStrategy([0.3, 0.7, 0.4], 0.3, options)
        return np.array([es.ask() for _ in range(2)])

    for seed in (11, 12):
        fresh = asks({"seed": seed, "verbose": -9, "popsize": 7})
        assert np.array_equal(asks(search._cma_options(3, 7, seed)), fresh)
    assert not np.array_equal(
        asks(search._cma_options(3, 7, 11)), asks(search._cma_options(3, 7, 12))
    )
    assert search._cma_options(3, 7, 1)["CMA_diagonal"] == 0
    assert search._cma_options(search.CMA_FULL_MAX + 1, 7, 1)["CMA_diagonal"] is True


@pytest.mark.parametrize("d", [2, 11])  # cma.purecma.CMAES, cma.CMAEvolutionStrategy
def test_cma_keeps_its_strategy_over_a_short_plateau(monkeypatch, d):
    # a flat fitness (every candidate 0.5) stopped pycma's strategy after one generation
    # (tolfun), so CMA-ES restarted at every generation; it now restarts after
    # CMA_FLAT_GENERATIONS flat generations in a row
    import cma
    from cma import purecma

    from mtnftc.studies.falsify import search

    assert (d <= search.CMA_PURE_MAX) == (d == 2)
    made = []
    lam = search._cma_population(d, 8)
    for size in (lam, 2 * lam):  # the options' own strategies are made before counting
        search._cma_options(d, size, 1)
    for cls in (cma.CMAEvolutionStrategy, purecma.CMAES):
        original = cls.__init__

        def counted(self, *args, _original=original, **kwargs):
            made.append(type(self).__name__)
            _original(self, *args, **kwargs)

        monkeypatch.setattr(cls, "__init__", counted)
    budget = [lam * (search.CMA_FLAT_GENERATIONS + 1)]

    def flat(points):
        budget[0] -= len(points)
        return np.full(len(points), 0.5)

    search.run_optimiser("cma", flat, d, 8, 7, lambda: budget[0])
    assert budget[0] == 0
    assert made == ["CMAES" if d == 2 else "CMAEvolutionStrategy"]
    # the generation after CMA_FLAT_GENERATIONS flat ones starts a new strategy
    made.clear()
    budget[0] = lam * (search.CMA_FLAT_GENERATIONS + 2)
    search.run_optimiser("cma", flat, d, 8, 7, lambda: budget[0])
    assert len(made) == 2


def test_small_cma_searches_are_seeded_and_restart_with_their_own_seed():
    from mtnftc.studies.falsify import search

    def asked(seed):
        es = search._cma_strategy([0.3, 0.7, 0.4], 7, seed)
        return np.array([es.ask() for _ in range(2)])

    assert type(search._cma_strategy([0.5, 0.5], 6, 1)).__name__ == "CMAES"
    assert np.array_equal(asked(11), asked(11))
    assert not np.array_equal(asked(11), asked(12))
    assert asked(11).shape == (2, 7, 3)


def test_prepare_evaluates_cma_s_options_before_the_clock():
    from mtnftc.studies.falsify import search

    d = search.CMA_PURE_MAX + 1
    lam = search._cma_population(d, 9)
    search._CMA_OPTIONS.pop((d, lam), None)
    search.prepare(("cma",), d, 9)
    assert (d, lam) in search._CMA_OPTIONS
    search._CMA_OPTIONS.pop((2, 9), None)
    search.prepare(("cma",), 2, 9)  # a small search makes no pycma strategy
    assert (2, 9) not in search._CMA_OPTIONS


def test_no_progress_line_is_made_when_nothing_shows_it(caplog):
    from mtnftc.studies.falsify.run import _Progress

    caplog.set_level(logging.WARNING, logger="mtnftc.falsify")

    class Unread:
        def best_so_far(self):
            raise AssertionError("a progress line was made that nobody reads")

    _Progress(False)(Unread())  # not live, mtnftc.falsify's INFO records off


def test_a_search_runs_from_the_spec_s_built_scenario(lock, monkeypatch):
    plan = falsify_plan_from_dict(_spec(lock, 3.0, budget=4, optimisers=["random"]))

    def built_again(*_):
        raise AssertionError("the scenario was built again")

    monkeypatch.setattr(falsify_evaluate, "scenario_from_dict", built_again)
    res = run_search(plan)
    assert res.optimisers["random"]["simulations"] == 4


def test_the_batch_engine_s_threads_sleep_between_calls():
    from mtnftc.simulation.engines._kernels import driver

    driver()
    assert os.environ.get("OMP_WAIT_POLICY")  # PASSIVE unless the user set it


def test_a_schedule_is_a_dict_in_the_rows_and_json_in_the_csv(lock):
    from mtnftc.studies.falsify.output import robustness_csv

    spec = _spec(lock, 3.0, budget=3, optimisers=["random"])
    spec["switching"] = {"pieces": 4, "min_dwell": 0.5, "max_dwell": 1.5}
    res = run_search(falsify_plan_from_dict(spec))
    cells = [r["switching"] for r in csv.DictReader(io.StringIO(robustness_csv(res)))]
    assert [json.loads(c) for c in cells] == [r["switching"] for r in res.rows]
    assert all(len(r["switching"]["times"]) == len(r["switching"]["modes"]) for r in res.rows)
