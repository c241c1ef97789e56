"""Running sweeps: rows against single runs, Ctrl-C and SIGKILL then --resume, Dask clusters.

The final table must be the same (same rows, same values but the compute time)
however the sweep ran: in one go on threads, interrupted and resumed, killed and
resumed, on a LocalCluster, or on a `dask scheduler` with two `dask worker` processes.
"""

from __future__ import annotations

import importlib
import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pd = pytest.importorskip("pandas")
pytest.importorskip("pyarrow")

import mtnftc  # noqa: E402
from mtnftc.cli import main  # noqa: E402

SWEEP_MODULE = importlib.import_module("mtnftc.studies.sweep.study")
SPEC = """\
scenario = "paper-example-1"
set = ["simulation.t_final=4.0"]
chunk = 5
seed = 11
monte_carlo = 2

[[axis]]
path = "actuators.faults[0].time"
values = [-1.0, 1.5, 3.0]

[[axis]]
path = "actuators.faults[0].w"
uniform = [0.2, 1.0]

[[axis]]
path = "controller.mtn.order"
values = [1, 2]
"""
WAIT = 90.0  # seconds: the longest any cluster or subprocess is waited for


@pytest.fixture(scope="module")
def spec(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("spec") / "sweep.toml"
    path.write_text(SPEC, encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def reference(spec, tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "out"
    result = mtnftc.sweep(spec, out)
    assert result.status == "complete"
    return result.to_pandas()


def _same(a, b) -> None:
    drop = ["compute_time"]
    pd.testing.assert_frame_equal(
        a.drop(columns=drop).reset_index(drop=True), b.drop(columns=drop).reset_index(drop=True)
    )


def test_rows_match_single_runs(reference):
    df = reference
    assert df["variant"].tolist() == list(range(12))
    invalid = df[df["actuators.faults[0].time"] < 0]
    assert (invalid["status"] == "invalid").all() and len(invalid) == 4
    assert invalid["message"].str.contains("actuators.faults[0].time", regex=False).all()
    ok = df[df["status"] == "completed"]
    assert len(ok) == 8 and ok["funnel_kept"].all()
    assert set(ok["engine"]) == {"compiled (RK45)"}
    row = ok.iloc[5]
    sets = [
        "simulation.t_final=4.0",
        f"actuators.faults[0].time={float(row['actuators.faults[0].time'])!r}",
        f"actuators.faults[0].w={float(row['actuators.faults[0].w'])!r}",
        f"controller.mtn.order={row['controller.mtn.order']}",
    ]
    m = mtnftc.simulate(mtnftc.load_scenario("paper-example-1", sets), engine="compiled").metrics
    for key in ("min_funnel_margin", "rms_tracking_error", "control_energy", "max_betahat"):
        assert row[key] == pytest.approx(m[key], rel=1e-9, nan_ok=True), key
    assert row["n_steps"] == m["n_steps"] and row["n_rhs"] == m["n_rhs"]
    assert [row["max_abs_input_1"], row["max_abs_input_2"]] == pytest.approx(
        m["max_abs_input"], rel=1e-9
    )
    peak = m["max_abs_tracking_error_after_fault"][f"{row['actuators.faults[0].time']:g}"]
    assert row["max_abs_tracking_error_after_fault_1"] == pytest.approx(peak, rel=1e-9)
    assert np.isnan(row["max_abs_tracking_error_after_fault_2"])  # at 15 s, after t_final
    # the w draws differ between the two repetitions of a point: each has its own seed
    assert df.loc[4, "actuators.faults[0].w"] != df.loc[6, "actuators.faults[0].w"]


def test_ctrl_c_between_chunks_then_resume(spec, reference, tmp_path, monkeypatch):
    out = tmp_path / "out"
    real = SWEEP_MODULE.finish_chunk

    def stop_at_second(chunk, threads=None):
        if chunk.index == 1:
            raise KeyboardInterrupt
        return real(chunk, threads)

    monkeypatch.setattr(SWEEP_MODULE, "finish_chunk", stop_at_second)
    first = mtnftc.sweep(spec, out)
    assert (first.status, first.done) == ("interrupted", 5)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["status"] == "interrupted" and manifest["done"] == 5
    assert len(mtnftc.read_sweep(out)) == 5  # a valid partial dataset
    monkeypatch.setattr(SWEEP_MODULE, "finish_chunk", real)
    second = mtnftc.sweep(spec, out, resume=True)
    assert (second.status, second.skipped, second.done) == ("complete", 5, 12)
    _same(second.to_pandas(), reference)


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(
        [str(Path(mtnftc.__file__).parents[1]), env.get("PYTHONPATH", "")]
    )
    return env


def test_sigkill_then_resume_gives_the_same_table(tmp_path):
    spec = tmp_path / "kill.toml"
    spec.write_text(
        SPEC.replace("chunk = 5", "chunk = 1").replace("t_final=4.0", "t_final=20.0"),
        encoding="utf-8",
    )
    whole = mtnftc.sweep(spec, tmp_path / "whole").to_pandas()
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "mtnftc.cli", "sweep", str(spec), "--out", str(out)]
    proc = subprocess.Popen(cmd, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + WAIT
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if len(list((out / "results").glob("part-*.parquet"))) >= 2:
                break
            time.sleep(0.005)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait(timeout=WAIT)
    parts = len(list((out / "results").glob("part-*.parquet")))
    assert 2 <= parts < 12, proc.stderr.read().decode()
    code = main(["sweep", str(spec), "--out", str(out), "--resume", "--json"])
    assert code == 0
    _same(mtnftc.read_sweep(out), whole)


def test_local_cluster_gives_the_same_table(spec, reference, tmp_path):
    pytest.importorskip("distributed")
    result = mtnftc.sweep(spec, tmp_path / "out", workers=2)
    assert result.status == "complete" and result.where == "LocalCluster(2 workers)"
    _same(result.to_pandas(), reference)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _dask(*args: str) -> list[str]:
    tool = shutil.which("dask")
    return [tool, *args] if tool else [sys.executable, "-m", "dask", *args]


def test_dask_scheduler_and_two_worker_processes(spec, reference, tmp_path):
    distributed = pytest.importorskip("distributed")
    address = f"tcp://127.0.0.1:{_free_port()}"
    port = address.rsplit(":", 1)[1]
    log = (tmp_path / "dask.log").open("wb")
    procs = [
        subprocess.Popen(
            _dask("scheduler", "--host", "127.0.0.1", "--port", port, "--no-dashboard"),
            env=_env(),
            stdout=log,
            stderr=log,
        )
    ]
    try:
        for _ in range(2):
            procs.append(
                subprocess.Popen(
                    _dask(
                        "worker",
                        address,
                        "--nthreads",
                        "1",
                        "--no-dashboard",
                        "--host",
                        "127.0.0.1",
                    ),
                    env=_env(),
                    stdout=log,
                    stderr=log,
                )
            )
        with distributed.Client(address, timeout=WAIT) as client:
            client.wait_for_workers(2, timeout=WAIT)
        result = mtnftc.sweep(spec, tmp_path / "out", scheduler=address)
        assert result.status == "complete" and result.where == address
        _same(result.to_pandas(), reference)
    finally:
        for proc in reversed(procs):
            proc.terminate()
        for proc in procs:
            try:
                proc.wait(timeout=WAIT / 3)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=WAIT / 3)
        log.close()


def test_cli_bad_input_writes_nothing(spec, tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(SPEC + '\n[[axis]]\npath = "switching.seed"\nvalues = [1]\n', encoding="utf-8")
    out = tmp_path / "out"
    assert main(["sweep", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.strip() == (
        f"mtnftc: error: {bad}: switching.seed: this scenario switches periodically; seeds "
        "exist for random switching"
    )
    assert not out.exists()
    assert main(["sweep", str(tmp_path / "none.toml"), "--out", str(out)]) == 2
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "2", "--scheduler", "x"]) == 2
    assert not out.exists()


def test_cli_json_refuses_a_used_folder_and_resumes_only_its_own_sweep(
    spec, reference, tmp_path, capsys
):
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["status"] == "complete" and summary["done"] == 12
    assert summary["statuses"] == {"completed": 8, "invalid": 4}
    assert main(["sweep", str(spec), "--out", str(out)]) == 2
    assert "use --resume" in capsys.readouterr().err
    other = tmp_path / "other.toml"
    other.write_text(SPEC.replace("seed = 11", "seed = 12"), encoding="utf-8")
    assert main(["sweep", str(other), "--out", str(out), "--resume"]) == 2
    assert "holds another sweep" in capsys.readouterr().err
    assert main(["sweep", str(spec), "--out", str(out), "--resume", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["skipped"] == 12
    _same(mtnftc.read_sweep(out), reference)
    assert (out / "spec.toml").read_text() == SPEC
    assert mtnftc.load_scenario(out / "scenario.toml").simulation.t_final == 4.0


def test_rich_progress_bar_on_a_terminal():
    console = pytest.importorskip("rich.console")
    from mtnftc.studies.sweep.progress import Progress

    buffer = io.StringIO()
    term = console.Console(file=buffer, force_terminal=True, width=120)
    tracker = Progress(40, 8, live=True, console=term)  # a resumed sweep: 8 already done
    tracker.update(12)
    tracker.close()
    text = buffer.getvalue()
    assert "\x1b[" in text  # drawn as on a terminal
    assert "20/40" in text and "variants/s" in text and "ETA" in text
    # the rate counts this session's variants only: 12, not 20
    assert tracker.rate == pytest.approx(12 / tracker.elapsed, rel=0.2)


def test_plain_progress_lines_when_not_a_terminal(caplog, capsys):
    from mtnftc.studies.sweep.progress import Progress

    caplog.set_level("INFO", logger="mtnftc.sweep")
    tracker = Progress(30, 0, live=False)
    tracker.update(7)  # before LOG_EVERY seconds: no record
    tracker.update(23)  # the last: a record
    tracker.close()
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 1 and lines[0].startswith("sweep: 30/30 variants (100.0 %), ")
    assert lines[0].endswith("ETA 0m00s")
    assert capsys.readouterr().err == ""  # nothing drawn


def test_rich_is_imported_only_for_a_live_bar():
    code = (
        "import sys; from mtnftc.cli import main; import mtnftc.studies.sweep.study; "
        "main(['sweep', '--help']); print('rich' in sys.modules)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], env=_env(), capture_output=True, text=True, timeout=WAIT
    )
    assert out.stdout.strip().splitlines()[-1] == "False", out.stderr
    assert "--save-series" in out.stdout
