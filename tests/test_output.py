"""The run folder: files, column order, provenance, refusal of a used folder, atomicity."""

from __future__ import annotations

import errno
import io
import json
import os
import stat
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import mtnftc
from mtnftc.output import (
    OutputFolderError,
    OutputWriteError,
    check_output_folder,
    run_info,
    summary_text,
    write_run,
)
from mtnftc.simulation.plotting import FIGURES

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

SHORT = ["simulation.t_final=3"]
# Small gains and an initial error near the funnel's edge: it leaves at about 1.45 s.
LEAVES_FUNNEL = ["controller.mu=[0.01,0.01,0.01]", "plant.x0=[0.5,0.1,0.1]", "funnel.xi_0=0.6"]
DATA_FILES = ("scenario.toml", "timeseries.csv", "metrics.json", "run.json", "summary.txt")


def snapshot(folder: Path) -> dict[str, bytes]:
    """Return every file of ``folder`` (name to content)."""
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def siblings(folder: Path) -> list[str]:
    """Return what lies beside ``folder`` in its parent (temporary folders left behind)."""
    return sorted(p.name for p in folder.parent.iterdir() if p.name != folder.name)


def fail_at_file_fsync(monkeypatch, k: int, exc: BaseException | None = None) -> list[int]:
    """Make the ``k``-th fsync of a regular file (1-based) fail, by default as a full disk."""
    real, calls = os.fsync, []

    def fsync(fd):
        if stat.S_ISREG(os.fstat(fd).st_mode):
            calls.append(fd)
            if len(calls) == k:
                raise exc if exc is not None else OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    return calls


@pytest.fixture(scope="module")
def result():
    return mtnftc.simulate(mtnftc.load_scenario("paper-example-1", SHORT))


@pytest.fixture(scope="module")
def partial():
    sc = mtnftc.load_scenario("paper-example-1", [*LEAVES_FUNNEL, "simulation.t_final=5"])
    return mtnftc.simulate(sc)


@pytest.fixture(scope="module")
def folder(result, tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "ex1"
    return write_run(result, out, command=["mtnftc", "run", "x"], overrides=SHORT)


def expected_columns(n: int, p: int) -> list[str]:
    return [
        "t",
        "y",
        "y_d",
        "gamma",
        "funnel_lower",
        "funnel_upper",
        "sigma",
        *[f"x{i}" for i in range(1, n + 1)],
        *[f"u{j}" for j in range(1, p + 1)],
        *[f"v{j}" for j in range(1, p + 1)],
        "v0",
        "v_F",
        *[f"z{i}" for i in range(1, n + 1)],
        *[f"betahat_{i}" for i in range(1, n + 1)],
        "betahat",
    ]


def test_every_file_written(folder):
    names = {p.name for p in folder.iterdir()}
    assert set(DATA_FILES) <= names
    assert {f"{name}.png" for name in FIGURES} <= names
    for name in FIGURES:
        assert (folder / f"{name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_no_temporary_files_left(folder):
    assert not [p.name for p in folder.iterdir() if p.name.startswith(".") or ".tmp" in p.name]


def test_csv_columns_in_order(folder, result):
    header = (folder / "timeseries.csv").read_text().splitlines()[0].split(",")
    expected = expected_columns(3, 2)
    assert header[: len(expected)] == expected
    rows = (folder / "timeseries.csv").read_text().splitlines()[1:]
    assert len(rows) == result.t.size


def test_metrics_json(folder, result):
    metrics = json.loads((folder / "metrics.json").read_text())
    assert metrics["status"] == "completed"
    assert metrics["t_end"] == pytest.approx(result.t_end)


def test_scenario_toml_is_the_resolved_scenario(folder, result):
    back = mtnftc.load_scenario(folder / "scenario.toml")
    assert back.simulation.t_final == 3.0
    assert mtnftc.scenario_to_toml(back) == mtnftc.scenario_to_toml(result.scenario)


def test_run_json_provenance(folder, result):
    info = json.loads((folder / "run.json").read_text())
    assert info["mtnftc_version"] == mtnftc.__version__
    assert info["engine"] == result.engine
    assert info["command"] == ["mtnftc", "run", "x"]
    assert info["overrides"] == SHORT
    assert info["seed"] is None
    assert info["partial"] is False
    for name in ("python", "numpy", "scipy"):
        assert info["versions"][name]
    assert info["timestamp"].endswith("+00:00")


def test_summary_txt_is_the_summary(folder, result):
    text = (folder / "summary.txt").read_text()
    assert text == summary_text(result)
    assert "status: completed, all" in text
    assert "[held]" in text


def test_random_switching_seed_recorded(result):
    sc = result.scenario
    switching = mtnftc.RandomSwitching(min_dwell=0.5, max_dwell=1.0, seed=42, s=2)
    sc = replace(sc, switching=switching).with_options(t_final=1.0)
    info = run_info(mtnftc.simulate(sc))
    assert info["seed"] == 42


def test_partial_run_is_marked(partial, tmp_path):
    assert partial.status == "funnel_violated"
    out = write_run(partial, tmp_path / "p")
    assert json.loads((out / "metrics.json").read_text())["status"] == "funnel_violated"
    assert json.loads((out / "run.json").read_text())["partial"] is True
    assert "status: PARTIAL: funnel_violated at t=" in (out / "summary.txt").read_text()
    assert (out / "funnel.png").exists()
    header = (out / "timeseries.csv").read_text().splitlines()[0].split(",")
    assert header[:7] == expected_columns(3, 2)[:7]


def test_existing_folder_refused_without_force(result, tmp_path):
    out = write_run(result, tmp_path / "used", figures=False)
    before = snapshot(out)
    with pytest.raises(OutputFolderError, match="not empty"):
        write_run(result, out, figures=False)
    assert snapshot(out) == before
    write_run(result, out, force=True, figures=False)
    assert set(snapshot(out)) == set(before)


def test_force_refuses_a_folder_with_other_files(result, tmp_path):
    out = tmp_path / "used"
    out.mkdir()
    (out / "keep.txt").write_text("old")
    with pytest.raises(OutputFolderError, match=r"not a run's \(keep.txt\)"):
        write_run(result, out, force=True, figures=False)
    assert [p.name for p in out.iterdir()] == ["keep.txt"]


def test_force_replaces_the_whole_folder(result, tmp_path):
    out = write_run(result, tmp_path / "r", fmt="svg")
    write_run(result, out, force=True, fmt="png")
    names = {p.name for p in out.iterdir()}
    assert names == set(DATA_FILES) | {f"{name}.png" for name in FIGURES}
    assert siblings(out) == []


def test_empty_existing_folder_accepted(tmp_path):
    (tmp_path / "empty").mkdir()
    assert check_output_folder(tmp_path / "empty") == tmp_path / "empty"


def test_folder_that_is_a_file_refused(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(OutputFolderError, match="not a folder"):
        check_output_folder(tmp_path / "f", force=True)
    with pytest.raises(OutputFolderError, match="cannot create"):
        check_output_folder(tmp_path / "f" / "sub")


def test_bad_format_writes_nothing(result, tmp_path):
    with pytest.raises(ValueError, match="format"):
        write_run(result, tmp_path / "x", fmt="jpg")
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("fmt", ["svg", "pdf"])
def test_other_formats(result, tmp_path, fmt):
    out = write_run(result, tmp_path / fmt, fmt=fmt)
    assert {f"{name}.{fmt}" for name in FIGURES} <= {p.name for p in out.iterdir()}


def test_failed_write_leaves_nothing(result, tmp_path, monkeypatch):
    fail_at_file_fsync(monkeypatch, 3)
    with pytest.raises(OutputWriteError) as info:
        write_run(result, tmp_path / "f", figures=False)
    assert (
        str(info.value) == f"cannot write {tmp_path / 'f'}/metrics.json: No space left on device"
    )
    assert info.value.errno == errno.ENOSPC
    assert list(tmp_path.iterdir()) == []


def test_scenario_toml_parses(folder):
    assert tomllib.loads((folder / "scenario.toml").read_text())["name"] == "paper-example-1"


# -- the folder appears whole or not at all ------------------------------------------------


@pytest.fixture
def quick_figures(monkeypatch):
    """Replace the figures by a tiny one (the files are still written, one per figure)."""
    from matplotlib.figure import Figure

    def tiny(result, name, **options):
        fig = Figure(figsize=(1, 1))
        fig.add_subplot().set_title(name)
        return fig

    monkeypatch.setattr("mtnftc.simulation.plotting.plot_figure", tiny)


N_WRITES = len(DATA_FILES) + len(FIGURES)


@pytest.mark.parametrize("failure", ["disk full", "interrupt"])
def test_failure_at_each_write_leaves_the_old_folder(
    result, partial, tmp_path, monkeypatch, quick_figures, failure
):
    out = write_run(partial, tmp_path / "run")
    before = snapshot(out)
    for k in range(1, N_WRITES + 1):
        with monkeypatch.context() as m:
            exc = KeyboardInterrupt() if failure == "interrupt" else None
            calls = fail_at_file_fsync(m, k, exc)
            with pytest.raises(OutputWriteError if exc is None else KeyboardInterrupt):
                write_run(result, out, force=True)
            assert len(calls) == k
        assert snapshot(out) == before, f"failure at write {k}"
        assert siblings(out) == [], f"failure at write {k}"
    # and with no failure, the new run replaces the old one as a whole
    with monkeypatch.context() as m:
        calls = fail_at_file_fsync(m, N_WRITES + 1)
        write_run(result, out, force=True)
        assert len(calls) == N_WRITES
    assert json.loads((out / "metrics.json").read_text())["status"] == "completed"
    assert siblings(out) == []


def test_new_folder_failure_leaves_no_folder(result, tmp_path, monkeypatch, quick_figures):
    for k in (1, N_WRITES):
        with monkeypatch.context() as m:
            fail_at_file_fsync(m, k)
            with pytest.raises(OutputWriteError):
                write_run(result, tmp_path / "a" / "b" / "run")
        assert list(tmp_path.iterdir()) == []  # the parents made for it are gone too


@pytest.mark.parametrize("exchange", [True, False])
def test_failed_replace_leaves_the_old_folder(result, tmp_path, monkeypatch, exchange):
    from mtnftc import output

    out = write_run(partial_like(result), tmp_path / "run", figures=False)
    before = snapshot(out)
    real_rename = os.rename

    def rename(src, dst):
        if Path(src).name.endswith(".partial"):
            raise OSError(errno.EXDEV, os.strerror(errno.EXDEV))
        return real_rename(src, dst)

    def exchange_fails(a, b):
        raise OSError(errno.EIO, os.strerror(errno.EIO), str(b))

    monkeypatch.setattr(output, "_exchange", exchange_fails if exchange else lambda a, b: False)
    monkeypatch.setattr(os, "rename", rename)
    with pytest.raises(OutputWriteError, match=f"cannot replace {out}: "):
        write_run(result, out, force=True, figures=False)
    assert snapshot(out) == before
    assert siblings(out) == []


def partial_like(result):
    """Return ``result`` with another metric, so that old and new folders differ."""
    from copy import copy

    other = copy(result)
    other.metrics = {**result.metrics, "control_energy": -1.0}
    return other


def test_replace_without_exchange(result, tmp_path, monkeypatch):
    from mtnftc import output

    out = write_run(partial_like(result), tmp_path / "run", figures=False)
    monkeypatch.setattr(output, "_exchange", lambda a, b: False)
    write_run(result, out, force=True, figures=False)
    assert json.loads((out / "metrics.json").read_text()) == json.loads(result.metrics_json())
    assert siblings(out) == []


def test_folder_permissions_are_those_of_mkdir(result, tmp_path):
    out = write_run(result, tmp_path / "run", figures=False)
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE(out.stat().st_mode) == 0o777 & ~mask
    assert stat.S_IMODE((out / "run.json").stat().st_mode) == 0o666 & ~mask


def test_csv_streamed_in_chunks_is_to_csv(result, tmp_path, monkeypatch):
    from mtnftc.simulation import result as result_module

    monkeypatch.setattr(result_module, "CSV_CHUNK", 7)
    buf = io.BytesIO()
    result_module.write_csv(result, buf)
    # the same text built whole, row by row, independently of the writer
    cols = ["t", *result.names]
    rows = np.column_stack([result[c] for c in cols])
    whole = "\n".join([",".join(cols), *(",".join(f"{x:.10g}" for x in r) for r in rows)])
    assert buf.getvalue() == (whole + "\n").encode("ascii")
    assert result.to_csv(tmp_path / "whole.csv").read_bytes() == buf.getvalue()


def test_dangling_symlink_refused(tmp_path):
    link = tmp_path / "link"
    link.symlink_to(tmp_path / "nowhere")
    with pytest.raises(OutputFolderError, match=r"symbolic link to .*nowhere, which does not"):
        check_output_folder(link, force=True)


def test_symlink_to_a_folder_writes_there(result, tmp_path):
    real = write_run(result, tmp_path / "real", figures=False)
    link = tmp_path / "link"
    link.symlink_to(real)
    write_run(result, link, force=True, figures=False)
    assert link.is_symlink() and (link / "run.json").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link", "real"]


@pytest.fixture
def small_filesystem(tmp_path):
    """A real 300 kB file system (tmpfs; needs the right to mount, else skipped)."""
    import subprocess

    mnt = tmp_path / "small"
    mnt.mkdir()
    cmd = ["mount", "-t", "tmpfs", "-o", "size=300k", "tmpfs", str(mnt)]
    try:
        done = subprocess.run(cmd, capture_output=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        pytest.skip("cannot mount a small file system here")
    if done.returncode != 0:
        pytest.skip("cannot mount a small file system here")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True, timeout=30)


def test_disk_full_on_a_real_small_filesystem(result, small_filesystem):
    out = write_run(result, small_filesystem / "run", figures=False)  # fits
    before = snapshot(out)
    with pytest.raises(OutputWriteError, match="No space left on device") as info:
        write_run(result, out, force=True, fmt="svg")  # the figures do not
    assert str(info.value).startswith(f"cannot write {out}/")
    assert snapshot(out) == before
    assert siblings(out) == []


def test_force_on_the_current_folder(result, tmp_path, monkeypatch):
    out = write_run(partial_like(result), tmp_path / "run", figures=False)
    monkeypatch.chdir(out)
    write_run(result, Path("."), force=True, figures=False)
    monkeypatch.chdir(tmp_path)
    assert json.loads((out / "metrics.json").read_text()) == json.loads(result.metrics_json())
    assert siblings(out) == []
