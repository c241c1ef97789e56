"""What a researcher's first day with ``compare`` and ``tune`` tripped on, each fixed.

| case | before | now | test |
|---|---|---|---|
| `tune`'s `best.toml` from a user's file | the resolved scenario: `"1.5/1.25"` written as `1.2`, comments gone | the user's file with only the tuned and `set` keys changed; the resolved one is `best-resolved.toml`; `mtnftc run best.toml` gives the best candidate's metrics exactly | `test_best_toml_is_the_users_file_with_the_tuned_keys_changed` |
| the same from a built-in name | the resolved scenario, no comments | the built-in's file, its comments kept | `test_best_toml_of_a_built_in_keeps_its_comments` |
"""  # noqa: E501

from __future__ import annotations

import csv
import json
import logging
import math
import re

import numpy as np
import pytest
from click.testing import CliRunner

import mtnftc
from mtnftc.cli import cli
from mtnftc.studies import progress as progress_module
from mtnftc.studies.compare import compare, figures, write_comparison
from mtnftc.studies.report import report_html
from mtnftc.studies.tune.evaluate import Evaluator
from mtnftc.studies.tune.output import convergence_figure
from mtnftc.studies.tune.spec import tune_plan_from_dict
from mtnftc.studies.tune.study import _Progress

EX1 = "paper-example-1"
BUILTIN = mtnftc.scenario.reading.builtin_scenarios()[EX1].read_text(encoding="utf-8")


def _run_metrics(path, tmp_path, name: str) -> dict:
    """Return the metrics ``mtnftc run PATH`` writes."""
    out = tmp_path / name
    res = CliRunner().invoke(cli, ["run", str(path), "--out", str(out), "--figures", "none"])
    assert res.exit_code == 0, res.output
    return json.loads((out / "metrics.json").read_text(encoding="utf-8"))


# -- tune: best.toml keeps the user's file ----------------------------------------------------

USER_LINE = 'h = ["0.1*cos(x1) + 0.8", "1.5/1.25"]   # h_2 as the user wrote it'


@pytest.fixture(scope="module")
def user_tune(tmp_path_factory):
    folder = tmp_path_factory.mktemp("user")
    text = BUILTIN.replace('h = ["0.1*cos(x1) + 0.8", "1"]', USER_LINE)
    assert USER_LINE in text
    (folder / "mine.toml").write_text(text, encoding="utf-8")
    spec = folder / "tune.toml"
    spec.write_text(
        'scenario = "mine.toml"\n'
        'set = ["simulation.t_final=2", "controller.c=[1, 1.5, 1]"]\n'
        'objective = "control_energy"\nconstraints = ["funnel_kept"]\n'
        "popsize = 5\nmaxiter = 1\nseed = 3\n"
        '[[axis]]\npath = "controller.mu[0]"\nbounds = [1.2, 30.0]\n'
        '[[axis]]\npath = "implementation.sample_time"\nbounds = [0.001, 0.002]\n',
        encoding="utf-8",
    )
    result = mtnftc.tune(spec, folder / "out", progress=False)
    return result, folder


def test_best_toml_is_the_users_file_with_the_tuned_keys_changed(user_tune, tmp_path):
    result, folder = user_tune
    assert result.feasible
    text = (folder / "out" / "best.toml").read_text(encoding="utf-8")
    assert USER_LINE in text  # the expression and its comment, as written
    assert "# Example 1 of the paper (eq. 56)" in text and "[[plant.modes]]   # mode 1" in text
    mu1 = result.best_values["controller.mu[0]"]
    assert f"mu = [{mu1!r}, 8, 5]" in text  # only the tuned entry changes
    assert "c = [1, 1.5, 1]" in text and "t_final = 2" in text  # the spec's set keys
    assert "sample_time = " in text and "[implementation]" in text  # a table the file lacked
    resolved = (folder / "out" / "best-resolved.toml").read_text(encoding="utf-8")
    assert '"1.2"' in resolved and "1.5/1.25" not in resolved
    assert mtnftc.load_scenario(folder / "out" / "best.toml") == mtnftc.load_scenario(
        folder / "out" / "best-resolved.toml"
    )
    metrics = _run_metrics(folder / "out" / "best.toml", tmp_path, "run")
    assert metrics["control_energy"] == result.best_objective


def test_best_toml_of_a_built_in_keeps_its_comments(tmp_path):
    spec = {
        "scenario": EX1,
        "set": ["simulation.t_final=2"],
        "objective": "control_energy",
        "popsize": 5,
        "maxiter": 0,
        "axis": [{"path": "funnel.xi_inf", "bounds": [0.15, 0.3]}],
    }
    result = mtnftc.tune(spec, tmp_path / "out", progress=False)
    text = (tmp_path / "out" / "best.toml").read_text(encoding="utf-8")
    assert '# "v1 = 0.5 u1" (erratum 4' in text and "mu = [15, 8, 5]" in text
    assert f"xi_inf = {result.best_values['funnel.xi_inf']!r}" in text
    assert 'name = "paper-example-1-tuned"' in text
    metrics = _run_metrics(tmp_path / "out" / "best.toml", tmp_path, "run")
    assert metrics["control_energy"] == result.best_objective


# -- compare: fixed columns, rounded for reading, every actuator, styles and faults --------

SIGNIFICANT = re.compile(r"\d+\.\d+(?:e[+-]\d+)?")


@pytest.fixture(scope="module")
def stopped_early():
    """Two controllers that complete and one that leaves the funnel at about 5.5 s."""
    sc = mtnftc.load_scenario(EX1, ["simulation.t_final=20"])
    variants = {"tight": ["funnel.xi_inf=0.02"]}
    return compare(sc, ["mtn-ftc", "no-lock"], variants=variants, timing=False)


def test_compare_columns_are_the_scenarios_windows(stopped_early):
    rows = {r["controller"]: r for r in stopped_early.rows}
    tight = stopped_early.results["tight"]
    assert tight.status == "funnel_violated" and 4.61 < tight.t_end < 15.0
    settle = np.log(100.0)  # the funnel's settle time, ln(100) / a with a = 1
    rms = [f"rms error [{settle:.4g}, 15) s", "rms error [15, 20) s"]
    for row in rows.values():
        assert [c for c in row if c.startswith("rms error")] == rms
    assert list(rows["tight"]) == list(rows["mtn-ftc"])
    assert all(math.isnan(rows["tight"][c]) for c in rms)  # it reached neither window's end
    assert rows["tight"]["stopped at [s]"] == tight.t_end
    assert math.isnan(rows["tight"]["min margin"])  # 0 where it left, by definition
    assert math.isnan(rows["mtn-ftc"]["stopped at [s]"])
    assert rows["no-lock"]["rms error [15, 20) s"] > 0


def test_compare_tables_round_for_reading_and_keep_every_digit(stopped_early, tmp_path):
    out = write_comparison(stopped_early, tmp_path / "cmp", {"scenario": EX1})
    row = stopped_early.rows[0]
    full = repr(row["min margin"])
    assert len(full) > 8
    table = (out / "table.md").read_text(encoding="utf-8")
    for number in SIGNIFICANT.findall(table):
        digits = number.split("e")[0].replace(".", "").lstrip("0")
        assert len(digits) <= 4, number
    assert f"| {row['min margin']:.4g} |" in table and full not in table
    with open(out / "table.csv", newline="", encoding="utf-8") as fh:
        first = next(csv.DictReader(fh))
    assert float(first["min margin"]) == row["min margin"]
    strict = json.loads((out / "compare.json").read_text(encoding="utf-8"), parse_constant=_no)
    assert strict["rows"][0]["stopped at [s]"] is None  # NaN: null in standard JSON
    assert strict["rows"][0]["min margin"] == row["min margin"]
    assert json.loads(stopped_early.json(), parse_constant=_no)[2]["min margin"] is None
    page = report_html(out)
    assert full not in page and f'<td class="num">{row["min margin"]:.4g}</td>' in page
    table_html = page[page.index("<h3>The table</h3>") :]
    assert table_html.index('<div class="scroll"><table>') < table_html.index("min margin")


def _no(constant: str):
    raise AssertionError(f"{constant} is not standard JSON")


def _controller_lines(ax, count: int) -> list:
    return [line for line in ax.get_lines() if len(line.get_xdata()) > 2][:count]


def test_compare_figures_every_actuator_styles_and_fault_lines(stopped_early):
    figs = figures(stopped_early)
    count = len(stopped_early.results)
    inputs = figs["inputs"].axes
    assert [ax.get_ylabel() for ax in inputs] == ["command $u_{1}$", "command $u_{2}$"]
    for name, fig in figs.items():
        for ax in fig.axes:
            lines = _controller_lines(ax, count)
            looks = {(line.get_color(), str(line.get_linestyle())) for line in lines}
            assert len(looks) == count, name  # no two controllers look alike
            widths = [line.get_linewidth() for line in lines]
            assert widths == sorted(widths, reverse=True) and widths[0] > widths[-1], name
            # the faults of Example 1: both actuators at 15 s (the external one at 25 s is
            # past t_final = 20)
            faults = [line for line in ax.get_lines() if list(line.get_xdata()) == [15.0, 15.0]]
            assert faults, name
    for j, ax in enumerate(inputs, start=1):
        paper = stopped_early.results["mtn-ftc"]
        assert np.array_equal(_controller_lines(ax, count)[0].get_ydata(), paper[f"u{j}"])


# -- tune with nothing feasible: the violation apart, the live line says so ----------------------

NOTHING_FEASIBLE = {
    "scenario": EX1,
    "set": ["simulation.t_final=2"],
    "objective": "control_energy",
    "constraints": ["funnel_kept", "min_funnel_margin >= 0.9"],
    "popsize": 5,
    "axis": [{"path": "controller.mu[0]", "bounds": [1.2, 30.0]}],
}


def _evaluator(rows: list[dict]) -> Evaluator:
    plan = tune_plan_from_dict(NOTHING_FEASIBLE)
    ev = Evaluator(plan, mtnftc.load_scenario(EX1, NOTHING_FEASIBLE["set"]))
    ev.rows = rows
    ev.generation = max(r["generation"] for r in rows)
    return ev


def _row(generation: int, objective: float, violation: float) -> dict:
    return {
        "generation": generation,
        "objective": objective,
        "feasible": violation == 0.0,
        "violation": violation,
        "status": "completed" if violation < 1.0 else "funnel_violated",
    }


# A diverging run's control energy is 6e19, a completed one's 3.5: no candidate feasible.
INFEASIBLE = [_row(0, 3.5, 0.75), _row(0, 6e19, 2.2), _row(1, 4.25, 0.5), _row(1, 8e18, 2.1)]


def test_convergence_draws_the_violation_apart_from_the_objective():
    fig = convergence_figure(_evaluator(INFEASIBLE))
    top, middle, _ = fig.axes
    assert top.get_yscale() == "log"  # not a linear axis to 6e19 with three dots at 0
    assert middle.get_ylabel() == "constraint violation" and middle.get_yscale() == "log"
    least = next(line for line in middle.get_lines() if line.get_label() == "least so far")
    assert list(least.get_ydata()) == [0.75, 0.5]
    texts = [t.get_text() for t in top.texts]
    assert texts == ["no feasible candidate"]


def test_live_line_names_the_least_violation_until_a_candidate_is_feasible(caplog):
    caplog.set_level(logging.INFO, logger="mtnftc.tune")
    ev = _evaluator(INFEASIBLE)
    ev.variants = 4
    tracker = _Progress(ev.plan, live=False)
    tracker(ev)
    ev.rows = [*INFEASIBLE, _row(2, 5.5, 0.0)]
    ev.generation = 2
    tracker(ev)
    tracker.close()
    first, second = (r.getMessage() for r in caplog.records)
    assert "no feasible candidate yet, least violation 0.5" in first and "nan" not in first
    assert "best control_energy 5.5" in second


# -- progress: a line at least every 10 s off a terminal ---------------------------------------


def test_progress_line_repeats_itself_after_ten_quiet_seconds(caplog):
    caplog.set_level(logging.INFO, logger="mtnftc.tune")
    line = progress_module.ProgressLine("mtnftc.tune", "tune", live=False)
    line.update("generation 3/9 done")
    assert len(caplog.records) == 1
    line.tick(now=line.last_log + 9.5)
    assert len(caplog.records) == 1  # a record 9.5 s ago: none yet
    line.tick(now=line.last_log + progress_module.LOG_EVERY)
    assert len(caplog.records) == 2
    assert caplog.records[-1].getMessage().startswith("tune: generation 3/9 done (")


def test_compare_keeps_a_thread_that_ticks_off_a_terminal(caplog, monkeypatch):
    caplog.set_level(logging.INFO, logger="mtnftc.compare")
    ticked = []
    real = progress_module.ProgressLine.tick

    def counted(self, now=None):
        ticked.append(self.label)
        real(self, now)

    monkeypatch.setattr(progress_module.ProgressLine, "tick", counted)
    monkeypatch.setattr(progress_module.ProgressLine, "_run", _run_until_ticked)
    sc = mtnftc.load_scenario(EX1, ["simulation.t_final=1"])
    compare(sc, ["mtn-ftc"], timing=False, progress=False)
    assert "compare" in ticked
    messages = [r.getMessage() for r in caplog.records]
    assert any(m.startswith("compare: running mtn-ftc (1 of 1)") for m in messages)


def _run_until_ticked(self) -> None:
    """The thread's loop, ticking once at its start (as it would after 10 quiet seconds)."""
    self.tick()
    while not self._stop.wait(0.01):
        pass
