"""Time series of a sweep (``--save-series N``): values, resume, Dask, bad input.

The series of a variant must be the values of one ``mtnftc.simulate`` of that variant
at the sample times ``k * t_final / (N - 1)``; a resumed sweep's series must equal a
one-go sweep's.
"""

from __future__ import annotations

import importlib
import json
from pathlib import Path

import numpy as np
import pytest

pd = pytest.importorskip("pandas")
pytest.importorskip("pyarrow")

import mtnftc  # noqa: E402
from mtnftc.cli import main  # noqa: E402
from mtnftc.studies.sweep.study import SweepError  # noqa: E402

SWEEP_MODULE = importlib.import_module("mtnftc.studies.sweep.study")
SPEC = """\
scenario = "paper-example-1"
set = ["simulation.t_final=4.0"]
chunk = 3

[[axis]]
path = "actuators.faults[0].time"
values = [-1.0, 1.5, 3.0]

[[axis]]
path = "actuators.faults[0].w"
values = [0.4, 0.9]
"""
POINTS = 5  # sample times 0, 1, 2, 3, 4: the fault at 3.0 falls on one


@pytest.fixture(scope="module")
def spec(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("spec") / "series.toml"
    path.write_text(SPEC, encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def whole(spec, tmp_path_factory):
    out = tmp_path_factory.mktemp("whole") / "out"
    result = mtnftc.sweep(spec, out, save_series=POINTS, figures=False)
    assert result.status == "complete"
    return out


def _scenario(row, output_dt: float | None = None):
    sets = [
        "simulation.t_final=4.0",
        f"actuators.faults[0].time={float(row['actuators.faults[0].time'])!r}",
        f"actuators.faults[0].w={float(row['actuators.faults[0].w'])!r}",
    ]
    if output_dt is not None:
        sets.append(f"simulation.output_dt={output_dt!r}")
    return mtnftc.load_scenario("paper-example-1", sets)


def test_series_are_single_runs_at_the_sample_times(whole):
    rows = mtnftc.read_sweep(whole)
    series = mtnftc.read_sweep(whole, series=True)
    manifest = json.loads((whole / "manifest.json").read_text())
    assert manifest["series"] == {"points": POINTS}
    names = ["y", "y_d", "gamma", "funnel_lower", "funnel_upper", "margin", "u1", "u2", "v1", "v2"]
    assert list(series.columns) == ["variant", "t", *names]
    valid = rows[rows["status"] != "invalid"]
    assert sorted(set(series["variant"])) == valid["variant"].tolist() == [2, 3, 4, 5]
    for _, row in valid.iterrows():
        got = series[series["variant"] == row["variant"]]
        assert got["t"].tolist() == [0.0, 1.0, 2.0, 3.0, 4.0]
        # the same run with its output grid on the sample times: exactly its values there
        run = mtnftc.simulate(_scenario(row, 1.0), engine="compiled")
        # the default grid (output_dt = 0.01) holds these times too: the same trajectory
        fine = mtnftc.simulate(_scenario(row), engine="compiled")
        for t in (0.0, 1.0, 2.0, 3.0, 4.0):
            i = np.flatnonzero(run.t == t)[-1]  # after the jump where a fault falls on t
            j = np.flatnonzero(np.abs(fine.t - t) < 1e-12)[-1]
            sample = got[got["t"] == t].iloc[0]
            for name in names:
                assert sample[name] == run[name][i], (row["variant"], t, name)
                assert sample[name] == pytest.approx(fine[name][j], rel=1e-9, abs=1e-12)
    # at t = 3 the LoE fault of variants 4 and 5 has started: v1 = w u1 after the jump
    at3 = series[(series["t"] == 3.0) & series["variant"].isin([4, 5])]
    assert at3["v1"].to_numpy() == pytest.approx(np.array([0.4, 0.9]) * at3["u1"].to_numpy())


def test_reading_some_columns_gives_those_of_the_whole_table(whole):
    full = mtnftc.read_sweep(whole)
    some = mtnftc.read_sweep(whole, ["rms_tracking_error", "status", "funnel_kept"])
    assert list(some.columns) == ["variant", "rms_tracking_error", "status", "funnel_kept"]
    pd.testing.assert_frame_equal(some, full[list(some.columns)])
    assert full["variant"].tolist() == list(range(6))


def test_resumed_series_equal_one_go_series(spec, whole, tmp_path, monkeypatch):
    out = tmp_path / "out"
    real = SWEEP_MODULE.finish_chunk

    def stop_at_second(chunk, threads=None):
        if chunk.index == 1:
            raise KeyboardInterrupt
        return real(chunk, threads)

    monkeypatch.setattr(SWEEP_MODULE, "finish_chunk", stop_at_second)
    first = mtnftc.sweep(spec, out, save_series=POINTS, figures=False)
    assert (first.status, first.done) == ("interrupted", 3)
    assert sorted(p.name for p in (out / "series").iterdir()) == ["part-000000.parquet"]
    monkeypatch.setattr(SWEEP_MODULE, "finish_chunk", real)
    second = mtnftc.sweep(spec, out, resume=True, figures=False)  # series as it was started
    assert (second.status, second.skipped) == ("complete", 3)
    pd.testing.assert_frame_equal(second.series(), mtnftc.read_sweep(whole, series=True))
    assert list(second.series(["t", "y"]).columns) == ["variant", "t", "y"]


def test_local_cluster_series_equal_local_series(spec, whole, tmp_path):
    pytest.importorskip("distributed")
    result = mtnftc.sweep(spec, tmp_path / "out", workers=2, save_series=POINTS, figures=False)
    assert result.status == "complete"
    pd.testing.assert_frame_equal(
        mtnftc.read_sweep(tmp_path / "out", series=True), mtnftc.read_sweep(whole, series=True)
    )


def test_bad_series_requests_are_one_line_errors(spec, whole, tmp_path, capsys):
    out = tmp_path / "out"
    for bad in (1, 0, 10_001, 2.5, True):
        with pytest.raises(SweepError, match=r"^save_series: expected a number of points"):
            mtnftc.sweep(spec, out, save_series=bad)
    assert not out.exists()
    assert main(["sweep", str(spec), "--out", str(out), "--save-series", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "--save-series" in err and "1 is not in the range" in err
    assert not out.exists()
    # resuming with another number of points, or series for a sweep started without
    assert main(["sweep", str(spec), "--out", str(whole), "--resume", "--save-series", "7"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (
        f"mtnftc: error: {whole}: this sweep saves series of {POINTS} points: resume it with "
        f"--save-series {POINTS} or without the option"
    )
    plain = tmp_path / "plain"
    assert main(["sweep", str(spec), "--out", str(plain)]) == 0
    capsys.readouterr()
    assert main(["sweep", str(spec), "--out", str(plain), "--resume", "--save-series"]) == 2
    assert "started without --save-series" in capsys.readouterr().err
    with pytest.raises(SweepError, match="saved no time series"):
        mtnftc.read_sweep(plain, series=True)
    with pytest.raises(SweepError, match="has no column 'nope'"):
        mtnftc.read_sweep(plain, ["nope"])


def test_cli_save_series_without_a_number_takes_200_points(spec, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--out", str(out), "--save-series", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["status"] == "complete"
    series = mtnftc.read_sweep(out, series=True)
    assert series.groupby("variant").size().tolist() == [200] * 4
    assert series["t"].iloc[199] == 4.0 and series["t"].iloc[1] == 4.0 / 199
