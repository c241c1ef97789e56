"""The command line: commands, exit statuses, one-line errors, nothing written on bad input."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

import mtnftc
from mtnftc.cli import EPILOG, cli, folder_name, main

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

SHORT = ["--set", "simulation.t_final=3"]
LEAVES_FUNNEL = ["--set", "controller.mu=[0.01,0.01,0.01]", "--set", "controller.q_m=100"]


@pytest.fixture
def no_figures(monkeypatch):
    """Skip the figures (tested elsewhere) to keep the exit-status tests fast."""
    monkeypatch.setattr("mtnftc.output._write_figures", lambda *args: None)


def invoke(*args: str):
    return CliRunner().invoke(cli, list(args))


def assert_one_line_error(res, *fragments: str) -> None:
    assert res.exit_code == 2, res.output
    lines = res.stderr.splitlines()
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("mtnftc: error: ")
    assert "Traceback" not in res.output
    for fragment in fragments:
        assert fragment in lines[0]


# -- informational commands ----------------------------------------------------------------


def test_version():
    res = invoke("--version")
    assert res.exit_code == 0
    assert mtnftc.__version__ in res.stdout


def test_help_documents_exit_statuses():
    res = invoke("--help")
    assert res.exit_code == 0
    for text in ("funnel_violated", "diverged", "solver_failed", "130", "interrupted"):
        assert text in res.stdout
    assert "130" in EPILOG


def test_bare_command_prints_help():
    res = invoke()
    assert res.exit_code == 0
    assert "Commands:" in res.stdout


def test_list():
    res = invoke("list")
    assert res.exit_code == 0
    for name, _ in mtnftc.builtin_scenarios().items():
        line = next(ln for ln in res.stdout.splitlines() if ln.startswith(name + " "))
        assert mtnftc.load_scenario(name).description in line


def test_show_prints_toml_and_derived_table():
    res = invoke("show", "paper-example-2", "--set", "simulation.t_final=20")
    assert res.exit_code == 0
    data = tomllib.loads(res.stdout)  # the derived part is comments: it still parses
    assert data["simulation"]["t_final"] == 20.0
    rows = [ln.split()[1:] for ln in res.stdout.splitlines() if ln.startswith("#  ")]
    assert rows[0] == ["phase", "from", "t", "[s]", "mode", "h'_{n,k}", "locked", "sum"]
    table = [[float(x) for x in row] for row in rows[1:]]
    assert table == [[0, 0, 1, 4, 0], [0, 0, 2, 2, 0], [1, 15, 1, 1, -10], [1, 15, 2, 0.5, -5]]
    assert "breakpoints in (0, t_final = 20 s) [s]: 4, 8, 12, 15, 16" in res.stdout


def test_validate():
    res = invoke("validate", "paper-example-1")
    assert res.exit_code == 0
    assert res.stdout.strip() == "OK: paper-example-1 (n=3, p=2, s=2)"


def test_validate_a_file(tmp_path):
    path = tmp_path / "mine.toml"
    sc = mtnftc.load_scenario("paper-example-2", ["name=mine"])
    path.write_text(mtnftc.scenario_to_toml(sc))
    res = invoke("validate", str(path), "--set", "funnel.a=2")
    assert res.exit_code == 0
    assert res.stdout.strip() == "OK: mine (n=2, p=2, s=2)"


# -- bad input: exit 2, one line, nothing written ------------------------------------------


@pytest.fixture
def bad_file(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("name = [unclosed\n")
    return path


BAD_INPUTS = {
    "missing file": (["run", "no-such-scenario"], "no such file"),
    "unknown key": (["run", "paper-example-1", "--set", "funnel.bogus=1"], "unknown key 'bogus'"),
    "invalid --set": (["run", "paper-example-1", "--set", "garbage"], "expected KEY=VALUE"),
    "invalid value": (["run", "paper-example-1", "--set", "funnel.xi_0=-1"], "funnel.xi_0"),
    "bad index": (["run", "paper-example-1", "--set", "controller.mu[7]=1"], "index out of range"),
    "bad option": (["run", "paper-example-1", "--bogus"], "--bogus"),
    "bad format": (["run", "paper-example-1", "--format", "jpg"], "--format"),
    "bad engine": (["run", "paper-example-1", "--engine", "warp"], "--engine"),
    "no scenario": (["run"], "SCENARIO"),
    "no command": (["frobnicate"], "frobnicate"),
    "validate unknown key": (["validate", "paper-example-1", "--set", "x.y=1"], "unknown key"),
    "show bad set": (["show", "paper-example-1", "--set", "=1"], "KEY=VALUE"),
}


@pytest.mark.parametrize("case", list(BAD_INPUTS))
def test_bad_input(case, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    args, fragment = BAD_INPUTS[case]
    out = tmp_path / "out"
    extra = ["--out", str(out)] if args[0] == "run" and len(args) > 1 else []
    res = invoke(*args, *extra)
    assert_one_line_error(res, fragment)
    assert list(tmp_path.iterdir()) == []


def test_bad_file(bad_file, tmp_path):
    out = tmp_path / "out"
    res = invoke("run", str(bad_file), "--out", str(out))
    assert_one_line_error(res, "bad.toml", "invalid TOML")
    assert not out.exists()


def test_existing_folder_refused_without_force(tmp_path):
    out = tmp_path / "used"
    out.mkdir()
    (out / "old.txt").write_text("keep")
    res = invoke("run", "paper-example-1", "--out", str(out), *SHORT)
    assert_one_line_error(res, "not empty", "--force")
    assert [p.name for p in out.iterdir()] == ["old.txt"]


def test_output_folder_is_a_file(tmp_path):
    (tmp_path / "f").write_text("x")
    res = invoke("run", "paper-example-1", "--out", str(tmp_path / "f"), "--force", *SHORT)
    assert_one_line_error(res, "not a folder")


def test_subprocess_error_is_one_line(tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "mtnftc.cli",
            "run",
            "paper-example-1",
            "--set",
            "nope=1",
            "--out",
            str(tmp_path / "o"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith("mtnftc: error: ")
    assert proc.stdout == ""
    assert not (tmp_path / "o").exists()


def test_main_returns_the_status(capsys):
    assert main(["validate", "paper-example-1"]) == 0
    assert main(["validate", "nope"]) == 2
    assert capsys.readouterr().err.startswith("mtnftc: error: ")


# -- runs ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def completed_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "run"
    res = invoke("run", "paper-example-1", "--out", str(out), *SHORT)
    return res, out


def test_run_completed(completed_run):
    res, out = completed_run
    assert res.exit_code == 0, res.output
    assert "status: completed, all" in res.stdout
    assert "[held]" in res.stdout
    names = {p.name for p in out.iterdir()}
    assert {
        "timeseries.csv",
        "metrics.json",
        "scenario.toml",
        "run.json",
        "summary.txt",
        "tracking.png",
        "funnel.png",
        "inputs.png",
        "v_F.png",
        "states.png",
        "switching.png",
        "overview.png",
    } <= names
    assert not [n for n in names if n.startswith(".") or n.endswith(".tmp")]
    assert (out / "summary.txt").read_text() in res.stdout


def test_run_records_the_command_line(completed_run):
    _, out = completed_run
    info = json.loads((out / "run.json").read_text())
    assert info["command"] == ["mtnftc", "run", "paper-example-1", "--out", str(out), *SHORT]
    assert info["overrides"] == ["simulation.t_final=3"]


def test_run_csv_columns(completed_run):
    _, out = completed_run
    header = (out / "timeseries.csv").read_text().splitlines()[0].split(",")
    assert header[:22] == [
        "t",
        "y",
        "y_d",
        "gamma",
        "funnel_lower",
        "funnel_upper",
        "sigma",
        "x1",
        "x2",
        "x3",
        "u1",
        "u2",
        "v1",
        "v2",
        "v0",
        "v_F",
        "z1",
        "z2",
        "z3",
        "betahat_1",
        "betahat_2",
        "betahat_3",
    ]
    assert header[22] == "betahat"


def test_run_force_format_engine(completed_run):
    _, out = completed_run
    res = invoke(
        "run",
        "paper-example-1",
        "--out",
        str(out),
        "--force",
        "--format",
        "svg",
        "--engine",
        "reference",
        "--set",
        "simulation.t_final=1",
    )
    assert res.exit_code == 0, res.output
    assert (out / "funnel.svg").exists()
    assert not (out / "funnel.png").exists()  # the earlier run's figures are not left behind
    assert json.loads((out / "metrics.json").read_text())["t_final"] == 1.0


def test_run_default_folder(tmp_path, monkeypatch, no_figures):
    monkeypatch.chdir(tmp_path)
    res = invoke("run", "paper-example-2", "--set", "simulation.t_final=1")
    assert res.exit_code == 0, res.output
    assert (tmp_path / "mtnftc-output" / "paper-example-2" / "metrics.json").exists()


def test_run_leaving_the_funnel(tmp_path):
    out = tmp_path / "v"
    res = invoke(
        "run",
        "paper-example-1",
        "--out",
        str(out),
        *LEAVES_FUNNEL,
        "--set",
        "simulation.t_final=5",
    )
    assert res.exit_code == 3, res.output
    assert "status: PARTIAL: funnel_violated at t=" in res.stdout
    assert "at the stop: gamma" in res.stdout
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"] == "funnel_violated"
    assert metrics["t_end"] < 5
    assert json.loads((out / "run.json").read_text())["partial"] is True
    assert "PARTIAL" in (out / "summary.txt").read_text()
    assert (out / "overview.png").exists() and (out / "timeseries.csv").exists()


@pytest.mark.parametrize(
    ("setting", "status", "code"),
    [
        ("simulation.divergence_bound=0.5", "diverged", 4),
        ("simulation.max_steps=20", "solver_failed", 5),
    ],
)
def test_run_exit_status_of_incomplete_runs(tmp_path, setting, status, code, no_figures):
    out = tmp_path / "r"
    res = invoke("run", "paper-example-2", "--out", str(out), "--set", setting)
    assert res.exit_code == code, res.output
    assert json.loads((out / "metrics.json").read_text())["status"] == status


def test_claim_failed_exit_1(tmp_path, monkeypatch, no_figures):
    def failing(result):
        return [("a claim", False, "made up")]

    monkeypatch.setattr(mtnftc.SimulationResult, "claims", failing)
    res = invoke(
        "run", "paper-example-2", "--out", str(tmp_path / "c"), "--set", "simulation.t_final=1"
    )
    assert res.exit_code == 1, res.output
    assert "[FAILED] a claim" in res.stdout


def test_interrupted_run_writes_partial_results(tmp_path, monkeypatch):
    from mtnftc.closed_loop import ClosedLoop

    real_rhs = ClosedLoop.rhs

    def rhs(self, t, y, seg):
        if t > 0.5:
            raise KeyboardInterrupt
        return real_rhs(self, t, y, seg)

    monkeypatch.setattr(ClosedLoop, "rhs", rhs)
    out = tmp_path / "i"
    res = invoke("run", "paper-example-1", "--out", str(out), "--engine", "reference", *SHORT)
    assert res.exit_code == 130, res.output
    assert json.loads((out / "metrics.json").read_text())["status"] == "interrupted"
    assert "PARTIAL: interrupted" in res.stdout
    assert (out / "funnel.png").exists()


def test_engine_warnings_are_one_line_each(tmp_path, monkeypatch, no_figures):
    import warnings

    real = mtnftc.simulate

    def warns(sc, **kwargs):
        for _ in range(3):
            warnings.warn(
                "falling back to the reference engine:\n numba missing", UserWarning, stacklevel=2
            )
        return real(sc, engine="reference")

    monkeypatch.setattr("mtnftc.cli.simulate", warns)
    res = invoke(
        "run", "paper-example-2", "--out", str(tmp_path / "w"), "--set", "simulation.t_final=1"
    )
    assert res.exit_code == 0, res.output
    assert res.stderr.splitlines() == [
        "mtnftc: warning: falling back to the reference engine: numba missing"
    ]


def test_interrupt_outside_the_engine(tmp_path, monkeypatch):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr("mtnftc.cli.simulate", interrupted)
    res = invoke("run", "paper-example-1", "--out", str(tmp_path / "i"), *SHORT)
    assert res.exit_code == 130
    assert res.stderr.splitlines()[-1] == (
        "mtnftc: interrupted paper-example-1: before the run produced any result (nothing written)"
    )
    assert not (tmp_path / "i").exists()


def test_interrupt_while_writing(tmp_path, monkeypatch):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr("mtnftc.output._write_figures", interrupted)
    out = tmp_path / "w"
    res = invoke("run", "paper-example-2", "--out", str(out), "--set", "simulation.t_final=1")
    assert res.exit_code == 130
    assert "while writing" in res.stderr and "incomplete" in res.stderr
    assert not [p.name for p in out.iterdir() if p.name.endswith(".tmp")]


def test_engine_failure_is_one_line(tmp_path, monkeypatch):
    def unavailable(*args, **kwargs):
        raise mtnftc.SimulationError("the compiled engine is not available here")

    monkeypatch.setattr("mtnftc.cli.simulate", unavailable)
    res = invoke("run", "paper-example-2", "--out", str(tmp_path / "e"), "--engine", "compiled")
    assert_one_line_error(res, "compiled engine is not available")
    assert not (tmp_path / "e").exists()


def _run_and_interrupt(out: Path, delay: float) -> tuple[int, str, str]:
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "mtnftc.cli",
            "run",
            "paper-example-1",
            "--out",
            str(out),
            "--force",
            "--engine",
            "reference",
            "--set",
            "simulation.t_final=2000",
            "--set",
            "simulation.output_dt=0.1",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    time.sleep(delay)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    return proc.returncode, stdout, stderr


@pytest.mark.slow
def test_ctrl_c_in_a_subprocess(tmp_path):
    out = tmp_path / "sig"
    for delay in (3.0, 8.0):  # a busy machine may still be importing after the first delay
        code, stdout, stderr = _run_and_interrupt(out, delay)
        if "PARTIAL: interrupted" in stdout:
            break
    assert code == 130, stderr
    assert "PARTIAL: interrupted" in stdout
    assert json.loads((out / "metrics.json").read_text())["status"] == "interrupted"
    assert (out / "overview.png").exists()


# -- reproduce -----------------------------------------------------------------------------


def test_reproduce_refuses_a_used_folder_before_running(tmp_path):
    used = tmp_path / "paper-example-2"
    used.mkdir()
    (used / "x").write_text("")
    res = invoke("reproduce", "--out", str(tmp_path))
    assert_one_line_error(res, "paper-example-2", "not empty")
    assert not (tmp_path / "paper-example-1").exists()


@pytest.mark.slow
def test_reproduce(tmp_path):
    res = invoke("reproduce", "--out", str(tmp_path / "paper"))
    assert res.exit_code == 0, res.output
    for name in ("paper-example-1", "paper-example-2"):
        folder = tmp_path / "paper" / name
        metrics = json.loads((folder / "metrics.json").read_text())
        assert metrics["status"] == "completed" and metrics["t_end"] == 50.0
        assert (folder / "overview.png").exists()
        assert f"{name}: n=" in res.stdout
    assert res.stdout.count("status: completed, all") == 2


def test_paths_are_strings_or_paths(tmp_path, no_figures):
    res = invoke(
        "run",
        str(Path(mtnftc.builtin_scenarios()["paper-example-2"])),
        "--out",
        str(tmp_path / "p"),
        "--set",
        "simulation.t_final=1",
    )
    assert res.exit_code == 0, res.output


@pytest.mark.parametrize(
    ("name", "expected"),
    [
        ("paper-example-1", "paper-example-1"),
        ("../../etc", "_.._etc"),
        ("a/b c", "a_b_c"),
        ("..", "scenario"),
    ],
)
def test_folder_name_is_safe(name, expected):
    assert folder_name(name) == expected


def test_default_folder_uses_a_safe_name(tmp_path, monkeypatch, no_figures):
    monkeypatch.chdir(tmp_path)
    res = invoke(
        "run", "paper-example-2", "--set", "name=../escape", "--set", "simulation.t_final=1"
    )
    assert res.exit_code == 0, res.output
    assert (tmp_path / "mtnftc-output" / "_escape" / "metrics.json").exists()
    assert not (tmp_path / "escape").exists()
