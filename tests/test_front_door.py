"""Issue 11, the front door: reproduce twice, init, --set/--unset of tables, frames..."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

from mtnftc import cli as cli_module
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
