"""Results as data: one flattening of the peaks after the faults, pandas and xarray, names.

The batch's frames (``BatchResult.to_pandas``, ``to_xarray``), the sweep's table and the
tune's metrics flatten ``max_abs_tracking_error_after_fault`` (a dict by fault time) with
one function, by the fault's index; a run's integer series are integers in a frame; and
every metric key a run, a batch or a sweep writes has a readable name and a unit.
"""

from __future__ import annotations

import builtins
import json
import math

import numpy as np
import pytest

import mtnftc
from mtnftc.scenario.files import scenario_from_dict, scenario_to_dict
from mtnftc.simulation.metrics import (
    AFTER_EXTERNAL_FAULT,
    AFTER_FAULT,
    METRIC_NAMES,
    after_fault_columns,
    metric_name,
)

# Example 1 over 4 s: fault 0 at 1.0 or 2.5 s, fault 1 at 3.0 s or past t_final (8 s);
# the third variant is invalid (mu < 0), the fourth has both faults at 3 s.
PARAMS = {
    "actuators.faults[0].time": [1.0, 2.5, 1.5, 3.0],
    "actuators.faults[1].time": [3.0, 8.0, 3.0, 3.0],
    "controller.mu[0]": [15.0, 12.5, -1.0, 15.0],
}


@pytest.fixture(scope="module")
def batch():
    sc = mtnftc.load_scenario("paper-example-1").with_options(t_final=4.0)
    return mtnftc.simulate_many(sc, PARAMS, threads=2)


def test_batch_knows_each_variant_fault_times(batch):
    times = batch["fault_time"]
    expected = np.array([PARAMS["actuators.faults[0].time"], PARAMS["actuators.faults[1].time"]])
    np.testing.assert_array_equal(times[[0, 1, 3]], expected.T[[0, 1, 3]])
    assert np.isnan(times[2]).all()  # not built: invalid
    np.testing.assert_array_equal(batch["external_fault_time"], [25.0, 25.0, np.nan, 25.0])
    assert list(batch["status"]) == ["completed", "completed", "invalid", "completed"]


def test_to_pandas_flattens_by_fault_index(batch):
    pytest.importorskip("pandas")
    frame = batch.to_pandas()
    windows = batch[AFTER_FAULT]
    assert AFTER_FAULT not in frame.columns  # no column of dicts
    after = [f"{AFTER_FAULT}_1", f"{AFTER_FAULT}_2"]
    assert after[0] in frame and after[1] in frame
    assert frame[after[0]].dtype == float and frame[after[1]].dtype == float
    # variant 0: each fault its own window; both read from the batch's dict by time
    assert frame[after[0]][0] == windows[0]["1"] and frame[after[1]][0] == windows[0]["3"]
    assert frame[after[0]][1] == windows[1]["2.5"]
    assert math.isnan(frame[after[1]][1])  # the fault at 8 s is past t_final (4 s)
    assert frame.loc[2, after].isna().all()  # invalid: no metrics
    assert frame[after[0]][3] == frame[after[1]][3] == windows[3]["3"]  # one time, one window
    assert math.isnan(frame[AFTER_EXTERNAL_FAULT][0])  # at 25 s
    assert frame["fault_time_1"].tolist()[:2] == [1.0, 2.5]
    assert frame["fault_time_2"].tolist()[:2] == [3.0, 8.0]
    assert frame["external_fault_time"][0] == 25.0


def test_one_flattening_of_the_peaks_after_the_faults():
    windows = [{"1.5": 0.25, "7": 0.75}, {}, {"2": 0.125}]
    times = np.array([[1.5, 7.0], [1.5, np.nan], [2.0, 9.0]])
    flat = after_fault_columns(windows, times, np.array([7.0, np.nan, 4.0]))
    assert list(flat) == [f"{AFTER_FAULT}_1", f"{AFTER_FAULT}_2", AFTER_EXTERNAL_FAULT]
    np.testing.assert_array_equal(flat[f"{AFTER_FAULT}_1"], [0.25, np.nan, 0.125])
    np.testing.assert_array_equal(flat[f"{AFTER_FAULT}_2"], [0.75, np.nan, np.nan])
    np.testing.assert_array_equal(flat[AFTER_EXTERNAL_FAULT], [0.75, np.nan, np.nan])
    assert list(after_fault_columns([{}], np.empty((1, 0)))) == []
    none = after_fault_columns([None, {"1": 0.5}], np.array([[1.0], [1.0]]))  # a part not run
    np.testing.assert_array_equal(none[f"{AFTER_FAULT}_1"], [np.nan, 0.5])


def test_to_xarray_has_a_variant_dimension(batch):
    xr = pytest.importorskip("xarray")
    ds = batch.to_xarray()
    assert isinstance(ds, xr.Dataset) and dict(ds.sizes) == {"variant": 4}
    np.testing.assert_array_equal(ds["variant"].to_numpy(), np.arange(4))
    for path, values in PARAMS.items():  # the parameters: coordinates
        assert path in ds.coords
        np.testing.assert_array_equal(ds[path].to_numpy(), values)
    for name in ("fault_time_1", "fault_time_2", "external_fault_time"):
        assert name in ds.coords
    frame = batch.to_pandas()
    for name in ("min_funnel_margin", f"{AFTER_FAULT}_1", f"{AFTER_FAULT}_2", "max_abs_input_2"):
        assert name in ds.data_vars
        np.testing.assert_array_equal(ds[name].to_numpy(), frame[name].to_numpy())
    assert ds["n_steps"].dtype == np.int64 and ds["funnel_kept"].dtype == bool
    assert list(ds["status"].to_numpy()) == list(batch["status"])
    assert ds.attrs["engine"] == batch.engine


def test_to_xarray_missing_is_one_clear_line(batch, monkeypatch):
    real = builtins.__import__

    def no_xarray(name, *args, **kwargs):
        if name == "xarray":
            raise ImportError("no xarray here")
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_xarray)
    with pytest.raises(ImportError, match=r"needs xarray.*pip install 'mtnftc\[frames\]'"):
        batch.to_xarray()


def test_sweep_table_and_batch_flatten_alike(tmp_path, batch):
    """A sweep's table keeps its column names, and its values are the batch's frame's."""
    pytest.importorskip("pyarrow")
    spec = tmp_path / "sweep.toml"
    spec.write_text(
        'scenario = "paper-example-1"\nset = ["simulation.t_final=4.0"]\nchunk = 4\n'
        '[[axis]]\npath = "actuators.faults[0].time"\nvalues = [1.0, 2.5]\n'
        '[[axis]]\npath = "actuators.faults[1].time"\nvalues = [3.0, 8.0]\n',
        encoding="utf-8",
    )
    table = mtnftc.sweep(spec, tmp_path / "out").to_pandas().sort_values("variant")
    names = [f"{AFTER_FAULT}_1", f"{AFTER_FAULT}_2", "max_abs_tracking_error_after_external_fault"]
    assert all(name in table.columns for name in names)
    assert not any(c.startswith("fault_time") for c in table.columns)  # unchanged columns
    sc = mtnftc.load_scenario("paper-example-1").with_options(t_final=4.0)
    params = {
        p: table[p].to_numpy() for p in ("actuators.faults[0].time", "actuators.faults[1].time")
    }
    frame = mtnftc.simulate_many(sc, params).to_pandas()
    for name in names:
        np.testing.assert_array_equal(table[name].to_numpy(), frame[name].to_numpy())
    assert table[names[1]].isna().sum() == 2  # the fault at 8 s, past t_final


def test_integer_series_are_integers():
    pd = pytest.importorskip("pandas")
    xr = pytest.importorskip("xarray")
    res = mtnftc.simulate(mtnftc.load_scenario("paper-example-1", ["simulation.t_final=3"]))
    frame, ds = res.to_pandas(), res.to_xarray()
    for name in ("sigma", "phase"):
        assert frame[name].dtype == np.int64 and ds[name].dtype == np.int64, name
        np.testing.assert_array_equal(frame[name].to_numpy(), res[name])
    assert set(frame["sigma"].unique()) <= {1, 2} and frame["sigma"][0] == res["sigma"][0] >= 1
    assert frame["gamma"].dtype == float
    assert isinstance(frame, pd.DataFrame) and isinstance(ds, xr.Dataset)


def _keys(value, prefix=""):
    if isinstance(value, dict) and value:
        for key, item in value.items():
            yield from _keys(item, f"{prefix}.{key}" if prefix else str(key))
    else:
        yield prefix


def _ppc(name: str) -> mtnftc.Scenario:
    data = scenario_to_dict(mtnftc.load_scenario(name))
    data["controller"] = {"kind": "ppc", "k": [0.7, 2.5, 4.0], "rho_inf": [1.5, 3.5],
                          "decay": [0.6, 0.35]}  # fmt: skip
    data["simulation"]["t_final"] = 2.0
    return scenario_from_dict(data, "ppc")


LEAVES = ["controller.mu=[0.01,0.01,0.01]", "plant.x0=[0.5,0.1,0.1]", "funnel.xi_0=0.6"]


def test_every_metric_key_has_a_name_and_a_unit(batch):
    runs = [
        mtnftc.simulate(mtnftc.load_scenario("paper-example-1", ["simulation.t_final=16"])),
        mtnftc.simulate(mtnftc.load_scenario("paper-example-1", LEAVES)),  # an event
        mtnftc.simulate(_ppc("paper-example-1")),  # inner funnels
    ]
    assert runs[1].status == "funnel_violated" and "min_inner_funnel_margin" in runs[2].metrics
    keys = {k for res in runs for k in _keys(json.loads(res.metrics_json()))}
    assert {"event.values.x1", "max_abs_tracking_error_after_fault.15"} <= keys
    keys |= set(batch.metrics)
    pd = pytest.importorskip("pandas")
    keys |= set(batch.to_pandas().columns) - set(PARAMS)
    from mtnftc.studies.sweep.chunks import columns
    from mtnftc.studies.sweep.spec import plan_from_dict

    plan = plan_from_dict(
        {"scenario": "paper-example-1", "axis": [{"path": "controller.c", "values": [1.0]}]}
    )
    ids = {"variant", "point", "repeat", "seed", "controller.c"}
    keys |= {name for name, _ in columns(plan)} - ids
    missing = sorted(k for k in keys if metric_name(k) is None)
    assert not missing, missing
    for key in keys:
        label, unit = metric_name(key)
        assert label and "{}" not in label and isinstance(unit, str)
    assert metric_name(f"{AFTER_FAULT}.8") == ("max |tracking error| after the fault at t = 8 s",
                                              "y's unit")  # fmt: skip
    assert metric_name("max_abs_input_2")[0] == "max |u_2| (command)"
    assert metric_name("no_such_metric") is None and metric_name("max_abs_input_x") is None
    assert all(isinstance(v, tuple) and len(v) == 2 for v in METRIC_NAMES.values())
    assert isinstance(pd.DataFrame, type)


def test_run_page_metrics_readable(tmp_path):
    from mtnftc.output import write_run
    from mtnftc.studies.report import report_html

    res = mtnftc.simulate(mtnftc.load_scenario("paper-example-1", ["simulation.t_final=16"]))
    write_run(res, tmp_path / "run", figures="none")
    page = report_html(tmp_path / "run")
    peak = res.metrics[AFTER_FAULT]["15"]
    assert (
        "<td>max |tracking error| after the fault at t = 15 s</td>"
        f'<td class="num">{peak:.4g}</td><td>y&#x27;s unit</td>'
        f'<td class="key">{AFTER_FAULT}.15</td>'
    ) in page
    assert f"{peak:.4g}" != repr(peak)  # rounded on the page; metrics.json has every digit
    assert json.loads((tmp_path / "run" / "metrics.json").read_text())[AFTER_FAULT]["15"] == peak
    assert '<td class="num">' + f"{res.metrics['n_steps']}" + "</td><td></td>" in page
    # large numbers to their units, small ones to 4 digits: never 2.28e+04 on the page
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    metrics.update(control_energy=22803.015836497096, max_betahat=0.000123456789)
    (tmp_path / "run" / "metrics.json").write_text(json.dumps(metrics))
    page = report_html(tmp_path / "run")
    assert '<td class="num">22803</td><td>u&#x27;s unit^2 s</td>' in page
    assert '<td class="num">0.0001235</td>' in page
