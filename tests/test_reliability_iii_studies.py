"""Reliability III (issue 22): the study surfaces (sweep, tune, compare) keep the promise.

Bad input gets one clear line and exit status 2, nothing is half written, nothing hangs
or ends in a traceback, nothing is destroyed, and a status says what happened.

| case | before | now | test |
|---|---|---|---|
| A. a sweep's results part truncated, then `--resume` | counted done, manifest `complete`, then a pyarrow traceback (exit 1) | the part is checked (footer, rows, variant ids), set aside as `.part-N.parquet.damaged`, its chunk run again: the table equals a one-go sweep's | `test_resume_runs_a_damaged_part_again` |
| A. `report`, `sweep-plot`, `read_sweep` on that folder | pyarrow traceback | one line naming the file and how to repair it, exit 2 | `test_resume_runs_a_damaged_part_again`, `test_a_part_of_another_chunk_is_named` |
| A. an unreadable `manifest.json` under `read_sweep` / `sweep-plot` | `JSONDecodeError` traceback | one line, exit 2 | `test_a_broken_manifest_is_one_line` |
| B. `tune` where every candidate is invalid | the search ran, then exit 2 and nothing written | `best.toml` is the base scenario, its header says why (INFEASIBLE, BASE), summary `best.invalid`, exit 1 | `test_a_tune_of_invalid_candidates_writes_the_base_and_exits_1` |
| B. `integers = [5, 10**23]` in a tune | values wrapped to -9.2e18 | refused when read (integers within +-2**53), exit 2 | `test_numbers_past_float_or_int64_are_refused_when_read` |
| C. `simulation.max_steps` >= 2**63 | a sweep's variants "interrupted by the user", exit 130; `SystemError` | refused when the scenario is read (at most 10**12, `MAX_STEPS`) | `test_max_steps_is_bounded` |
| D. `tune` of `implementation.sample_time` with no `[implementation]` table | `TypeError: 'NoneType' object is not subscriptable` | tunes it; `best.toml` gets the table | `test_tune_of_an_implementation_setting_without_its_table` |
| E. integers past float or int64 in sweep and tune specs | `OverflowError`/`ValueError` tracebacks, a folder left `running` | one line naming the key, exit 2, no folder | `test_numbers_past_float_or_int64_are_refused_when_read` |
| E. an error that escapes a running sweep | manifest `running` for ever | manifest `failed` with the error | `test_a_sweep_that_fails_says_so_in_its_manifest` |
| E. a constant metric past 2**53 in the distributions figure | `ValueError: Too many bins` at the end of a sweep | one bin around it | `test_a_constant_huge_metric_gets_a_histogram_bin` |
| F. `--boundary` where a value becomes invalid | the validity limit reported as the funnel boundary | `status = invalid` with the reason in `message`, no `boundary` | `test_boundary_reports_an_invalid_end_as_such`, `test_boundary_stops_at_an_invalid_midpoint` |
| F. a `boundary.csv` the search did not write | overwritten | refused, exit 2, the file kept; its own file is replaced | `test_boundary_keeps_a_foreign_file` |
| G. a grid sweep (`monte_carlo = 1`) of a randomly switching scenario | every variant re-seeded: noise | the scenario's seed unless `monte_carlo > 1` or `switching_seeds = "variant"`; the seeds in one line (CLI, manifest) | `test_a_grid_sweep_keeps_the_scenarios_switching_seed` |
| G. the whole `switching` table with a seed in `set` | not seen: variants re-seeded | seen as the spec's seed | `test_seeds_given_by_the_spec_are_kept` |
| H. `lhs`/`sobol` drawing all `samples` at once (2e7 x 2: 1.1 GB) | memory for the whole design | Sobol drawn chunk by chunk (the same numbers); LHS and Saltelli bounded (2**24 numbers), one line | `test_sobol_points_are_drawn_chunk_by_chunk`, `test_designs_drawn_whole_are_bounded` |
| H. `tune --popsize 20000000` | past the spec's limit, 3.5 GB in 40 s | the spec's limits (popsize <= 10000, population <= 100000), exit 2 | `test_tune_options_keep_the_specs_limits` |
| H. Ctrl-C before any candidate finished | "... : out/best.toml", a file that does not exist | "no candidate finished" | `test_ctrl_c_before_any_candidate_names_no_best_toml` |
| I. `compare(sc, "mtn-ftc")`, `variants={"a": "k=v"}`, `load_scenario(name, "k=v")`, `read_sweep(d, "status")` | the string read letter by letter ("unknown controller 'm'") | one line: a list is expected | `test_a_string_where_a_list_is_expected` |
| I. `sweep(workers=True)`, `sweep(threads="x")`, `tune(maxiter=-1)`, `tune(threads=True)` | accepted, or a traceback after a folder was made | one line at the call, nothing written | `test_sweep_and_tune_arguments_are_checked_at_the_call` |
| I. an objective NaN for every candidate (a fault after `t_final`) | accepted, the whole search run for nothing | refused when read | `test_a_metric_never_measured_is_refused` |
"""  # noqa: E501

from __future__ import annotations

import importlib
import json
import math
import shutil
import tracemalloc
import warnings
from pathlib import Path

import numpy as np
import pytest

pd = pytest.importorskip("pandas")
pytest.importorskip("pyarrow")

import mtnftc  # noqa: E402
from mtnftc import ScenarioError  # noqa: E402
from mtnftc.cli import main  # noqa: E402
from mtnftc.scenario.core import MAX_STEPS  # noqa: E402
from mtnftc.studies.sweep import boundary as _sweep_boundary  # noqa: E402
from mtnftc.studies.sweep.cluster import SweepError  # noqa: E402
from mtnftc.studies.sweep.figures import distributions_figure  # noqa: E402
from mtnftc.studies.sweep.spec import MAX_DESIGN_VALUES, plan_from_dict  # noqa: E402
from mtnftc.studies.sweep.variants import variants  # noqa: E402
from mtnftc.studies.tune import spec as _tune_spec  # noqa: E402

SWEEP_MODULE = importlib.import_module("mtnftc.studies.sweep.study")
SWEEP = """\
scenario = "paper-example-1"
set = ["simulation.t_final=1.5"]
chunk = 2

[[axis]]
path = "actuators.faults[0].w"
values = [0.3, 0.5, 0.7, 0.9]
"""
TUNE = {
    "scenario": "paper-example-1",
    "set": ["simulation.t_final=0.5"],
    "objective": "control_energy",
    "popsize": 3,
    "maxiter": 1,
    "axis": [{"path": "controller.mu[0]", "bounds": [5.0, 10.0]}],
}


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    errors = [line for line in err if line.startswith("mtnftc: error:")]
    assert len(errors) == 1 and "Traceback" not in "\n".join(err), err
    return errors[0]


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> tuple[Path, Path, pd.DataFrame]:
    """A finished 4-variant sweep of two chunks: its spec, its folder and its table."""
    folder = tmp_path_factory.mktemp("finished")
    spec = folder / "spec.toml"
    spec.write_text(SWEEP, encoding="utf-8")
    result = mtnftc.sweep(spec, folder / "out", figures=False)
    assert result.status == "complete"
    return spec, folder / "out", result.to_pandas()


def _copy(finished, tmp_path) -> Path:
    out = tmp_path / "out"
    shutil.copytree(finished[1], out)
    return out


def _same(a: pd.DataFrame, b: pd.DataFrame) -> None:
    pd.testing.assert_frame_equal(a.drop(columns="compute_time"), b.drop(columns="compute_time"))


# -- A: damaged part files ---------------------------------------------------------------


def test_resume_runs_a_damaged_part_again(finished, tmp_path, capsys):
    spec, _, table = finished
    out = _copy(finished, tmp_path)
    part = out / "results" / "part-000001.parquet"
    part.write_bytes(part.read_bytes()[:100])  # a truncated copy
    with pytest.raises(SweepError, match=r"part-000001\.parquet: damaged part file"):
        mtnftc.read_sweep(out)
    capsys.readouterr()
    for command in (["report", str(out)], ["sweep-plot", str(out)]):
        assert main(command) == 2
        line = _one_error_line(capsys)
        assert "part-000001.parquet: damaged part file" in line and "--resume" in line
    assert main(["sweep", str(spec), "--out", str(out), "--resume"]) == 0
    manifest = json.loads((out / "manifest.json").read_text(encoding="utf-8"))
    assert manifest["status"] == "complete" and manifest["last_session"]["skipped"] == 2
    assert (out / "results" / ".part-000001.parquet.damaged").is_file()  # kept, not lost
    _same(mtnftc.read_sweep(out), table)


def test_a_part_of_another_chunk_is_named(finished, tmp_path, capsys):
    spec, _, table = finished
    out = _copy(finished, tmp_path)
    results = out / "results"
    shutil.copy(results / "part-000000.parquet", results / "part-000001.parquet")  # rows fit
    with pytest.raises(SweepError, match=r"part-000001\.parquet: .* variant ids are not those"):
        mtnftc.read_sweep(out)
    shutil.copy(results / "part-000000.parquet", results / "part-000007.parquet")  # no chunk 7
    with pytest.raises(
        SweepError, match=r"part-000007\.parquet: damaged part file \(not a chunk of this sweep"
    ):
        mtnftc.read_sweep(out)
    result = mtnftc.sweep(spec, out, resume=True, figures=False)
    assert (result.status, result.skipped, result.done) == ("complete", 2, 4)
    assert sorted(p.name for p in results.iterdir()) == [
        ".part-000001.parquet.damaged",
        ".part-000007.parquet.damaged",
        "part-000000.parquet",
        "part-000001.parquet",
    ]
    _same(mtnftc.read_sweep(out), table)


def test_a_broken_manifest_is_one_line(finished, tmp_path, capsys):
    out = _copy(finished, tmp_path)
    (out / "manifest.json").write_text('{"format": "mtnftc-sweep/1", "colu', encoding="utf-8")
    with pytest.raises(SweepError, match="not a readable sweep manifest"):
        mtnftc.read_sweep(out)
    assert main(["sweep-plot", str(out)]) == 2
    assert "manifest.json: not a readable sweep manifest" in _one_error_line(capsys)


# -- B, D: what a tune writes ------------------------------------------------------------


def test_a_tune_of_invalid_candidates_writes_the_base_and_exits_1(tmp_path, capsys):
    spec = tmp_path / "tune.toml"
    spec.write_text(
        'scenario = "paper-example-1"\nset = ["simulation.t_final=0.5"]\n'
        'objective = "control_energy"\npopsize = 3\nmaxiter = 1\n'
        '[[axis]]\npath = "actuators.faults[0].w"\nbounds = [2.0, 3.0]\n'  # w must be <= 1
        '[[axis]]\npath = "controller.mu[0]"\nbounds = [5.0, 10.0]\n',
        encoding="utf-8",
    )
    out = tmp_path / "out"
    assert main(["tune", str(spec), "--out", str(out)]) == 1
    assert "best.toml (the base scenario" in capsys.readouterr().out
    text = (out / "best.toml").read_text(encoding="utf-8")
    assert "INFEASIBLE" in text and "BASE scenario, unchanged" in text
    base = mtnftc.load_scenario("paper-example-1", ["simulation.t_final=0.5"])
    assert mtnftc.load_scenario(out / "best.toml") == base
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["feasible"] is False
    assert "actuators.faults[0].w: must lie in (0, 1]" in summary["best"]["invalid"]


def test_tune_of_an_implementation_setting_without_its_table(tmp_path):
    assert "implementation" not in mtnftc.scenario_to_dict(mtnftc.load_scenario("paper-example-1"))
    spec = {
        **TUNE,
        "axis": [*TUNE["axis"], {"path": "implementation.sample_time", "bounds": [2e-3, 1e-2]}],
    }
    result = mtnftc.tune(spec, tmp_path / "out", progress=False)
    assert result.status == "complete" and result.feasible
    best = mtnftc.load_scenario(tmp_path / "out" / "best.toml")
    assert best.implementation.sample_time == result.best_values["implementation.sample_time"]
    with pytest.raises(ScenarioError, match=r"implementation\.sample_time is unset in the base"):
        wider = [{**TUNE["axis"][0], "bounds": [5.0, 20.0]}, spec["axis"][1]]  # 15 inside
        mtnftc.tune({**spec, "axis": wider, "include_base": True}, tmp_path / "other")
    assert not (tmp_path / "other").exists()


# -- C: max_steps ----------------------------------------------------------------------------


def test_max_steps_is_bounded(tmp_path, capsys):
    for value in (2**63, MAX_STEPS + 1):
        with pytest.raises(ScenarioError, match=r"simulation.max_steps: must be <= 1000000000000"):
            mtnftc.load_scenario("paper-example-1", [f"simulation.max_steps={value}"])
    assert mtnftc.load_scenario("paper-example-1", [f"simulation.max_steps={MAX_STEPS}"])
    sc = mtnftc.load_scenario("paper-example-1", ["simulation.t_final=0.5"])
    batch = mtnftc.simulate_many(sc, {"simulation.max_steps": np.array([2**63 - 1])})
    assert batch["status"].tolist() == ["invalid"] and "max_steps" in batch["message"][0]
    spec = tmp_path / "s.toml"
    spec.write_text(
        SWEEP.replace("t_final=1.5", "t_final=0.5").replace("chunk = 2", "")
        + '[[axis]]\npath = "simulation.max_steps"\nvalues = [9223372036854775807]\n',
        encoding="utf-8",
    )
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o")]) == 0  # not 130
    table = mtnftc.read_sweep(tmp_path / "o", ["status"])
    assert set(table["status"]) == {"invalid"}


# -- E: numbers past float or int64 ------------------------------------------------------

HUGE = 10**23
BEYOND_FLOAT = 10**400


@pytest.mark.parametrize(
    ("command", "axis", "key"),
    [
        ("sweep", f"values = [1, {HUGE}]", "axis[0].values[1]"),
        ("sweep", f"choice = [1, -{HUGE}]", "axis[0].choice[1]"),
        ("sweep", f"integers = [1, {HUGE}]", "axis[0].integers[1]"),
        ("sweep", f"uniform = [0, {BEYOND_FLOAT}]", "axis[0].uniform"),
        ("sweep", f"range = {{start = 1, stop = {BEYOND_FLOAT}, num = 3}}", "axis[0].range.stop"),
        ("sweep", f"normal = {{mean = {BEYOND_FLOAT}, std = 1}}", "axis[0].normal.mean"),
        ("tune", f"integers = [5, {HUGE}]", "axis[0].integers"),
        ("tune", f"bounds = [1, {BEYOND_FLOAT}]", "axis[0].bounds"),
        ("tune", f"range = {{start = 1, stop = {BEYOND_FLOAT}}}", "axis[0].range"),
    ],
)
def test_numbers_past_float_or_int64_are_refused_when_read(command, axis, key, tmp_path, capsys):
    spec = tmp_path / "spec.toml"
    objective = 'objective = "control_energy"\n' if command == "tune" else ""
    spec.write_text(
        f'scenario = "paper-example-1"\n{objective}[[axis]]\npath = "controller.mu[0]"\n{axis}\n',
        encoding="utf-8",
    )
    assert main([command, str(spec), "--out", str(tmp_path / "out")]) == 2
    assert f"spec.toml: {key}:" in _one_error_line(capsys)
    assert not (tmp_path / "out").exists()


def test_spec_counts_past_their_limits_are_one_line(tmp_path, capsys):
    for key in ("samples", "chunk", "seed", "monte_carlo"):
        extra = 'combine = "sobol"\n' if key == "samples" else ""
        spec = tmp_path / f"{key}.toml"
        spec.write_text(
            f'scenario = "paper-example-1"\n{extra}{key} = {HUGE}\n'
            '[[axis]]\npath = "controller.mu[0]"\nuniform = [5.0, 25.0]\n',
            encoding="utf-8",
        )
        assert main(["sweep", str(spec), "--out", str(tmp_path / "out")]) == 2
        assert f"{key}.toml: {key}: expected an integer in" in _one_error_line(capsys)
    assert not (tmp_path / "out").exists()


def test_a_sweep_that_fails_says_so_in_its_manifest(finished, tmp_path, monkeypatch):
    def broken(chunk, threads=None):
        raise RuntimeError("a bug in a chunk")

    monkeypatch.setattr(SWEEP_MODULE, "finish_chunk", broken)
    with pytest.raises(RuntimeError, match="a bug in a chunk"):
        mtnftc.sweep(finished[0], tmp_path / "out", figures=False)
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text(encoding="utf-8"))
    assert manifest["status"] == "failed" and manifest["error"] == "a bug in a chunk"


def test_a_constant_huge_metric_gets_a_histogram_bin():
    n = 3
    df = pd.DataFrame(
        {
            "funnel_kept": [False] * n,
            "min_funnel_margin": [-1.0] * n,
            "rms_tracking_error": [1.2e23] * n,  # x + 0.5 == x: NumPy's default bin has no width
            "max_abs_tracking_error": [np.nan] * n,
            "control_energy": [3.0e300] * n,
            "max_abs_input_1": [2.0**60] * n,
        }
    )
    fig = distributions_figure(df)
    assert len(fig.axes) >= 4


# -- F: the boundary search --------------------------------------------------------------


def test_boundary_reports_an_invalid_end_as_such(tmp_path):
    # xi_inf must be > 0: from -0.01 the old search "found" the funnel boundary at 0
    plan = plan_from_dict(
        {
            "scenario": "paper-example-1",
            "set": ["simulation.t_final=20"],
            "axis": [
                {"path": "funnel.xi_inf", "range": {"start": -0.01, "stop": 0.2, "num": 2}},
                {"path": "controller.mu[0]", "values": [15.0]},
            ],
        }
    )
    row = _sweep_boundary.find_boundary(plan, "funnel.xi_inf", steps=6).iloc[0]
    assert row["status"] == "invalid" and not row["found"]
    assert math.isnan(row["boundary"]) and math.isnan(row["lower"])
    assert "funnel.xi_inf: must be > 0, got -0.01" in row["message"]
    assert not row["kept_at_start"] and row["kept_at_stop"]


def test_boundary_stops_at_an_invalid_midpoint(monkeypatch):
    """Kept below 0.3, invalid in [0.3, 0.45), lost from 0.45: never a boundary at 0.3."""

    class Batch:
        interrupted = False

        def __init__(self, x):
            invalid = (x >= 0.3) & (x < 0.45)
            self.metrics = {
                "status": np.where(invalid, "invalid", "completed"),
                "funnel_kept": x < 0.3,
                "message": np.where(invalid, "bad value", ""),
            }

    monkeypatch.setattr(_sweep_boundary, "simulate_many", lambda base, p: Batch(p["funnel.a"]))
    plan = plan_from_dict(
        {
            "scenario": "paper-example-1",
            "axis": [
                {"path": "funnel.a", "values": [0.1, 0.9]},
                {"path": "controller.mu[0]", "values": [15.0, 20.0]},
            ],
        }
    )
    table = _sweep_boundary.find_boundary(plan, "funnel.a", steps=8)
    assert table["status"].tolist() == ["invalid", "invalid"]
    assert table["lower"].tolist() == [0.1, 0.1] and table["upper"].tolist() == [0.5, 0.5]
    assert table["boundary"].isna().all() and table["message"].tolist() == ["bad value"] * 2


def test_boundary_keeps_a_foreign_file(tmp_path, capsys):
    spec = tmp_path / "b.toml"
    spec.write_text(
        'scenario = "paper-example-1"\nset = ["simulation.t_final=0.5"]\n'
        '[[axis]]\npath = "funnel.xi_inf"\nvalues = [-0.01, 0.2]\n'
        '[[axis]]\npath = "controller.mu[0]"\nvalues = [15.0]\n',
        encoding="utf-8",
    )
    out = tmp_path / "out"
    out.mkdir()
    (out / "boundary.csv").write_text("my,own,table\n1,2,3\n", encoding="utf-8")
    assert main(["sweep", str(spec), "--out", str(out), "--boundary", "funnel.xi_inf"]) == 2
    assert "boundary.csv: exists and was not written by a boundary search" in _one_error_line(
        capsys
    )
    assert (out / "boundary.csv").read_text(encoding="utf-8") == "my,own,table\n1,2,3\n"
    (out / "boundary.csv").unlink()
    for _ in range(2):  # its own table is replaced
        assert main(["sweep", str(spec), "--out", str(out), "--boundary", "funnel.xi_inf"]) == 0
        assert "1 brackets meet invalid values" in capsys.readouterr().out
    assert pd.read_csv(out / "boundary.csv")["status"].tolist() == ["invalid"]
    (tmp_path / "file").write_text("x", encoding="utf-8")
    assert (
        main(["sweep", str(spec), "--out", str(tmp_path / "file"), "--boundary", "funnel.xi_inf"])
        == 2
    )
    assert "exists and is not a folder" in _one_error_line(capsys)


# -- G: switching seeds ----------------------------------------------------------------------


def _random_switching(tmp_path: Path) -> Path:
    text = mtnftc.builtin_scenarios()["paper-example-1"].read_text(encoding="utf-8")
    start = text.index("[switching]")
    end = text.index("[simulation]")
    text = (
        text[:start]
        + '[switching]\nkind = "random"\nmin_dwell = 0.3\nmax_dwell = 1.0\nseed = 3\n\n'
        + text[end:]
    )
    path = tmp_path / "random.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_a_grid_sweep_keeps_the_scenarios_switching_seed(tmp_path, capsys):
    _random_switching(tmp_path)
    spec = tmp_path / "grid.toml"
    spec.write_text(
        'scenario = "random.toml"\nset = ["simulation.t_final=3"]\n'
        '[[axis]]\npath = "actuators.faults[0].time"\nvalues = [0.5, 1.0, 1.5]\n',
        encoding="utf-8",
    )
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--out", str(out)]) == 0
    line = "switching seeds: the scenario's switching.seed = 3, the same for every variant"
    assert line in capsys.readouterr().out.splitlines()
    manifest = json.loads((out / "manifest.json").read_text(encoding="utf-8"))
    assert manifest["seeds"] == line and manifest["plan"]["seed_switching"] is False
    table = mtnftc.read_sweep(out)
    sc = mtnftc.load_scenario(tmp_path / "random.toml", ["simulation.t_final=3"])
    own = mtnftc.simulate_many(sc, {"actuators.faults[0].time": np.array([0.5, 1.0, 1.5])})
    np.testing.assert_array_equal(table["min_funnel_margin"], own["min_funnel_margin"])
    np.testing.assert_array_equal(table["n_steps"], own["n_steps"])
    # asked for: each variant its own seed, as a Monte-Carlo sweep has by default
    data = {
        "scenario": str(tmp_path / "random.toml"),
        "switching_seeds": "variant",
        "axis": [{"path": "actuators.faults[0].time", "values": [0.5, 1.0, 1.5]}],
    }
    plan = plan_from_dict(data)
    assert plan.seed_switching and plan.seeds == (
        "switching seeds: each variant's own (its seed column, from the master seed 0)"
    )


def test_seeds_given_by_the_spec_are_kept(tmp_path):
    path = _random_switching(tmp_path)
    base = {"scenario": str(path), "axis": [{"path": "controller.mu[0]", "values": [15.0]}]}
    assert plan_from_dict({**base, "monte_carlo": 2}).seed_switching  # a Monte-Carlo study
    assert not plan_from_dict(
        {**base, "monte_carlo": 2, "switching_seeds": "scenario"}
    ).seed_switching
    table = 'switching={kind="random", min_dwell=0.3, max_dwell=1.0, seed=5}'
    for given in ("switching.seed=4", table):
        plan = plan_from_dict({**base, "set": [given], "monte_carlo": 2})
        assert not plan.seed_switching, given
        value = 4 if given.startswith("switching.seed") else 5
        assert plan.seeds == (
            f"switching seeds: the scenario's switching.seed = {value}, the same for every variant"
        )
        with pytest.raises(ScenarioError, match='switching_seeds: "variant" gives each variant'):
            plan_from_dict({**base, "set": [given], "switching_seeds": "variant"})
    periodic = plan_from_dict({"scenario": "paper-example-1", "axis": base["axis"]})
    assert periodic.seeds == "switching seeds: none (the scenario does not switch randomly)"
    with pytest.raises(ScenarioError, match="switching_seeds: must be scenario or variant"):
        plan_from_dict({**base, "switching_seeds": "fresh"})


# -- H: memory -------------------------------------------------------------------------------


def test_sobol_points_are_drawn_chunk_by_chunk():
    from scipy.stats import qmc

    axes = [
        {"path": "controller.mu[0]", "uniform": [5.0, 25.0]},
        {"path": "funnel.a", "range": {"start": 0.5, "stop": 2.0, "num": 3, "scale": "log"}},
    ]
    spec = {"scenario": "paper-example-1", "combine": "sobol", "seed": 5, "axis": axes}
    plan = plan_from_dict({**spec, "samples": 300, "chunk": 7, "monte_carlo": 3})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        unit = qmc.Sobol(d=2, scramble=True, rng=np.random.default_rng(5)).random(300)
    for lo, hi in [(14, 21), (0, 7), (893, 900), (700, 707), (7, 14)]:  # any order
        got = variants(plan, lo, hi)["values"]
        points = np.arange(lo, hi) // 3
        for j, axis in enumerate(plan.axes):
            assert got[axis.path] == [axis.from_unit(u) for u in unit[points, j]]
    big = plan_from_dict({**spec, "samples": 2**24, "chunk": 4})  # 2**25 numbers in all
    tracemalloc.start()
    try:
        variants(big, 2**24 - 4, 2**24)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 8 * 2**20  # the whole design would be 256 MiB


@pytest.mark.parametrize(("combine", "samples"), [("lhs", 2**23 + 1), ("saltelli", 2**21)])
def test_designs_drawn_whole_are_bounded(combine, samples, tmp_path, capsys):
    spec = tmp_path / "big.toml"
    spec.write_text(
        f'scenario = "paper-example-1"\ncombine = "{combine}"\nsamples = {samples}\n'
        '[[axis]]\npath = "controller.mu[0]"\nuniform = [5.0, 25.0]\n'
        '[[axis]]\npath = "controller.mu[1]"\nuniform = [5.0, 25.0]\n',
        encoding="utf-8",
    )
    assert main(["sweep", str(spec), "--out", str(tmp_path / "out")]) == 2
    line = _one_error_line(capsys)
    assert f"big.toml: samples: combine = '{combine}' draws its whole design at once" in line
    assert f"more than {MAX_DESIGN_VALUES}" in line and 'combine = "sobol"' in line
    assert not (tmp_path / "out").exists()
    assert plan_from_dict({**_design(combine), "samples": 2**16}).samples == 2**16  # fits


def _design(combine: str) -> dict:
    axis = {"path": "controller.mu[0]", "uniform": [5.0, 25.0]}
    return {
        "scenario": "paper-example-1",
        "combine": combine,
        "axis": [axis, {**axis, "path": "controller.mu[1]"}],
    }


def test_tune_options_keep_the_specs_limits(tmp_path, capsys):
    spec = tmp_path / "tune.toml"
    spec.write_text(
        'scenario = "paper-example-1"\nobjective = "control_energy"\n'
        '[[axis]]\npath = "controller.mu[0]"\nbounds = [5.0, 10.0]\n',
        encoding="utf-8",
    )
    out = str(tmp_path / "out")
    assert main(["tune", str(spec), "--out", out, "--popsize", "20000000"]) == 2
    assert "popsize: expected an integer in 1..10000, got 20000000" in _one_error_line(capsys)
    assert main(["tune", str(spec), "--out", out, "--seed", str(2**64)]) == 2
    assert "seed: expected an integer in 0..9223372036854775807" in _one_error_line(capsys)
    paths = [f"controller.{name}[{i}]" for name in ("mu", "c", "Lambda") for i in range(3)]
    paths += ["funnel.a", "funnel.xi_0"]  # 11 axes
    axes = [{"path": path, "bounds": [1.0, 2.0]} for path in paths]
    wide = {**TUNE, "popsize": 15, "axis": axes}
    assert _tune_spec.tune_plan_from_dict(wide).population == 165
    words = f"popsize x axes = 110000 candidates, more than {_tune_spec.MAX_POPULATION}"
    with pytest.raises(ScenarioError, match=words):
        mtnftc.tune(wide, out, popsize=10_000)
    with pytest.raises(ScenarioError, match=words):
        _tune_spec.tune_plan_from_dict({**wide, "popsize": 10_000})
    assert not (tmp_path / "out").exists()


def test_ctrl_c_before_any_candidate_names_no_best_toml(tmp_path, capsys, monkeypatch):
    from mtnftc.studies.tune import evaluate as _tune_eval

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(_tune_eval, "simulate_many", interrupted)
    spec = tmp_path / "tune.toml"
    spec.write_text(
        'scenario = "paper-example-1"\nset = ["simulation.t_final=0.5"]\n'
        'objective = "control_energy"\npopsize = 5\n'
        '[[axis]]\npath = "controller.mu[0]"\nbounds = [5.0, 10.0]\n',
        encoding="utf-8",
    )
    out = tmp_path / "out"
    assert main(["tune", str(spec), "--out", str(out)]) == 130
    text = capsys.readouterr().out
    assert "no candidate finished" in text and "best.toml" not in text
    assert not (out / "best.toml").exists() and (out / "summary.json").is_file()


# -- I: API arguments ------------------------------------------------------------------------


def test_a_string_where_a_list_is_expected(finished, example1):
    cases = [
        (
            lambda: mtnftc.compare(example1, "mtn-ftc"),
            "controllers: expected a list of controller names",
        ),
        (
            lambda: mtnftc.compare(example1, [], variants={"a": "controller.mu=[1,2,3]"}),
            "variants['a']: expected a list of KEY=VALUE",
        ),
        (lambda: mtnftc.compare(example1, [], variants=["a"]), "variants: expected a dict"),
        (
            lambda: mtnftc.compare("paper-example-1", ["mtn-ftc"]),
            "scenario: expected a Scenario, got str",
        ),
        (
            lambda: mtnftc.load_scenario("paper-example-1", "simulation.t_final=1"),
            "overrides: expected a list of KEY=VALUE",
        ),
        (lambda: mtnftc.apply_overrides({}, "a=1"), "expected a list of KEY=VALUE strings"),
        (lambda: mtnftc.remove_keys({"a": 1}, "a"), "expected a list of key paths"),
    ]
    for call, words in cases:
        with pytest.raises(ScenarioError) as info:
            call()
        assert words in str(info.value) and "\n" not in str(info.value)
    with pytest.raises(
        TypeError, match="columns must be a list of names, got the string 'status'"
    ):
        mtnftc.read_sweep(finished[1], "status")


def test_sweep_and_tune_arguments_are_checked_at_the_call(finished, tmp_path):
    spec = finished[0]
    for kwargs, words in (
        ({"workers": True}, "workers must be a positive integer, got True"),
        ({"workers": 0}, "workers must be a positive integer, got 0"),
        ({"threads": "x"}, "threads must be a positive integer, got 'x'"),
        ({"threads": True}, "threads must be a positive integer, got True"),
    ):
        with pytest.raises(SweepError, match=words):
            mtnftc.sweep(spec, tmp_path / "out", **kwargs)
    for kwargs, words in (
        ({"maxiter": -1}, "maxiter: expected an integer in 0..100000, got -1"),
        ({"popsize": 0}, "popsize: expected an integer in 1..10000, got 0"),
        ({"seed": -1}, "seed: expected an integer in 0..9223372036854775807, got -1"),
        ({"seed": 1.5}, "seed: expected an integer"),
        ({"threads": True}, "threads: must be a positive integer, got True"),
    ):
        with pytest.raises(ScenarioError, match=words):
            mtnftc.tune(TUNE, tmp_path / "out", **kwargs)
    assert not (tmp_path / "out").exists()
    with pytest.raises(ScenarioError, match="must be a positive integer, got True"):
        mtnftc.simulate_many(mtnftc.load_scenario("paper-example-1"), threads=True)


@pytest.mark.parametrize(
    ("change", "key", "words"),
    [
        (
            {"objective": "max_abs_tracking_error_after_fault_1"},
            "objective",
            "actuators.faults[0].time >= 15 is not before simulation.t_final <= 0.5",
        ),
        (
            {"constraints": ["max_abs_tracking_error_after_fault_2 <= 0.1"]},
            "constraints[0]",
            "actuators.faults[1].time >= 15",
        ),
        (
            {"objective": "rms_tracking_error"},
            "objective",
            "its steady state starts after the settle time ln(100) / funnel.a",
        ),
        (
            {
                "objective": "max_abs_tracking_error",
                "set": ["simulation.t_final=0.5", "simulation.settle_time=2"],
            },
            "objective",
            "simulation.settle_time >= 2",
        ),
    ],
)
def test_a_metric_never_measured_is_refused(change, key, words, tmp_path):
    with pytest.raises(ScenarioError) as info:
        mtnftc.tune({**TUNE, **change}, tmp_path / "out")
    assert f"<api>: {key}: " in str(info.value) and "is NaN for every candidate" in str(info.value)
    assert words in str(info.value)
    assert not (tmp_path / "out").exists()
    # a fault time the tune moves before t_final: measurable, so accepted
    moved = [{"path": "actuators.faults[0].time", "bounds": [0.1, 0.3]}]
    plan = _tune_spec.tune_plan_from_dict(
        {
            **TUNE,
            "objective": "max_abs_tracking_error_after_fault_1",
            "axis": [*TUNE["axis"], *moved],
        }
    )
    assert plan.objective == "max_abs_tracking_error_after_fault_1"
