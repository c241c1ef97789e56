"""Reliability III (issue 22): signals, output paths and the report keep the promise.

One clear line and exit 2 for bad input, nothing half-written, no hang, no traceback,
nothing destroyed, an honest status, a Ctrl-C never lost.

================================== ================================== ================================== ================================================
case                               before                             now                                test
================================== ================================== ================================== ================================================
Ctrl-C in a batch's last (or only) every variant finished, none       that sub-batch's variants are      test_ctrl_c_in_the_last_sub_batch
sub-batch (simulate_many)          marked interrupted: the Ctrl-C was interrupted
                                   lost                               (BatchResult.interrupted)
Ctrl-C during a compiled call that SystemError, taken for a broken    KeyboardInterrupt (simulate),      test_a_ctrl_c_wrapped_by_numba_is_a_ctrl_c
calls back into Python             engine: simulate fell back to the  interrupted variants
                                   reference engine and ran again (a  (simulate_many)
                                   lost Ctrl-C, a long hang)
SIGINT mid-sweep (in the last      the sweep ran to its end, exit 0   exit 130, finished chunks kept,    test_signal_ends_the_command[sweep-SIGINT]
chunk)                                                                manifest interrupted
Ctrl-C in a tune generation's      the tune ran to its end, exit 0    exit 130, whole generations        test_ctrl_c_in_a_tune_generation
batch                                                                 written
SIGTERM mid-tune                   killed: nothing written            as a Ctrl-C: generations written,  test_signal_ends_the_command[tune-SIGTERM]
                                                                      exit 143
SIGINT mid-compare (compiled)      lost: the run started again in the the controllers run written,       test_signal_ends_the_command[compare-SIGINT]
                                   reference engine (minutes)         status interrupted, exit 130
Ctrl-C in a compare run (reference an interrupted row, the next       stops: the controllers run         test_compare_stops_at_an_interrupted_run
engine)                            controllers ran, exit 0            written, exit 130
Ctrl-C while the pid baseline is   half-tuned gains used, compare     KeyboardInterrupt (nothing ran)    test_pid_tuning_interrupted
tuned                              went on
Ctrl-C in sweep --boundary         variants not run counted as lost:  exit 130, no boundary.csv          test_ctrl_c_in_a_boundary_search
                                   a wrong table, exit 0
FIFO at init X --force, report     replaced by a regular file         refused, one line, exit 2, the     test_no_output_path_replaces_a_fifo
--out X, DIR/report.html,                                             FIFO kept
OUT/boundary.csv
FIFO at run, sweep, tune, compare, refused (already)                  refused, one line, exit 2          test_no_output_path_replaces_a_fifo
export --out
FIFO under a run file's name in a  removed with the folder            refused (not a run's file), kept   test_force_keeps_a_fifo_in_a_run_folder
run folder (run --force)
FIFO at any file mtnftc writes     replaced                           OSError naming the path, the FIFO  test_atomic_write_keeps_a_fifo
(sweep-plot figures...)                                               kept
sweep --resume with a FIFO         hung (the read blocked)            refused: not a sweep folder        test_resume_with_a_fifo_manifest_does_not_hang
manifest.json
a file made in tune --out while it deleted by the final swap, exit 0  refused before the swap, kept,     test_a_file_made_during_the_work_is_kept_tune
runs                                                                  exit 2
a file made in compare --out while deleted by the final swap, exit 0  refused before the swap, kept,     test_a_file_made_during_the_work_is_kept_compare
it runs                                                               exit 2
a file made in run --out while the deleted by the final swap          refused before the swap, kept,     test_a_file_made_during_the_work_is_kept_run
figures are drawn                                                     exit 2
compare --force over compare.json  the folder replaced, the file      refused (not a comparison's), kept test_compare_force_keeps_foreign_files
and a file of the user's           deleted
markup in a folder's files         t_end, t_final unescaped in the    every value escaped (each field of test_no_markup_reaches_the_report
(metrics.json t_end, t_final...)   page; compare.json controllers not each file the report reads)
                                   strings: a traceback
report --out RUN/metrics.json, or  replaced by the report             refused: not a report mtnftc       test_report_replaces_only_its_own_pages
a page of the user's                                                  wrote, exit 2
report --out an earlier report     replaced                           replaced (its generator tag, or an test_report_replaces_only_its_own_pages
                                                                      older report's last line)
report --out EXISTING_DIR          the error named the staging        DIR: is a folder, expected a file  test_report_into_a_folder_names_it
                                   temporary file                     name
init into a folder chmod 0o500     the error named the staging        names the user's path (skipped as  test_init_into_an_unwritable_folder
                                   temporary file                     root)
init at a name too long            the error named the staging        FILE: File name too long           test_init_errors_name_the_users_path
                                   temporary file
init at a 250-character name       failed: the temporary name was too written (the temporary name        test_init_errors_name_the_users_path
                                   long                               shortened)
a cache folder others can write to two lines: the warning, then the   one line, from the CLI and from    test_cache_warning_is_one_line
                                   line of mtnftc that asked          python -c
================================== ================================== ================================== ================================================
"""  # noqa: E501

from __future__ import annotations

import importlib
import json
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from click.testing import CliRunner

import mtnftc
from mtnftc._base.files import atomic_write_bytes
from mtnftc.cli import cli
from mtnftc.output import write_run
from mtnftc.simulation import batch
from mtnftc.studies.report import GENERATOR, report_html
from mtnftc.studies.sweep.study import SweepError

SRC = str(Path(mtnftc.__file__).resolve().parents[1])  # the tree under test, for subprocesses
WAIT = 300.0  # seconds: the longest a subprocess is waited for (a safety net, not a timing)
SHORT = ["simulation.t_final=2"]
MARK = "<xss onerror=alert(1)>"


def invoke(*args: str):
    return CliRunner().invoke(cli, [str(a) for a in args])


def assert_one_line_error(res, *fragments: str, code: int = 2) -> None:
    """One error line, the last on stderr (progress lines of sweep, tune, compare before it)."""
    assert res.exit_code == code, res.output
    lines = res.stderr.splitlines()
    errors = [line for line in lines if line.startswith("mtnftc: error: ")]
    assert len(errors) == 1 and lines[-1] == errors[0], res.stderr
    assert "Traceback" not in res.output
    for fragment in fragments:
        assert fragment in errors[0], errors[0]


def _env(**extra) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([SRC, env.get("PYTHONPATH", "")])
    env.update(extra)
    return env


def _fifo(path: Path) -> Path:
    os.mkfifo(path)
    return path


def _is_fifo(path: Path) -> bool:
    return stat.S_ISFIFO(os.lstat(path).st_mode)


# -- 1: a Ctrl-C is never lost ---------------------------------------------------------------


@pytest.mark.parametrize(("count", "kept"), [(5, 4), (2, 0)])  # the last of 3, the only one
def test_ctrl_c_in_the_last_sub_batch(monkeypatch, count_calls, count, kept):
    sc = mtnftc.load_scenario("paper-example-1", SHORT)
    monkeypatch.setattr(batch, "CHUNK", 2)
    fake = count_calls(stop_at=(count + 1) // 2)  # the last call
    res = mtnftc.simulate_many(sc, {"controller.mu[0]": np.linspace(3.0, 9.0, count)})
    assert fake.calls == (count + 1) // 2
    assert res.interrupted
    status = res["status"].tolist()
    assert status == ["completed"] * kept + ["interrupted"] * (count - kept)
    assert set(res["message"][kept:]) == {"interrupted by the user"}


def _interrupt_wrapped_by_numba() -> SystemError:
    """What a compiled call raises for a Ctrl-C seen while it called back into Python."""
    try:
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as exc:
            raise SystemError("_numba_unpickle returned a result with an exception set") from exc
    except SystemError as exc:
        return exc


def test_a_ctrl_c_wrapped_by_numba_is_a_ctrl_c(monkeypatch):
    """Not a failure of the compiled engine (which fell back to the reference engine)."""
    compiled = importlib.import_module("mtnftc.simulation.engines.compiled")
    real = compiled.driver()

    def run_one(*args):
        raise _interrupt_wrapped_by_numba()

    fake = SimpleNamespace(module=SimpleNamespace(run_one=run_one, run_many=run_one))
    monkeypatch.setattr(compiled, "driver", lambda: real)
    sc = mtnftc.load_scenario("paper-example-1", SHORT)
    mtnftc.simulate(sc, engine="compiled")  # loaded before the driver is replaced
    monkeypatch.setattr(compiled, "driver", lambda: fake)
    for engine in ("compiled", "auto"):
        with pytest.raises(KeyboardInterrupt):
            mtnftc.simulate(sc, engine=engine)
    monkeypatch.setattr(batch, "driver", lambda: fake)
    res = mtnftc.simulate_many(sc, {"controller.mu[0]": [3.0, 7.5]})
    assert res.interrupted and set(res["status"]) == {"interrupted"}


def test_an_uninterrupted_batch_is_not_interrupted():
    sc = mtnftc.load_scenario("paper-example-1", SHORT)
    res = mtnftc.simulate_many(sc, {"controller.mu[0]": [3.0, 7.5]})
    assert not res.interrupted and set(res["status"]) == {"completed"}


def _tune_spec(tmp_path: Path, sets: list[str], popsize: int, maxiter: int) -> Path:
    spec = tmp_path / "tune.toml"
    spec.write_text(
        f"""scenario = "paper-example-1"
set = {json.dumps(sets)}
objective = "control_energy"
constraints = ["funnel_kept"]
seed = 3
popsize = {popsize}
maxiter = {maxiter}
tol = 0.0

[[axis]]
path = "controller.mu[0]"
bounds = [2.5, 20.0]
""",
        encoding="utf-8",
    )
    return spec


def test_ctrl_c_in_a_tune_generation(tmp_path, count_calls):
    spec = _tune_spec(tmp_path, SHORT, popsize=6, maxiter=8)
    count_calls(stop_at=3)  # in a generation's batch (a single sub-batch)
    out = tmp_path / "out"
    res = invoke("tune", spec, "--out", out)
    assert res.exit_code == 130, res.output
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["status"] == "interrupted"
    rows = (out / "history.csv").read_text(encoding="utf-8").splitlines()[1:]
    assert rows and len(rows) % 6 == 0  # whole generations only
    assert summary["generations"] < 8


def test_ctrl_c_in_a_boundary_search(tmp_path, count_calls):
    spec = tmp_path / "sweep.toml"
    spec.write_text(
        'scenario = "paper-example-1"\nset = ["simulation.t_final=2"]\n\n'
        '[[axis]]\npath = "controller.mu[0]"\nvalues = [2.5, 20.0]\n',
        encoding="utf-8",
    )
    count_calls(stop_at=1)
    out = tmp_path / "b"
    res = invoke("sweep", spec, "--out", out, "--boundary", "controller.mu[0]")
    assert res.exit_code == 130, res.output
    assert "Traceback" not in res.output
    assert not (out / "boundary.csv").exists()


def test_compare_stops_at_an_interrupted_run(tmp_path, monkeypatch):
    """The reference engine returns a run cut by Ctrl-C as ``interrupted``: compare stops."""
    module = importlib.import_module("mtnftc.simulate")
    real, calls = module.simulate, []

    def second_interrupted(sc, **kwargs):
        result = real(sc, **kwargs)
        calls.append(sc.name)
        if len(calls) == 2:
            result.status = "interrupted"  # what the reference engine makes of a Ctrl-C
        return result

    monkeypatch.setattr(module, "simulate", second_interrupted)
    out = tmp_path / "cmp"
    res = invoke(
        "compare", "paper-example-1", *("--set", SHORT[0]),
        *("--controllers", "mtn-ftc,unaware,no-vF"), "--out", out,
    )  # fmt: skip
    assert res.exit_code == 130, res.output
    assert len(calls) == 2  # no-vF did not run
    summary = json.loads((out / "compare.json").read_text(encoding="utf-8"))
    assert summary["status"] == "interrupted"
    assert [r["controller"] for r in summary["rows"]] == ["mtn-ftc"]
    assert "interrupted: 1 of 3 controllers ran (mtn-ftc)" in res.stderr


def test_pid_tuning_interrupted(monkeypatch):
    tune_module = importlib.import_module("mtnftc.tune")
    half = SimpleNamespace(
        status="interrupted",
        feasible=True,
        evaluations=3,
        best_values={"controller.kp": 2.0, "controller.ki": 0.5, "controller.kd": 0.1},
    )
    monkeypatch.setattr(tune_module, "tune", lambda *a, **k: half)
    sc = mtnftc.load_scenario("paper-example-1", SHORT)
    with pytest.raises(KeyboardInterrupt):
        mtnftc.compare(sc, ["mtn-ftc", "pid"], timing=False)


# A chunk of 24 runs of 500 s takes about 1 s on 2 cores, the signal comes 0.2 s into
# the second (at 150 s a chunk took 0.2-0.4 s, and the second could end before it).
SWEEP_SPEC = """\
scenario = "paper-example-1"
set = ["simulation.t_final=500", "simulation.output_dt=0.1"]
chunk = 24

[[axis]]
path = "controller.mu[0]"
range = {start = 2.5, stop = 20.0, num = 48}
"""


def _sweep_job(tmp_path: Path) -> tuple[list[str], object]:
    spec = tmp_path / "sweep.toml"
    spec.write_text(SWEEP_SPEC, encoding="utf-8")
    out = tmp_path / "out"
    first = out / "results" / "part-000000.parquet"
    return ["sweep", str(spec), "--out", str(out)], lambda err: first.exists()


TUNE_GENERATIONS = 100


def _tune_job(tmp_path: Path) -> tuple[list[str], object]:
    sets = ["simulation.t_final=200", "simulation.output_dt=1"]
    # A generation takes some 30 ms: enough of them that the signal, 0.2-0.3 s after the
    # first, falls inside the search.
    spec = _tune_spec(tmp_path, sets, popsize=8, maxiter=TUNE_GENERATIONS)
    return ["tune", str(spec), "--out", str(tmp_path / "out")], (
        lambda err: "tune: generation 0/" in err
    )


def _compare_job(tmp_path: Path) -> tuple[list[str], object]:
    args = ["compare", "paper-example-1", "--set", "simulation.t_final=4"]
    args += ["--controllers", "mtn-ftc", "--out", str(tmp_path / "out")]
    for change in ("simulation.t_final=3000", "simulation.output_dt=2"):
        args += ["--variant", f"long:{change}"]  # a run long enough to be interrupted
    return args, lambda err: "compare: running long (2 of 2)" in err


def _check_sweep(out: Path) -> None:
    manifest = json.loads((out / "manifest.json").read_text(encoding="utf-8"))
    assert manifest["status"] == "interrupted" and manifest["done"] == 24
    assert sorted(p.name for p in (out / "results").iterdir()) == ["part-000000.parquet"]


def _check_tune(out: Path) -> None:
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["status"] == "interrupted" and summary["generations"] < TUNE_GENERATIONS
    rows = (out / "history.csv").read_text(encoding="utf-8").splitlines()[1:]
    assert rows and len(rows) % 8 == 0  # whole generations only
    assert (out / "convergence.png").stat().st_size > 0 and (out / "best.toml").is_file()


def _check_compare(out: Path) -> None:
    summary = json.loads((out / "compare.json").read_text(encoding="utf-8"))
    assert summary["status"] == "interrupted"
    assert [r["controller"] for r in summary["rows"]] == ["mtn-ftc"]


JOBS = {
    "sweep-SIGINT": (_sweep_job, signal.SIGINT, 130, _check_sweep),
    "tune-SIGTERM": (_tune_job, signal.SIGTERM, 143, _check_tune),
    "compare-SIGINT": (_compare_job, signal.SIGINT, 130, _check_compare),
}


@pytest.mark.slow
@pytest.mark.parametrize("case", list(JOBS))
def test_signal_ends_the_command(tmp_path, case, sigint_default):
    """A real signal once the work has started (a chunk written, a generation logged)."""
    job, sig, code, check = JOBS[case]
    args, started = job(tmp_path)
    err_path = tmp_path / "stderr.txt"
    with err_path.open("w") as err:
        proc = subprocess.Popen(
            [sys.executable, "-m", "mtnftc", *args],
            stdout=subprocess.PIPE,
            stderr=err,
            text=True,
            env=_env(),
            preexec_fn=sigint_default,
        )
        deadline = time.monotonic() + WAIT
        while not started(err_path.read_text()) and proc.poll() is None:
            assert time.monotonic() < deadline, "the command never started its work"
            time.sleep(0.05)
        time.sleep(0.2)  # into the compiled call that follows
        proc.send_signal(sig)
        proc.communicate(timeout=WAIT)
    stderr = err_path.read_text()
    assert proc.returncode == code, stderr
    assert "Traceback" not in stderr
    check(tmp_path / "out")


# -- 2: no output path replaces a FIFO (or a folder, a device) ------------------------------


def _spec_files(tmp_path: Path) -> dict:
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(
        'scenario = "paper-example-1"\nset = ["simulation.t_final=2"]\n\n'
        '[[axis]]\npath = "controller.mu[0]"\nvalues = [2.5, 20.0]\n',
        encoding="utf-8",
    )
    return {"sweep": sweep, "tune": _tune_spec(tmp_path, SHORT, popsize=6, maxiter=1)}


def _run_folder(tmp_path: Path) -> Path:
    res = mtnftc.simulate(mtnftc.load_scenario("paper-example-2", SHORT))
    return write_run(res, tmp_path / "run", figures="none")


OUTPUTS = {
    # name: (the FIFO's path below tmp_path, the command line, the message)
    "init --force": ("s.toml", lambda t, f, s: ["init", f, "--force"], "not a regular file"),
    "report --out": ("r.html", lambda t, f, s: ["report", _run_folder(t), "--out", f], "FIFO"),
    "report (default)": ("run/report.html", lambda t, f, s: ["report", t / "run"], "FIFO"),
    "sweep --boundary": (
        "b/boundary.csv",
        lambda t, f, s: ["sweep", s["sweep"], "--out", t / "b", "--boundary", "controller.mu[0]"],
        "not a regular file",
    ),
    "run --out": (
        "o",
        lambda t, f, s: ["run", "paper-example-2", "--set", SHORT[0], "--out", f],
        "not a folder",
    ),
    "sweep --out": ("o", lambda t, f, s: ["sweep", s["sweep"], "--out", f], "not a folder"),
    "tune --out": ("o", lambda t, f, s: ["tune", s["tune"], "--out", f], "not a folder"),
    "compare --out": (
        "o",
        lambda t, f, s: ["compare", "paper-example-2", "--controllers", "mtn-ftc", "--out", f],
        "not a folder",
    ),
    "export --out": (
        "o",
        lambda t, f, s: ["export", "paper-example-2", "--lang", "python", "--out", f],
        "not a folder",
    ),
}


@pytest.mark.parametrize("name", list(OUTPUTS))
def test_no_output_path_replaces_a_fifo(tmp_path, name):
    where, command, fragment = OUTPUTS[name]
    specs = _spec_files(tmp_path)
    if name == "report (default)":
        _run_folder(tmp_path)
    fifo = tmp_path / where
    fifo.parent.mkdir(exist_ok=True)
    _fifo(fifo)
    res = invoke(*command(tmp_path, fifo, specs))
    assert_one_line_error(res, str(fifo), fragment)
    assert _is_fifo(fifo)
    assert not [p for p in fifo.parent.iterdir() if p.name.startswith(".")]  # no temporary


def test_force_keeps_a_fifo_in_a_run_folder(tmp_path):
    folder = _run_folder(tmp_path)
    (folder / "summary.txt").unlink()
    _fifo(folder / "summary.txt")
    res = invoke("run", "paper-example-2", "--set", SHORT[0], "--out", folder, "--force")
    assert_one_line_error(res, "summary.txt", "not a run's")
    assert _is_fifo(folder / "summary.txt")


def test_atomic_write_keeps_a_fifo(tmp_path):
    fifo = _fifo(tmp_path / "metrics.png")
    with pytest.raises(OSError, match="not a regular file") as caught:
        atomic_write_bytes(fifo, b"data")
    assert caught.value.filename == str(fifo)
    assert _is_fifo(fifo) and sorted(p.name for p in tmp_path.iterdir()) == ["metrics.png"]
    with pytest.raises(IsADirectoryError, match="is a folder"):
        atomic_write_bytes(tmp_path, b"data")


class _TooSlow(BaseException):  # not an Exception: no handler of the library may take it
    pass


def _alarm(signum, frame):
    raise _TooSlow("hung")


def test_resume_with_a_fifo_manifest_does_not_hang(tmp_path):
    specs = _spec_files(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    _fifo(out / "manifest.json")
    previous = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(60)  # a hang fails the test instead of the suite
    try:
        res = invoke("sweep", specs["sweep"], "--out", out, "--resume")
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    assert_one_line_error(res, "not a sweep folder")
    assert _is_fifo(out / "manifest.json")


# -- 3: a file made in the output folder during the work is kept ----------------------------


def test_a_file_made_during_the_work_is_kept_tune(tmp_path, monkeypatch):
    tune_eval = importlib.import_module("mtnftc.studies.tune.evaluate")
    real = tune_eval.simulate_many
    out = tmp_path / "out"

    def and_a_note(*args, **kwargs):
        out.mkdir(exist_ok=True)
        (out / "notes.txt").write_text("mine")
        return real(*args, **kwargs)

    monkeypatch.setattr(tune_eval, "simulate_many", and_a_note)
    res = invoke("tune", _spec_files(tmp_path)["tune"], "--out", out)
    assert_one_line_error(res, str(out), "changed while the tune ran", "nothing written")
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
    assert (out / "notes.txt").read_text() == "mine"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_a_file_made_during_the_work_is_kept_compare(tmp_path, monkeypatch):
    compare_module = importlib.import_module("mtnftc.compare")
    real = compare_module.row_of
    out = tmp_path / "out"

    def and_a_note(*args, **kwargs):
        out.mkdir(exist_ok=True)
        (out / "notes.txt").write_text("mine")
        return real(*args, **kwargs)

    monkeypatch.setattr(compare_module, "row_of", and_a_note)
    args = ["paper-example-2", "--set", SHORT[0], "--controllers", "mtn-ftc", "--out", out]
    res = invoke("compare", *args)
    assert_one_line_error(res, str(out), "changed while the comparison ran")
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


def test_a_file_made_during_the_work_is_kept_run(tmp_path, monkeypatch):
    """While the figures are drawn: after the run's first check of its folder."""
    output = importlib.import_module("mtnftc.output")
    real = output._write_figures
    out = tmp_path / "out"

    def and_a_note(*args, **kwargs):
        out.mkdir(exist_ok=True)
        (out / "notes.txt").write_text("mine")
        return real(*args, **kwargs)

    monkeypatch.setattr(output, "_write_figures", and_a_note)
    res = invoke("run", "paper-example-2", "--set", SHORT[0], "--figures", "summary", "--out", out)
    assert_one_line_error(res, str(out), "changed while the run ran")
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


def test_compare_force_keeps_foreign_files(tmp_path):
    out = tmp_path / "out"
    args = ["paper-example-2", "--set", SHORT[0], "--controllers", "mtn-ftc", "--out", out]
    assert invoke("compare", *args).exit_code == 0
    (out / "notes.txt").write_text("mine")
    res = invoke("compare", *args, "--force")
    assert_one_line_error(res, "notes.txt", "not a comparison's")
    assert (out / "notes.txt").read_text() == "mine"
    (out / "notes.txt").unlink()
    assert invoke("compare", *args, "--force").exit_code == 0  # its own files: replaced


# -- 4: no markup from a folder's files reaches the report ----------------------------------


def _marked(value, counter: list):
    """Return ``value`` with every leaf replaced by a numbered markup string."""
    if isinstance(value, dict):
        out = {k: _marked(v, counter) for k, v in value.items()}
        counter.append(1)
        out[f"<xss key{len(counter)}>"] = f"<xss{len(counter)}>"
        return out
    if isinstance(value, list):
        return [_marked(v, counter) for v in value] or [f"<xss{len(counter)}>"]
    counter.append(1)
    return f"<xss{len(counter)} onerror=alert(1)>"


def _mark_json(path: Path) -> None:
    path.write_text(json.dumps(_marked(json.loads(path.read_text()), [])), encoding="utf-8")


def _mark_text(path: Path) -> None:
    path.write_text(f"{MARK}\n  [held] {MARK}\n  [FAILED] {MARK}\nstatus: {MARK}\n")


def _marked_run(tmp_path: Path) -> Path:
    folder = _run_folder(tmp_path)
    for name in ("metrics.json", "run.json"):
        _mark_json(folder / name)
    for name in ("summary.txt", "scenario.toml"):
        _mark_text(folder / name)
    (folder / "<xss fig>.svg").write_text("<svg/>")
    (folder / "<xss fig>.pdf").write_bytes(b"%PDF")
    return folder


def _marked_sweep(tmp_path: Path) -> Path:
    import pyarrow as pa
    import pyarrow.parquet as pq

    out = tmp_path / "sweep"
    mtnftc.sweep(_spec_files(tmp_path)["sweep"], out, progress=False, figures=False)
    part = out / "results" / "part-000000.parquet"
    table = pq.read_table(part)
    for name in ("status", "message", "engine"):
        marked = pa.array([f"<xss {name}>"] * table.num_rows, pa.string())
        table = table.set_column(table.schema.get_field_index(name), name, marked)
    pq.write_table(table, part)
    manifest = json.loads((out / "manifest.json").read_text())
    manifest["state"] = {"total": MARK}  # its counts are integers: checked when read
    (out / "manifest.json").write_text(json.dumps(manifest))
    for name in ("spec.toml", "scenario.toml"):
        _mark_text(out / name)
    for name in ("sensitivity.csv", "boundary.csv"):
        (out / name).write_text(f'"{MARK}",b\n1,"{MARK}"\n')
    (out / "figures").mkdir(exist_ok=True)
    (out / "figures" / "<xss fig>.png").write_bytes(b"\x89PNG")
    return out


def _marked_compare(tmp_path: Path) -> Path:
    out = tmp_path / "cmp"
    out.mkdir()
    (out / "compare.json").write_text(json.dumps({"scenario": MARK, "controllers": [MARK, 3]}))
    (out / "table.csv").write_text(f'controller,"{MARK}"\n"{MARK}",1\n')
    (out / "scenario-<xss label>.toml").write_text(MARK)
    (out / "tracking.png").write_bytes(b"\x89PNG")
    return out


@pytest.mark.parametrize("kind", ["run", "sweep", "compare"])
def test_no_markup_reaches_the_report(tmp_path, kind):
    if kind == "sweep":
        pytest.importorskip("pyarrow")
    folder = {"run": _marked_run, "sweep": _marked_sweep, "compare": _marked_compare}[kind](
        tmp_path
    )
    page = report_html(folder)
    assert "<xss" not in page
    assert page.count("&lt;xss") >= 5  # the marked fields are on the page, as text

    if kind == "run":  # t_end and t_final, the fields that reached the page unescaped
        metrics = json.loads((folder / "metrics.json").read_text())
        for key in ("t_end", "t_final"):
            assert metrics[key].replace("<", "&lt;").replace(">", "&gt;") in page


def test_a_manifest_count_that_is_not_a_number_is_refused(tmp_path):
    pytest.importorskip("pyarrow")
    folder = _marked_sweep(tmp_path)
    manifest = json.loads((folder / "manifest.json").read_text())
    manifest["variants"] = MARK
    (folder / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(SweepError, match=r"not a sweep manifest \(variants is '<xss"):
        report_html(folder)


# -- 5: the report replaces only its own pages ----------------------------------------------


def test_report_replaces_only_its_own_pages(tmp_path):
    folder = _run_folder(tmp_path)
    data = (folder / "metrics.json").read_bytes()
    res = invoke("report", folder, "--out", folder / "metrics.json")
    assert_one_line_error(res, "metrics.json", "not a report mtnftc wrote")
    assert (folder / "metrics.json").read_bytes() == data
    mine = tmp_path / "mine.html"
    mine.write_text("<!DOCTYPE html><html><body>my notes</body></html>")
    assert_one_line_error(invoke("report", folder, "--out", mine), "not a report mtnftc wrote")
    assert "my notes" in mine.read_text()
    # its own page is replaced: with its marker, or (older) its closing line
    page = tmp_path / "page.html"
    assert invoke("report", folder, "--out", page).exit_code == 0
    assert GENERATOR in page.read_text()
    assert invoke("report", folder, "--out", page).exit_code == 0
    page.write_text(page.read_text().replace(GENERATOR + "\n", ""))
    assert invoke("report", folder, "--out", page).exit_code == 0
    assert GENERATOR in page.read_text()
    assert invoke("report", folder).exit_code == 0  # folder/report.html, twice
    assert invoke("report", folder).exit_code == 0


# -- 6: messages name the user's path, not a staging file -----------------------------------


def test_report_into_a_folder_names_it(tmp_path):
    folder = _run_folder(tmp_path)
    target = tmp_path / "existing"
    target.mkdir()
    res = invoke("report", folder, "--out", target)
    assert_one_line_error(res, f"{target}: is a folder, expected a file name")
    assert list(target.iterdir()) == []


@pytest.mark.skipif(os.geteuid() == 0, reason="permissions do not bind root")
def test_init_into_an_unwritable_folder(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        res = invoke("init", locked / "s.toml")
    finally:
        locked.chmod(0o700)
    assert_one_line_error(res, str(locked))
    assert ".tmp" not in res.stderr


def test_init_errors_name_the_users_path(tmp_path):
    long = tmp_path / ("s" * 300)  # longer than a file name may be
    res = invoke("init", long)
    assert_one_line_error(res, f"{long}: File name too long")
    assert ".tmp" not in res.stderr
    fits = tmp_path / ("s" * 245 + ".toml")  # a valid name, too long with a temporary's suffix
    assert invoke("init", fits).exit_code == 0
    assert mtnftc.load_scenario(fits).n == 2


# -- 7: the cache warning is one line --------------------------------------------------------

CACHE_CHILD = "from mtnftc.simulation.engines._cache import cache_dir; cache_dir()"


@pytest.mark.parametrize("where", ["cli", "python"])
def test_cache_warning_is_one_line(tmp_path, where):
    cache = tmp_path / "shared"
    cache.mkdir()
    cache.chmod(0o777)
    command = ["-m", "mtnftc", "cache", "info"] if where == "cli" else ["-c", CACHE_CHILD]
    proc = subprocess.run(
        [sys.executable, *command],
        capture_output=True,
        text=True,
        timeout=WAIT,
        env=_env(MTNFTC_CACHE_DIR=str(cache), TMPDIR=str(tmp_path)),  # its fallback in tmp_path
    )
    assert proc.returncode == 0, proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert f"not using the cache folder {cache}: other users can write to it" in lines[0]
    start = "mtnftc: warning: not using" if where == "cli" else "<string>:1: CacheWarning: "
    assert lines[0].startswith(start)
