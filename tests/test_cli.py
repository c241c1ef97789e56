"""The command line: commands, exit statuses, one-line errors, nothing written on bad input."""

from __future__ import annotations

import errno
import json
import os
import random
import re
import shutil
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
# Small gains and an initial error near the funnel's edge: the error leaves the funnel at
# about 1.45 s (q_m = 100 did it before; Assumption 1, q_m <= h, now refuses that).
LEAVES_FUNNEL = [
    *("--set", "controller.mu=[0.01,0.01,0.01]"),
    *("--set", "plant.x0=[0.5,0.1,0.1]", "--set", "funnel.xi_0=0.6"),
]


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
    "too many output points": (
        ["run", "paper-example-1", "--set", "simulation.output_dt=1e-7"],
        "simulation.output_dt: t_final / output_dt = 5e+08 output points, more than 1e+06",
    ),
}


def test_output_points_bound_names_the_keys():
    from mtnftc.scenario.core import MAX_OUTPUT_POINTS

    args = ["--set", "simulation.t_final=1"]
    res = invoke("validate", "paper-example-1", *args, "--set", "simulation.output_dt=1e-7")
    assert_one_line_error(res, "raise simulation.output_dt or lower simulation.t_final")
    dt = 1 / MAX_OUTPUT_POINTS
    res = invoke("validate", "paper-example-1", *args, "--set", f"simulation.output_dt={dt}")
    assert res.exit_code == 0, res.output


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


def test_python_dash_m_runs_the_cli():
    ok = subprocess.run(
        [sys.executable, "-m", "mtnftc", "list"], capture_output=True, text=True, timeout=120
    )
    assert ok.returncode == 0 and "paper-example-2" in ok.stdout
    bad = subprocess.run(
        [sys.executable, "-m", "mtnftc", "validate", "no-such.toml"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert bad.returncode == 2 and "no-such.toml" in bad.stderr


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
    from mtnftc.simulation.engines.closed_loop import ClosedLoop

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

    monkeypatch.setattr("mtnftc.cli._app.simulate", warns)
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

    monkeypatch.setattr("mtnftc.cli._app.simulate", interrupted)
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
    assert res.stderr.splitlines()[-1] == (
        f"mtnftc: interrupted while writing {out}: nothing written (the folder is left as it was)"
    )
    assert list(tmp_path.iterdir()) == []


def test_engine_failure_is_one_line(tmp_path, monkeypatch):
    def unavailable(*args, **kwargs):
        raise mtnftc.SimulationError("the compiled engine is not available here")

    monkeypatch.setattr("mtnftc.cli._app.simulate", unavailable)
    res = invoke("run", "paper-example-2", "--out", str(tmp_path / "e"), "--engine", "compiled")
    assert_one_line_error(res, "compiled engine is not available")
    assert not (tmp_path / "e").exists()


def _run_and_interrupt(out: Path, delay: float, preexec) -> tuple[int, str, str]:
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
        preexec_fn=preexec,
    )
    time.sleep(delay)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    return proc.returncode, stdout, stderr


@pytest.mark.slow
def test_ctrl_c_in_a_subprocess(tmp_path, sigint_default):
    out = tmp_path / "sig"
    for delay in (3.0, 8.0):  # a busy machine may still be importing after the first delay
        code, stdout, stderr = _run_and_interrupt(out, delay, sigint_default)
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
    assert res.stdout.rstrip().endswith(f"mtnftc report {tmp_path / 'paper'}")


def test_a_long_compile_off_a_terminal_prints_a_line_at_least_every_10_s(capsys):
    """Off a terminal (a log, CI) the compile notice is the studies' progress line."""
    from mtnftc.cli import _app
    from mtnftc.studies.progress import LOG_EVERY

    with _app._compiling("x: compiling", live=False) as line:
        assert line.every == LOG_EVERY == 10.0
        line.tick(line.last_log + LOG_EVERY / 2)  # nothing yet
        line.tick(line.last_log + LOG_EVERY)  # 10 s without a line: one
        line.tick(line.last_log + LOG_EVERY)
    lines = capsys.readouterr().err.splitlines()
    assert lines[0] == "mtnftc: x: compiling (0m00s)", lines
    assert len(lines) == 4 and all(
        re.fullmatch(r"mtnftc: x: compiling \(\dm\d\ds\)", ln) for ln in lines[:3]
    )
    assert re.fullmatch(r"mtnftc: x: compiling: done in \d+\.\d s", lines[-1])


def test_a_compile_on_a_terminal_is_one_live_line(capsys):
    from mtnftc.cli import _app

    with pytest.raises(KeyboardInterrupt), _app._compiling("x: compiling", live=True):
        raise KeyboardInterrupt
    err = capsys.readouterr().err
    assert err.startswith("\r\x1b[2Kx: compiling (0m00s)") and err.endswith("\n")
    assert err.count("\n") == 1  # redrawn in place, ended once
    assert re.search(r"\r\x1b\[2Kx: compiling: stopped in \d+\.\d s\n$", err)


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


# -- failures while writing: one line naming the file, exit 6, the old folder kept ---------


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def _fail_fsync_of(monkeypatch, name: str, error: int) -> None:
    """Make the fsync of the file ``name`` fail with ``error``."""
    real = os.fsync

    def fsync(fd):
        if os.path.basename(os.readlink(f"/proc/self/fd/{fd}")) == name:
            raise OSError(error, os.strerror(error))
        return real(fd)

    monkeypatch.setattr(os, "fsync", fsync)


def assert_write_error(res, line: str) -> None:
    assert res.exit_code == 6, res.output
    assert res.stderr.splitlines() == [line]
    assert "Traceback" not in res.output and "Errno" not in res.output


@pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="needs /proc")
def test_disk_full_is_one_line_and_keeps_the_old_folder(tmp_path, monkeypatch, no_figures):
    out = tmp_path / "x"
    assert invoke("run", "paper-example-2", "--out", str(out), *SHORT).exit_code == 0
    before = _snapshot(out)
    _fail_fsync_of(monkeypatch, "metrics.json", errno.ENOSPC)
    res = invoke("run", "paper-example-2", "--out", str(out), "--force", "--set", "funnel.a=2")
    line = f"mtnftc: error: cannot write {out}/metrics.json: No space left on device"
    assert_write_error(res, line)
    assert _snapshot(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x"]


def test_permission_denied_is_one_line(tmp_path, monkeypatch, no_figures):
    def denied(*args, **kwargs):
        raise PermissionError(13, "Permission denied", str(tmp_path / ".x.abc.partial"))

    monkeypatch.setattr("tempfile.mkdtemp", denied)
    res = invoke("run", "paper-example-2", "--out", str(tmp_path / "x"), *SHORT)
    assert_write_error(res, f"mtnftc: error: cannot create {tmp_path / 'x'}: Permission denied")
    assert list(tmp_path.iterdir()) == []


def test_dangling_symlink_for_out(tmp_path):
    link = tmp_path / "link"
    link.symlink_to(tmp_path / "gone")
    res = invoke("run", "paper-example-2", "--out", str(link), "--force", *SHORT)
    assert_one_line_error(res, f"{link}: is a symbolic link to {tmp_path / 'gone'}")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link"]


def test_folder_made_unusable_during_the_run(tmp_path, monkeypatch, no_figures):
    real = mtnftc.simulate

    def meanwhile(sc, **kwargs):
        (tmp_path / "a").write_text("now a file")  # a component of --out becomes a file
        return real(sc, **kwargs)

    monkeypatch.setattr("mtnftc.cli._app.simulate", meanwhile)
    res = invoke("run", "paper-example-2", "--out", str(tmp_path / "a" / "b"), *SHORT)
    assert res.exit_code in (2, 6), res.output
    assert len(res.stderr.splitlines()) == 1 and str(tmp_path / "a") in res.stderr
    assert "Traceback" not in res.output and "Errno" not in res.output


def test_other_os_errors_name_the_file():
    from mtnftc.cli._app import _os_error_text

    exc = FileNotFoundError(2, "No such file or directory", "/x/y")
    assert _os_error_text(exc) == "/x/y: No such file or directory"
    assert _os_error_text(OSError(28, "No space left on device")) == "No space left on device"


@pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="needs /proc")
def test_reproduce_failure_keeps_each_run_folder(tmp_path, monkeypatch, no_figures):
    from mtnftc.cli import _app as cli_module
    from mtnftc.cli import runs as run_commands

    real_load = cli_module.load_scenario
    short = lambda name, overrides=(): real_load(name, ["simulation.t_final=1"])  # noqa: E731
    monkeypatch.setattr(cli_module, "load_scenario", short)
    assert invoke("reproduce", "--out", str(tmp_path)).exit_code == 0
    before = {name: _snapshot(tmp_path / name) for name in ("paper-example-1", "paper-example-2")}
    monkeypatch.setattr(
        cli_module, "load_scenario", lambda name, o=(): real_load(name, ["simulation.t_final=2"])
    )
    real_write = run_commands.write_run
    written = []

    def second_fails(result, folder, **kwargs):
        written.append(folder)
        if len(written) == 2:
            _fail_fsync_of(monkeypatch, "run.json", errno.ENOSPC)
        return real_write(result, folder, **kwargs)

    monkeypatch.setattr(run_commands, "write_run", second_fails)
    res = invoke("reproduce", "--out", str(tmp_path), "--force")
    ex2 = tmp_path / "paper-example-2"
    assert_write_error(res, f"mtnftc: error: cannot write {ex2}/run.json: No space left on device")
    assert _snapshot(ex2) == before["paper-example-2"]
    new1 = json.loads((tmp_path / "paper-example-1" / "metrics.json").read_text())
    assert new1["t_final"] == 2.0  # the first run was replaced, whole
    assert sorted(p.name for p in tmp_path.iterdir()) == ["paper-example-1", "paper-example-2"]


def _complete_run(folder: Path) -> dict:
    """Return a folder's metrics, checking that it is a whole run folder."""
    from mtnftc.output import DATA_FILES
    from mtnftc.simulation.plotting import FIGURES

    names = {p.name for p in folder.iterdir()}
    assert names == set(DATA_FILES) | {f"{name}.png" for name in FIGURES}, names
    assert json.loads((folder / "run.json").read_text())["partial"] is False
    return json.loads((folder / "metrics.json").read_text())


def _writing_began(parent: Path, out: Path, mtimes: dict[str, int]) -> bool:
    """Return whether a run has begun to write ``out`` (whichever way it writes)."""
    if any(p.name != out.name for p in parent.iterdir()):
        return True  # a temporary folder beside it
    try:
        return {p.name: p.stat().st_mtime_ns for p in out.iterdir()} != mtimes
    except OSError:
        return True


@pytest.mark.slow
def test_sigkill_while_writing_leaves_old_or_new(tmp_path):
    """Kill ``run --force`` at random moments once it writes: the old or the new folder."""
    out = tmp_path / "run"
    command = [sys.executable, "-m", "mtnftc.cli", "run", "paper-example-2", "--out", str(out)]
    command += ["--force", "--engine", "reference"]
    old = subprocess.run([*command, *SHORT], capture_output=True, timeout=300)
    assert old.returncode == 0, old.stderr
    rng = random.Random(12)
    outcomes = []
    for low, high in [(0, 0.3), (0.3, 1), (1, 2), (2, 4), (4, 8)]:
        before = _snapshot(out)
        mtimes = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
        t_final = f"{rng.uniform(1, 2):.3f}"  # every file of the new run differs from the old
        proc = subprocess.Popen(
            [*command, "--set", f"simulation.t_final={t_final}"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        deadline = time.monotonic() + 300
        while proc.poll() is None and time.monotonic() < deadline:
            if _writing_began(tmp_path, out, mtimes):
                break
            time.sleep(0.002)
        time.sleep(rng.uniform(low, high))
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=60)
        now = _snapshot(out)
        if now == before:
            outcomes.append("old")
        else:  # the whole new folder: complete, and not one file of the old one left
            assert _complete_run(out)["t_final"] == float(t_final)
            assert not [name for name in now if now[name] == before.get(name)]
            outcomes.append("new")
        for leftover in tmp_path.iterdir():  # a killed run may leave its temporary folder
            if leftover.name != "run":
                assert leftover.name.startswith(".run.") and leftover.name.endswith(".partial")
                shutil.rmtree(leftover)
    assert os.path.isdir(out), outcomes
