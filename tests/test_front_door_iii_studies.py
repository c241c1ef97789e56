"""What a researcher's first day with ``compare`` and ``tune`` tripped on, each fixed.

| case | before | now | test |
|---|---|---|---|
| `tune`'s `best.toml` from a user's file | the resolved scenario: `"1.5/1.25"` written as `1.2`, comments gone | the user's file with only the tuned and `set` keys changed; the resolved one is `best-resolved.toml`; `mtnftc run best.toml` gives the best candidate's metrics exactly | `test_best_toml_is_the_users_file_with_the_tuned_keys_changed` |
| the same from a built-in name | the resolved scenario, no comments | the built-in's file, its comments kept | `test_best_toml_of_a_built_in_keeps_its_comments` |
"""  # noqa: E501

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

import mtnftc
from mtnftc.cli import cli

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
