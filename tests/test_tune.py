"""Tuning: spec rejections, a known optimum, reproducibility, best.toml, history, the CLI.

The optimum is known independently: on Example 1 over 5 s, the control energy and the
smallest funnel margin both grow with ``mu_1`` on [1.2, 30] (a measured property of the
scenario, checked below on a grid), so the least energy with ``min_funnel_margin >=
0.35`` is where the margin equals 0.35, found by bisection with ``mtnftc.simulate``.
"""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from click.testing import CliRunner

import mtnftc
from mtnftc.cli import cli
from mtnftc.errors import ScenarioError
from mtnftc.studies.tune import evaluate as _tune_eval
from mtnftc.studies.tune.spec import tune_plan_from_dict

EX1 = "paper-example-1"
SHORT = ["simulation.t_final=5"]
MARGIN = 0.35
LOW, HIGH = 1.2, 30.0


def _spec(**changes) -> dict:
    spec = {
        "scenario": EX1,
        "set": SHORT,
        "objective": "control_energy",
        "constraints": ["funnel_kept", f"min_funnel_margin >= {MARGIN}"],
        "seed": 7,
        "popsize": 8,
        "maxiter": 25,
        "tol": 0.0,
        "axis": [{"path": "controller.mu[0]", "bounds": [LOW, HIGH], "scale": "log"}],
    }
    spec.update(changes)
    return spec


# -- the spec: every rejection names the key and the reason (no simulation) ----------------

AXIS = {"path": "controller.mu[0]", "bounds": [1.0, 10.0]}
REJECTIONS = [
    ({"budget": 3}, "", "unknown key 'budget'"),
    ({"axis": []}, "axis", "at least one [[axis]]"),
    ({"axis": [{"path": "controller.mu[0]", "values": [1.0, 2.0]}]}, "values", "not bounds"),
    ({"axis": [{"path": "controller.mu[0]", "bounds": [5.0, 2.0]}]}, "bounds", "low < high"),
    ({"axis": [{"path": "controller.mu[0]", "bounds": [1.0]}]}, "bounds", "expected [low, high]"),
    (
        {"axis": [{"path": "controller.mu[0]", "bounds": [0.0, 2.0], "scale": "log"}]},
        "bounds",
        "log scale needs low > 0",
    ),
    (
        {"axis": [{"path": "controller.mu[0]", "range": {"start": 1, "stop": 2, "num": 5}}]},
        "range.num",
        "no meaning in a tune",
    ),
    ({"axis": [{**AXIS, "scale": "cubic"}]}, "scale", "lin or log"),
    ({"axis": [{"path": "controller.mu[0]", "integers": [3, 1]}]}, "integers", "low < high"),
    ({"axis": [AXIS, AXIS]}, "axis[1].path", "tuned twice"),
    (
        {"axis": [{"path": "switching.seed", "integers": [0, 9]}]},
        "switching.seed",
        "this scenario switches periodically",
    ),
    (
        {"axis": [{"path": "actuators.faults[2].time", "bounds": [1.0, 9.0]}]},
        "actuators.faults[2]",
        "the scenario has 2 faults",
    ),
    (
        {"axis": [{"path": "controller.mtn.order", "integers": [1, 3]}]},
        "controller.mtn.order",
        "compiled structure",
    ),
    (
        {"axis": [{"path": "controller.fault_aware", "bounds": [0.0, 1.0]}]},
        "controller.fault_aware",
        "holds a bool, not a number",
    ),
    ({"axis": [{"path": "controller.mu[0", "bounds": [1.0, 2.0]}]}, "mu[0", "valid key path"),
    ({"objective": "energy"}, "objective", "unknown metric 'energy'"),
    ({"objective": "funnel_kept"}, "objective", "use it as a constraint"),
    ({"objective": "max_abs_input_3"}, "objective", "unknown metric"),
    ({"direction": "down"}, "direction", "minimize or maximize"),
    ({"constraints": ["min_funnel_margin >> 0.2"]}, "constraints[0]", "got '>>'"),
    ({"constraints": ["min_funnel_margin 0.2"]}, "constraints[0]", "expected 'METRIC'"),
    ({"constraints": ["min_funnel_margin == 0.2"]}, "constraints[0]", "must be <= or >="),
    ({"constraints": ["min_funnel_margin >= 0.2x"]}, "constraints[0]", "not a finite number"),
    ({"constraints": ["funnel_kept", "rms >= 1"]}, "constraints[1]", "unknown metric 'rms'"),
    ({"constraints": ["control_energy"]}, "constraints[0]", "is a number; compare it"),
    ({"constraints": ["__import__('os').system('true')"]}, "constraints[0]", "expected"),
    ({"constraints": "funnel_kept"}, "constraints", "array of strings"),
    ({"constraints": [3]}, "constraints[0]", "expected a string"),
    ({"popsize": 2}, "popsize", "at least 5"),
    ({"maxiter": -1}, "maxiter", "integer in 0..100000"),
    (
        {"include_base": True, "axis": [{"path": "controller.mu[0]", "bounds": [20.0, 30.0]}]},
        "axis[0]",
        "base value 15.0 of controller.mu[0] is outside [20, 30]",
    ),
]


@pytest.mark.parametrize(("change", "key", "words"), REJECTIONS, ids=[r[2] for r in REJECTIONS])
def test_spec_rejections_name_the_key_and_the_reason(change, key, words):
    with pytest.raises(ScenarioError) as info:
        tune_plan_from_dict(_spec(**change), "spec.toml")
    text = str(info.value)
    assert text.startswith("spec.toml: ") and "\n" not in text
    assert key in text and words in text, text


def test_spec_accepts_the_documented_forms():
    plan = tune_plan_from_dict(
        _spec(
            set=["simulation.t_final=20"],  # fault 2 (at 15 s) inside the horizon
            direction="maximize",
            objective="max_abs_input_2",
            constraints=["max_abs_input <= 30", "max_abs_tracking_error_after_fault_2 <= 1e-1"],
            axis=[
                {"path": "controller.mu[0]", "range": {"start": 2.0, "stop": 9.0}},
                {"path": "controller.mu[1]", "loguniform": [0.5, 40.0]},
                {"path": "funnel.a", "uniform": [0.5, 2.0]},
                {"path": "plant.external_fault.time", "integers": [20, 30]},
            ],
        )
    )
    assert [(a.low, a.high, a.log, a.integer) for a in plan.axes] == [
        (2.0, 9.0, False, False),
        (0.5, 40.0, True, False),
        (0.5, 2.0, False, False),
        (20.0, 30.0, False, True),
    ]
    assert [(c.metric, c.op, c.bound) for c in plan.constraints] == [
        ("max_abs_input", "<=", 30.0),
        ("max_abs_tracking_error_after_fault_2", "<=", 0.1),
    ]
    assert plan.population == 8 * 4
    slack = plan.constraints[0].slack([12.5, 31.0, np.nan])
    assert slack.tolist() == [17.5, -1.0, -np.inf]


def test_cli_bad_spec_exit_2_one_line_nothing_written(tmp_path):
    spec = tmp_path / "bad.toml"
    spec.write_text(
        'scenario = "paper-example-1"\nobjective = "control_energy"\n'
        'constraints = ["min_funnel_margin >= 0.2;"]\n'
        '[[axis]]\npath = "controller.mu[0]"\nbounds = [1.0, 5.0]\n',
        encoding="utf-8",
    )
    out = tmp_path / "out"
    res = CliRunner().invoke(cli, ["tune", str(spec), "--out", str(out)])
    assert res.exit_code == 2, res.output
    lines = res.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("mtnftc: error: "), res.stderr
    assert "bad.toml: constraints[0]" in lines[0] and "not a finite number" in lines[0]
    assert not out.exists()


# -- a tune whose optimum is known -----------------------------------------------------------


def _margin(mu1: float) -> float:
    sc = mtnftc.load_scenario(EX1, [*SHORT, f"controller.mu[0]={mu1!r}"])
    return mtnftc.simulate(sc).metrics["min_funnel_margin"]


@pytest.fixture(scope="module")
def boundary() -> float:
    """Where the margin reaches MARGIN, by bisection with simulate(): (below, at or above)."""
    lo, hi = LOW, HIGH
    assert _margin(lo) < MARGIN < _margin(hi)
    while hi - lo > 1e-7:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _margin(mid) < MARGIN else (lo, mid)
    return lo, hi


@pytest.fixture(scope="module")
def tuned(tmp_path_factory, request):
    calls: list[int] = []
    real = _tune_eval.simulate_many

    def counting(*args, **kwargs):
        result = real(*args, **kwargs)
        calls.append(len(result))
        return result

    patch = pytest.MonkeyPatch()
    patch.setattr(_tune_eval, "simulate_many", counting)
    try:
        out = tmp_path_factory.mktemp("tune") / "out"
        result = mtnftc.tune(_spec(), out, progress=False)
    finally:
        patch.undo()
    return result, out, calls


def test_monotone_on_the_bounds():
    sc = mtnftc.load_scenario(EX1, SHORT)
    grid = np.geomspace(LOW, HIGH, 12)
    batch = mtnftc.simulate_many(sc, {"controller.mu[0]": grid})
    assert np.all(np.diff(batch["control_energy"]) > 0)
    assert np.all(np.diff(batch["min_funnel_margin"]) > 0)


def test_finds_the_constraint_boundary(tuned, boundary):
    result, _, _ = tuned
    assert result.status == "complete" and result.feasible
    mu1 = result.best_values["controller.mu[0]"]
    below, above = boundary
    assert below < mu1 <= above * 1.01, (mu1, boundary)
    assert MARGIN <= result.best_metrics["min_funnel_margin"] < MARGIN + 0.002


def test_one_batch_call_per_generation(tuned):
    result, _, calls = tuned
    # SciPy's shape check of the constraint (one variant), then one call per generation
    assert calls[0] == 1
    assert len(calls) == result.batch_calls == 1 + result.generations + 1 == 27
    assert sum(calls) == result.evaluations
    assert calls[1] == 7  # the first population but its candidate 0, run for the shape check
    assert all(1 <= n <= 8 for n in calls[2:])  # a population, less candidates already run


def test_best_toml_reruns_to_the_reported_objective(tuned):
    result, out, _ = tuned
    sc = mtnftc.load_scenario(out / "best.toml")
    assert sc.name == "paper-example-1-tuned"
    assert sc.controller.mu[0] == result.best_values["controller.mu[0]"]
    assert sc.controller.mu[1:] == (8.0, 5.0) and sc.simulation.t_final == 5.0
    metrics = mtnftc.simulate(sc).metrics
    assert metrics["control_energy"] == result.best_objective
    assert metrics["min_funnel_margin"] == result.best_metrics["min_funnel_margin"]
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["best"]["objective"] == result.best_objective
    assert summary["plan"]["constraints"] == ["funnel_kept", "min_funnel_margin >= 0.35"]


def test_history_columns_and_rows(tuned):
    result, out, _ = tuned
    with open(out / "history.csv", newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == [
        "generation",
        "candidate",
        "controller.mu[0]",
        "objective",
        "feasible",
        "status",
        "control_energy",
        "funnel_kept",
        "min_funnel_margin",
    ]
    assert len(rows) == 8 * (result.generations + 1)
    assert [int(r["generation"]) for r in rows[::8]] == list(range(result.generations + 1))
    for r in rows:
        margin, kept = float(r["min_funnel_margin"]), r["funnel_kept"] == "true"
        feasible = r["status"] == "completed" and kept and margin >= MARGIN
        assert (r["feasible"] == "true") == feasible
        assert LOW <= float(r["controller.mu[0]"]) <= HIGH
    best = min(float(r["objective"]) for r in rows if r["feasible"] == "true")
    assert best == result.best_objective
    assert (out / "convergence.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_same_seed_same_history_other_seed_another(tuned, tmp_path):
    _, out, _ = tuned
    again = mtnftc.tune(_spec(), tmp_path / "again", progress=False)
    assert (tmp_path / "again" / "history.csv").read_bytes() == (out / "history.csv").read_bytes()
    mtnftc.tune(_spec(seed=8, maxiter=2), tmp_path / "other", progress=False)
    first = (out / "history.csv").read_text().splitlines()[1:9]
    assert (tmp_path / "other" / "history.csv").read_text().splitlines()[1:9] != first
    assert again.best_values == tuned[0].best_values


def test_integer_axis_reaches_its_bound_and_maximises(tmp_path):
    spec = _spec(
        objective="min_funnel_margin",
        direction="maximize",
        constraints=[],
        maxiter=6,
        axis=[{"path": "controller.mu[0]", "integers": [2, 9]}],
    )
    result = mtnftc.tune(spec, tmp_path / "out", progress=False)
    assert result.best_values == {"controller.mu[0]": 9}  # the margin grows with mu_1
    text = (tmp_path / "out" / "best.toml").read_text(encoding="utf-8")
    assert "mu = [9, 8, 5]" in text  # the base file's own line, the tuned entry changed
    resolved = (tmp_path / "out" / "best-resolved.toml").read_text(encoding="utf-8")
    assert "mu = [9.0, 8.0, 5.0]" in resolved


def test_cli_json_and_an_infeasible_tune_exit_1(tmp_path):
    spec = tmp_path / "tune.toml"
    spec.write_text(
        'scenario = "paper-example-1"\nset = ["simulation.t_final=5"]\n'
        'objective = "control_energy"\nconstraints = ["min_funnel_margin >= 0.9"]\n'
        "popsize = 5\nmaxiter = 1\n"
        '[[axis]]\npath = "controller.mu[0]"\nbounds = [1.2, 30.0]\n',
        encoding="utf-8",
    )
    res = CliRunner().invoke(cli, ["tune", str(spec), "--out", str(tmp_path / "o"), "--json"])
    assert res.exit_code == 1, res.output
    summary = json.loads(res.stdout)
    assert summary["feasible"] is False and summary["generations"] == 1
    assert "INFEASIBLE" in (tmp_path / "o" / "best.toml").read_text(encoding="utf-8")
    res = CliRunner().invoke(cli, ["tune", str(spec), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "not empty" in res.stderr
    res = CliRunner().invoke(
        cli, ["tune", str(spec), "--out", str(tmp_path / "p"), "--popsize", "4"]
    )
    assert res.exit_code == 2 and "tune.toml: popsize: popsize x axes = 4" in res.stderr
    assert not (tmp_path / "p").exists()


def test_ctrl_c_keeps_the_generations_run(tmp_path, monkeypatch):
    real, calls = _tune_eval.simulate_many, []

    def interrupted_at_the_fourth(*args, **kwargs):
        calls.append(1)
        if len(calls) == 4:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(_tune_eval, "simulate_many", interrupted_at_the_fourth)
    result = mtnftc.tune(_spec(), tmp_path / "out", progress=False)
    assert result.status == "interrupted" and result.generations == 1  # generations 0 and 1
    summary = json.loads((tmp_path / "out" / "summary.json").read_text(encoding="utf-8"))
    assert summary["status"] == "interrupted"
    rows = (tmp_path / "out" / "history.csv").read_text(encoding="utf-8").splitlines()
    assert len(rows) == 1 + 2 * 8
    best = mtnftc.simulate(mtnftc.load_scenario(tmp_path / "out" / "best.toml")).metrics
    assert best["control_energy"] == result.best_objective


def test_a_run_that_does_not_complete_is_infeasible_without_constraints():
    plan = tune_plan_from_dict(
        _spec(constraints=[], axis=[{"path": "funnel.xi_inf", "bounds": [-1.0, 0.5]}])
    )
    ev = _tune_eval.Evaluator(plan, mtnftc.load_scenario(EX1, SHORT))
    slack = ev.constraints(np.array([[-0.5, 0.2]]))  # SciPy's (N, S): 1 axis, 2 candidates
    assert slack.shape == (1, 2) and slack.tolist() == [[-1.0, 0.0]]
    assert [e["status"] for e in ev.store.values()] == ["invalid", "completed"]
    assert ev.objective(np.array([[0.2]]))[0] == ev.store[np.array([0.2]).tobytes()]["objective"]
    assert ev.calls == 1  # the objective came from the store


def test_include_base_runs_the_base_values_exactly(tmp_path):
    spec = _spec(include_base=True, maxiter=0, popsize=5)
    spec["axis"] = [{"path": "controller.mu[0]", "bounds": [1.2, 30.0], "scale": "log"}]
    result = mtnftc.tune(spec, tmp_path / "out", progress=False)
    assert result.generations == 0 and result.evaluations == 5
    base = mtnftc.simulate(mtnftc.load_scenario(EX1, SHORT)).metrics
    assert result.base["objective"] == base["control_energy"]
    first = (tmp_path / "out" / "history.csv").read_text(encoding="utf-8").splitlines()[1]
    assert first.startswith(f"0,0,15.0,{base['control_energy']!r},")
