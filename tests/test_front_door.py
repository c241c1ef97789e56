"""Issue 11, the front door: reproduce twice, init, --set/--unset of tables, frames..."""

from __future__ import annotations

import json
import math

import pytest
from click.testing import CliRunner

import mtnftc
from mtnftc.cli import _app as cli_module
from mtnftc.cli import cli
from mtnftc.output import check_output_folder, is_run_record


def invoke(*args: str):
    return CliRunner().invoke(cli, list(args))


@pytest.fixture
def no_figures(monkeypatch):
    monkeypatch.setattr("mtnftc.output._write_figures", lambda *args: None)


@pytest.fixture
def short_reproduce(monkeypatch):
    """``reproduce`` with 1-second runs (the folder logic is what is tested)."""
    real_load = cli_module.load_scenario
    short = lambda name, *a, **k: real_load(name, ["simulation.t_final=1"])  # noqa: E731
    monkeypatch.setattr(cli_module, "load_scenario", short)


# -- 1. reproduce replaces its own output -------------------------------------------------


def test_reproduce_twice_replaces_its_own_output(tmp_path, short_reproduce, no_figures):
    first = invoke("reproduce", "--out", str(tmp_path))
    assert first.exit_code == 0, first.output
    stamps = {
        name: json.loads((tmp_path / name / "run.json").read_text())["timestamp"]
        for name in ("paper-example-1", "paper-example-2")
    }
    (tmp_path / "paper-example-1" / "metrics.json").write_text("{}")  # to see it replaced
    second = invoke("reproduce", "--out", str(tmp_path))
    assert second.exit_code == 0, second.output
    metrics = json.loads((tmp_path / "paper-example-1" / "metrics.json").read_text())
    assert metrics["status"] == "completed"
    assert set(stamps) <= {p.name for p in tmp_path.iterdir()}


@pytest.mark.parametrize(
    "content",
    [
        {"extra.txt": "mine"},  # a user's file beside a run record
        {"run.json": '{"mtnftc_version": "0.1.0", "scenario": "paper-example-1"}', "a.txt": ""},
        {"run.json": "not json"},
        {"run.json": '{"scenario": "paper-example-1"}'},  # no mtnftc version: not ours
        {"run.json": '{"mtnftc_version": "0.1.0", "scenario": "paper-example-2"}'},  # other
        {"notes.md": "x"},
    ],
)
def test_reproduce_still_refuses_other_folders(tmp_path, content, short_reproduce, no_figures):
    assert invoke("reproduce", "--out", str(tmp_path)).exit_code == 0
    folder = tmp_path / "paper-example-1"
    if "run.json" in content:
        for p in folder.iterdir():
            p.unlink()
    for name, text in content.items():
        (folder / name).write_text(text)
    before = sorted(p.name for p in folder.iterdir())
    res = invoke("reproduce", "--out", str(tmp_path))
    assert res.exit_code == 2, res.output
    assert "paper-example-1" in res.stderr and "not" in res.stderr
    assert sorted(p.name for p in folder.iterdir()) == before


def test_run_without_force_still_refuses_a_run_folder(tmp_path, no_figures):
    out = tmp_path / "r"
    args = ["run", "paper-example-2", "--out", str(out), "--set", "simulation.t_final=1"]
    assert invoke(*args).exit_code == 0
    res = invoke(*args)
    assert res.exit_code == 2 and "--force" in res.stderr


def test_is_run_record(tmp_path):
    assert not is_run_record(tmp_path / "missing")
    (tmp_path / "run.json").write_text('{"mtnftc_version": "0.1.0", "scenario": "a"}')
    (tmp_path / "summary.txt").write_text("")
    assert is_run_record(tmp_path) and is_run_record(tmp_path, "a")
    assert not is_run_record(tmp_path, "b")
    assert check_output_folder(tmp_path, own_run="a") == tmp_path
    (tmp_path / "data.bin").write_text("")
    assert not is_run_record(tmp_path, "a")


# -- 2. init ------------------------------------------------------------------------------


def _leaf_keys(data, prefix=""):
    """Yield the (table, key) of every plain value in a scenario dict."""
    for key, value in data.items():
        if isinstance(value, dict):
            yield from _leaf_keys(value, f"{prefix}{key}.")
        elif isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
            for item in value:
                yield from _leaf_keys(item, f"{prefix}{key}.")
        else:
            yield prefix.rstrip("."), key


def test_init_writes_a_file_that_validates(tmp_path):
    path = tmp_path / "my-system.toml"
    res = invoke("init", str(path))
    assert res.exit_code == 0, res.output
    assert invoke("validate", str(path)).stdout.startswith("OK: my-system (n=2, p=2, s=2)")
    text = path.read_text()
    lines = text.splitlines()
    for table, key in _leaf_keys(mtnftc.scenario_to_dict(mtnftc.load_scenario(path))):
        # every key is written after a comment that gives a default or says it is required
        at = next(i for i, ln in enumerate(lines) if ln.startswith(f"{key} = "))
        assert lines[at - 1].startswith("# "), (table, key)
        assert "(default " in lines[at - 1] or "(required)" in lines[at - 1], (table, key)
    for optional in ("# settle_time = ", "# dt = ", '# or kind = "periodic"'):
        assert optional in text


@pytest.mark.parametrize("name", sorted(mtnftc.builtin_scenarios()))
def test_init_like_reads_back_the_same_scenario(tmp_path, name):
    path = tmp_path / "s.toml"
    assert invoke("init", str(path), "--like", name).exit_code == 0
    original = mtnftc.scenario_to_dict(mtnftc.load_scenario(name))
    assert mtnftc.scenario_to_dict(mtnftc.load_scenario(path)) == original
    assert f"like {name}" in path.read_text().splitlines()[0]


def test_init_shows_absent_optional_tables_commented_out(tmp_path):
    path = tmp_path / "s.toml"
    sc = mtnftc.load_scenario("paper-example-2", ["actuators.faults=[]"])
    from mtnftc.scenario.starter import starter_toml

    path.write_text(starter_toml(sc))
    text = path.read_text()
    assert "# [[actuators.faults]]" in text and "\n[[actuators.faults]]" not in text
    assert mtnftc.scenario_to_dict(mtnftc.load_scenario(path)) == mtnftc.scenario_to_dict(sc)


def test_init_refuses_to_overwrite(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text("keep")
    res = invoke("init", str(path))
    assert res.exit_code == 2 and "exists" in res.stderr and "--force" in res.stderr
    assert path.read_text() == "keep"
    assert invoke("init", str(path), "--force").exit_code == 0
    assert mtnftc.load_scenario(path).name == "my-system"
    res = invoke("init", str(tmp_path))
    assert res.exit_code == 2 and "is a folder" in res.stderr


def test_init_like_a_bad_scenario_writes_nothing(tmp_path):
    res = invoke("init", str(tmp_path / "s.toml"), "--like", "no-such-thing")
    assert res.exit_code == 2 and "no such file or built-in scenario" in res.stderr
    assert not (tmp_path / "s.toml").exists()


# -- 3. --set of a whole table, --unset, one key-path grammar ----------------------------


def test_set_replaces_a_whole_table():
    table = '{kind="random", min_dwell=0.5, max_dwell=2, seed=1}'
    res = invoke("show", "paper-example-1", "--set", f"switching={table}")
    assert res.exit_code == 0, res.output
    sw = mtnftc.load_scenario("paper-example-1", [f"switching={table}"]).switching
    assert isinstance(sw, mtnftc.RandomSwitching)
    assert (sw.min_dwell, sw.max_dwell, sw.seed, sw.initial_mode) == (0.5, 2.0, 1, 1)
    assert "dwell = 4" not in res.stdout  # the periodic table's keys are gone


def test_set_a_table_with_a_bad_key_names_it():
    res = invoke("validate", "paper-example-1", "--set", 'switching={kind="random", seed=1}')
    assert res.exit_code == 2
    assert "(with --set): switching.min_dwell: missing required key" in res.stderr


def test_unset_removes_tables_values_and_elements():
    sc = mtnftc.load_scenario(
        "paper-example-1", unset=["plant.external_fault", "actuators.faults[1]"]
    )
    assert sc.plant.external_fault is None
    assert [f.actuator for f in sc.actuators.faults] == [1]
    sc = mtnftc.load_scenario("paper-example-1", ["simulation.max_step=0.5"])
    assert sc.simulation.max_step == 0.5
    res = invoke("show", "paper-example-1", "--unset", "plant.external_fault")
    assert res.exit_code == 0 and "[plant.external_fault]" not in res.stdout
    assert "E = " not in res.stdout


def test_unset_then_set():
    sc = mtnftc.load_scenario(
        "paper-example-1", ["controller.mtn.order=3"], unset=["controller.mtn"]
    )
    assert sc.controller.basis.order == 3 and sc.controller.inputs == "errors"


@pytest.mark.parametrize(
    ("key", "reason"),
    [
        ("plant.nothing", "no such key to unset"),
        ("actuators.faults[7]", "no such key to unset"),
        ("controller.mu[0].x", "no such key to unset"),
        ("funnel..a", "not a valid key path"),
        ("[0]", "not a valid key path"),
    ],
)
def test_unset_errors_are_one_line(key, reason):
    res = invoke("validate", "paper-example-1", "--unset", key)
    assert res.exit_code == 2
    lines = res.stderr.splitlines()
    assert len(lines) == 1 and f"(with --unset): {key}: {reason}" in lines[0], lines


def test_unset_a_required_key_is_reported_as_missing():
    res = invoke("validate", "paper-example-1", "--unset", "funnel.a")
    assert res.exit_code == 2 and "funnel.a: missing required key" in res.stderr


@pytest.mark.parametrize(
    ("path", "parts"),
    [
        ("switching", ("switching",)),
        ("controller.mu[0]", ("controller", "mu", 0)),
        ("actuators.faults[1].time", ("actuators", "faults", 1, "time")),
        ("a[0][2].b_2", ("a", 0, 2, "b_2")),
    ],
)
def test_key_path_grammar(path, parts):
    from mtnftc._base.keypath import format_key_path, parse_key_path

    assert parse_key_path(path) == parts
    assert format_key_path(parts) == path


@pytest.mark.parametrize(
    "path", ["", ".a", "a.", "a..b", "[0]", "a[x]", "a[-1]", "a[0", "1a", "a b", "a-b", "a.[0]"]
)
def test_key_path_grammar_refuses(path):
    from mtnftc._base.keypath import parse_key_path
    from mtnftc.errors import ScenarioError

    with pytest.raises(ScenarioError, match="not a valid key path"):
        parse_key_path(path)


# -- 4. Assumption 1, claims text and heading --------------------------------------------


def test_q_m_above_a_constant_h_is_an_error():
    res = invoke("validate", "paper-example-2", "--set", "controller.q_m=2")
    assert res.exit_code == 2
    assert res.stderr.strip().endswith(
        "controller.q_m: 2 exceeds h_{1,1} = 1 (Assumption 1: 0 < q_m <= h_{i,k})"
    )
    from mtnftc.errors import ScenarioError

    with pytest.raises(ScenarioError, match=r"controller.q_m: 1.1 exceeds h_\{2,1\} = 1 "):
        mtnftc.load_scenario("paper-example-1", ["controller.q_m=1.1"])  # h_2 = 1 in both modes
    # equality is allowed: 0 < q_m <= h
    assert mtnftc.load_scenario("paper-example-2", ["controller.q_m=1"]).controller.q_m == 1


def test_q_m_above_h_at_x0_is_a_warning():
    # h_{1,1} = 0.1 cos(x1) + 0.8 is 0.8999950... at x1(0) = 0.01
    with pytest.warns(UserWarning, match=r"0.95 exceeds h_\{1,1\}\(x\(0\)\) = 0.899995 "):
        mtnftc.load_scenario("paper-example-1", ["controller.q_m=0.95"])
    res = invoke("validate", "paper-example-1", "--set", "controller.q_m=0.95")
    assert res.exit_code == 0
    assert res.stderr.splitlines() == [
        "mtnftc: warning: controller.q_m: 0.95 exceeds h_{1,1}(x(0)) = 0.899995 "
        "(Assumption 1: 0 < q_m <= h_{i,k})"
    ]


@pytest.fixture(scope="module")
def starter_runs():
    """The init starter system with q_m = 1.005: above h_{1,1} = 1 + 0.1 sin(x1) once x1 < 0."""
    import dataclasses

    from mtnftc.scenario.starter import default_starter

    sc = default_starter()
    sc = dataclasses.replace(
        sc,
        controller=dataclasses.replace(sc.controller, q_m=1.005),
        simulation=dataclasses.replace(sc.simulation, t_final=5.0),
    )
    return mtnftc.simulate(sc), mtnftc.simulate(default_starter().with_options(t_final=5.0))


def test_assumption_1_along_the_trajectory(starter_runs):
    import numpy as np

    bad, good = starter_runs
    claim, held, detail = bad.claims()[-1]
    assert claim.startswith("Assumption 1 along the trajectory") and held is False
    in_mode_1 = bad["sigma"] == 1
    expected = np.min(1 + 0.1 * np.sin(bad["x1"][in_mode_1]))  # independent of the code
    assert expected < 1.005
    assert f"smallest h {expected:.4g} (h_{{1,1}} at t = " in detail and "q_m 1.005" in detail
    claim, held, detail = good.claims()[-1]
    assert held is True and "q_m 0.8" in detail


LEAVES_EARLY = ["controller.mu=[0.01,0.01,0.01]", "plant.x0=[0.5,0.1,0.1]", "funnel.xi_0=0.6"]


def test_fault_not_reached_is_said_so():
    res = mtnftc.simulate(mtnftc.load_scenario("paper-example-1", LEAVES_EARLY))
    assert res.status == "funnel_violated" and res.t_end < 15
    faults = [c for c in res.claims() if c[0].startswith("tracking through the fault")]
    assert len(faults) == 2
    for _, held, detail in faults:
        assert held is False
        assert detail == f"not reached: the run stopped at t = {res.t_end:.4g} s"
        assert "nan" not in detail


def test_claims_heading(starter_runs):
    from mtnftc.output import summary_text

    text = summary_text(starter_runs[1])
    assert "claims of Theorem 1:" in text and "of the paper" not in text
    paper = mtnftc.simulate(mtnftc.load_scenario("paper-example-2", ["simulation.t_final=1"]))
    assert "claims of the paper (Theorem 1):" in summary_text(paper)


# -- 5. startup: lazy imports -------------------------------------------------------------


@pytest.mark.parametrize("args", [["--help"], ["list"], ["init", "{tmp}/s.toml"]])
def test_light_commands_import_neither_sympy_nor_numpy(args, tmp_path):
    import subprocess
    import sys

    code = (
        "import sys\nfrom mtnftc.cli import main\n"
        f"status = main({[a.format(tmp=tmp_path) for a in args]!r})\n"
        "heavy = [m for m in ('numpy', 'scipy', 'numba', 'matplotlib') if m in sys.modules]\n"
        "print(status, heavy, 'sympy' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    status, rest = out.stdout.strip().splitlines()[-1].split(" ", 1)
    assert status == "0", out
    if args[0] == "init":  # init builds the starter scenario: SymPy, but no engine
        assert rest.startswith("[]") or rest.startswith("['numpy']"), rest
    else:
        assert rest == "[] False", rest


def test_public_names_are_importable_and_listed():
    import mtnftc as m

    assert set(m.__all__) == {"__version__", *m._LAZY}
    for name in m.__all__:
        assert getattr(m, name) is not None
    import mtnftc.simulation.simulate

    assert callable(m.simulate) and m.simulate.__name__ == "simulate"


@pytest.mark.parametrize(
    ("which", "expected"),
    [("none", set()), ("summary", {"overview.png"}), ("all", None)],
)
def test_run_figures_option(tmp_path, which, expected):
    from mtnftc.simulation.plotting import FIGURES

    out = tmp_path / "r"
    args = ["run", "paper-example-2", "--out", str(out), "--set", "simulation.t_final=2"]
    res = invoke(*args, "--figures", which)
    assert res.exit_code == 0, res.output
    pngs = {p.name for p in out.glob("*.png")}
    assert pngs == (expected if expected is not None else {f"{n}.png" for n in FIGURES})
    assert (out / "metrics.json").exists() and (out / "run.json").exists()


def test_run_figures_option_refuses_others():
    res = invoke("run", "paper-example-2", "--figures", "some")
    assert res.exit_code == 2 and "--figures" in res.stderr


# -- 6. results where scientists work ------------------------------------------------------


@pytest.fixture(scope="module")
def short_run():
    return mtnftc.simulate(mtnftc.load_scenario("paper-example-2", ["simulation.t_final=2"]))


def test_result_to_pandas(short_run):
    import numpy as np

    pd = pytest.importorskip("pandas")
    frame = short_run.to_pandas()
    assert isinstance(frame, pd.DataFrame)
    assert frame.index.name == "t" and list(frame.columns) == short_run.names
    np.testing.assert_array_equal(frame.index.to_numpy(), short_run.t)
    for name in ("gamma", "u1", "betahat", "sigma"):
        np.testing.assert_array_equal(frame[name].to_numpy(), short_run[name])


def test_result_to_xarray(short_run):
    import numpy as np

    xr = pytest.importorskip("xarray")
    ds = short_run.to_xarray()
    assert isinstance(ds, xr.Dataset) and set(ds.data_vars) == set(short_run.names)
    np.testing.assert_array_equal(ds["t"].to_numpy(), short_run.t)
    np.testing.assert_array_equal(ds["y"].to_numpy(), short_run["y"])
    assert ds.attrs["status"] == "completed" and ds.attrs["scenario"] == "paper-example-2"


def test_missing_pandas_is_one_clear_line(short_run, monkeypatch):
    import builtins

    real = builtins.__import__

    def no_pandas(name, *args, **kwargs):
        if name == "pandas":
            raise ImportError("No module named 'pandas'")
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_pandas)
    with pytest.raises(ImportError, match=r"needs pandas.*pip install 'mtnftc\[frames\]'"):
        short_run.to_pandas()


def test_batch_to_pandas_has_flat_columns():
    import numpy as np

    pytest.importorskip("pandas")
    from mtnftc.simulation._frames import batch_to_pandas
    from mtnftc.simulation.batch import BatchResult

    batch = BatchResult(
        metrics={
            "status": np.array(["completed", "invalid"]),
            "max_abs_input": np.array([[1.0, 2.0], [3.0, 4.0]]),
            "rms_tracking_error": np.array([0.1, np.nan]),
        },
        params={"switching.seed": np.array([1, 2])},
        engine="compiled (RK45)",
    )
    frame = batch_to_pandas(batch)
    assert list(frame.columns) == [
        "switching.seed",
        "status",
        "max_abs_input_1",
        "max_abs_input_2",
        "rms_tracking_error",
    ]
    assert frame["max_abs_input_2"].tolist() == [2.0, 4.0]
    assert frame["status"].tolist() == ["completed", "invalid"]
    if hasattr(BatchResult, "to_pandas"):  # once batch.py has the hook
        assert BatchResult.to_pandas(batch).equals(frame)


def test_html_and_repr(short_run):
    text = short_run._repr_html_()
    assert "paper-example-2" in text and "completed" in text and "claims of the paper" in text
    assert text.count("held: ") == len(short_run.claims())
    sc = mtnftc.load_scenario("paper-example-1")
    lines = repr(sc).splitlines()
    assert lines[0] == "Scenario('paper-example-1': n=3, p=2, s=2" and len(lines) > 5
    assert "q_m=0.8, mu=[15.0, 8.0, 5.0]" in repr(sc)
    assert "<pre>" in sc._repr_html_() and "[funnel]" in sc._repr_html_()
    weird = mtnftc.load_scenario("paper-example-1", ['name="<b>&"'])
    assert "&lt;b&gt;&amp;" in weird._repr_html_()


# -- 7. step_info ------------------------------------------------------------------------


class _FakeRun:
    """Just what step_info reads: t, the series, the funnel, the status."""

    def __init__(self, t, gamma, y_d, status="completed"):
        import types

        import numpy as np

        self.t = np.asarray(t, dtype=float)
        self._s = {"gamma": np.asarray(gamma, float), "y_d": np.asarray(y_d, float)}
        self._s["y"] = self._s["gamma"] + self._s["y_d"]
        funnel = types.SimpleNamespace(s_min=1.0, s_max=2.0, xi_inf=0.1)
        self.scenario = types.SimpleNamespace(funnel=funnel)
        self.status = status

    def __getitem__(self, name):
        return self._s[name]

    def tracking_signals(self):
        return self._s["y"], self._s["y_d"], self._s["gamma"]


def test_step_info_by_hand():
    from mtnftc.simulation.metrics import step_info

    # band: -0.1 <= gamma <= 0.2; outside until index 2 (gamma = -0.3), inside from t = 3
    run = _FakeRun([0, 1, 2, 3, 4], [1.0, 0.5, -0.3, 0.15, 0.0], [0.0, 1.0, 2.0, 1.0, 0.0])
    info = step_info(run)
    err, out = info["tracking_error"], info["output"]
    assert err["SettlingTime"] == 3.0 and err["SettlingBand"] == [-0.1, 0.2]
    assert err["Overshoot"] == pytest.approx(30.0)  # swings 0.3 past 0 from gamma(0) = 1
    assert (err["Peak"], err["PeakTime"]) == (1.0, 0.0)
    # y = [1, 1.5, 1.7, 1.15, 0]: max 1.7 against max y_d 2: no overshoot; peak 1.7 at t = 2
    assert out["Overshoot"] == 0.0 and (out["Peak"], out["PeakTime"]) == (1.7, 2.0)
    above = step_info(_FakeRun([0, 1, 2], [0.5, 0.5, 0.0], [0.0, 2.0, 2.0]))["output"]
    assert above["Overshoot"] == pytest.approx(25.0)  # y peaks at 2.5 against 2


def test_step_info_unsettled_and_partial():
    from mtnftc.simulation.metrics import step_info

    assert math.isnan(step_info(_FakeRun([0, 1], [0.5, 0.5], [0, 0]))["output"]["SettlingTime"])
    never_left = step_info(_FakeRun([0, 1], [0.05, -0.05], [0, 0]))["tracking_error"]
    assert never_left["SettlingTime"] == 0.0 and never_left["Overshoot"] == 100.0
    partial = _FakeRun([0, 1], [0.5, 0.0], [0, 0], status="funnel_violated")
    assert math.isnan(step_info(partial)["tracking_error"]["SettlingTime"])


def test_step_info_in_the_metrics(short_run):
    import numpy as np

    info = short_run.metrics["step_info"]["tracking_error"]
    gamma = np.abs(short_run["gamma"])
    assert info["Peak"] == gamma.max() and info["PeakTime"] == short_run.t[np.argmax(gamma)]
    assert json.loads(short_run.metrics_json())["step_info"]["output"]["Peak"] > 0
