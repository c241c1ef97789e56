"""The run folder: files, column order, provenance, refusal of a used folder, atomicity."""

from __future__ import annotations

import json
import os
import sys
from dataclasses import replace
from pathlib import Path

import pytest

import mtnftc
from mtnftc.output import (
    OutputFolderError,
    check_output_folder,
    run_info,
    summary_text,
    write_run,
)
from mtnftc.plotting import FIGURES

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

SHORT = ["simulation.t_final=3"]
LEAVES_FUNNEL = ["controller.mu=[0.01,0.01,0.01]", "controller.q_m=100"]
DATA_FILES = ("scenario.toml", "timeseries.csv", "metrics.json", "run.json", "summary.txt")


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
    out = tmp_path / "used"
    out.mkdir()
    (out / "keep.txt").write_text("old")
    with pytest.raises(OutputFolderError, match="not empty"):
        write_run(result, out, figures=False)
    assert [p.name for p in out.iterdir()] == ["keep.txt"]
    write_run(result, out, force=True, figures=False)
    assert (out / "metrics.json").exists() and (out / "keep.txt").read_text() == "old"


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


def test_failed_write_leaves_no_temporary_file(result, tmp_path, monkeypatch):
    calls = []
    real_replace = os.replace

    def flaky(src, dst):
        calls.append(dst)
        if len(calls) == 3:
            raise OSError("disk full")
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", flaky)
    with pytest.raises(OSError, match="disk full"):
        write_run(result, tmp_path / "f", figures=False)
    names = sorted(p.name for p in Path(tmp_path / "f").iterdir())
    assert names == ["scenario.toml", "timeseries.csv"]


def test_scenario_toml_parses(folder):
    assert tomllib.loads((folder / "scenario.toml").read_text())["name"] == "paper-example-1"
