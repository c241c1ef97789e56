"""[implementation] detection_delay and lock_estimate_error: the controller's view of faults."""

from __future__ import annotations

import re
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from test_compiled import _agree

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

import mtnftc
from mtnftc import ScenarioError
from mtnftc.scenario.files import scenario_from_dict, scenario_to_dict
from mtnftc.simulation.engines.closed_loop import ClosedLoop
from mtnftc.system.implementation import Implementation


@pytest.fixture(scope="module")
def example1():
    return mtnftc.load_scenario("paper-example-1").with_options(t_final=20.0)


def _with(sc, **settings):
    return replace(sc, implementation=Implementation(**settings))


def _ctrl_terms(sc):
    return [
        (g.start, g.mode, g.ctrl_h_prime, g.ctrl_locked_sum) for g in ClosedLoop(sc).segments()
    ]


def test_delay_beyond_the_horizon_is_the_unaware_controller(example1):
    unaware = replace(example1, controller=replace(example1.controller, fault_aware=False))
    late = _with(example1, detection_delay=example1.simulation.t_final)
    assert _ctrl_terms(late) == _ctrl_terms(unaware)
    a, b = mtnftc.simulate(late, engine="compiled"), mtnftc.simulate(unaware, engine="compiled")
    np.testing.assert_array_equal(a.t, b.t)
    for name in ("x1", "x2", "x3", "u1", "v2", "betahat"):
        np.testing.assert_array_equal(a[name], b[name])
    assert mtnftc.simulate(example1, engine="compiled")["u1"][-1] != a["u1"][-1]


def test_delay_moves_the_controller_switch(example1):
    delay = 0.75  # faults at 15 s; switching every 4 s: mode 2 on [12, 16), mode 1 on [16, 20)
    sc = _with(example1, detection_delay=delay)
    assert sc.breakpoints() == [4.0, 8.0, 12.0, 15.0, 15.75, 16.0]
    rows = {g.start: g for g in ClosedLoop(sc).segments()}
    # the plant is faulty from 15 s (mode 2: h' = 1, sum 10); the controller still healthy
    assert (rows[15.0].h_prime, rows[15.0].locked_sum) == (1.0, 10.0)
    assert (rows[15.0].ctrl_h_prime, rows[15.0].ctrl_locked_sum) == (3.0, 0.0)
    assert (rows[15.75].ctrl_h_prime, rows[15.75].ctrl_locked_sum) == (1.0, 10.0)
    assert rows[15.75].phase == rows[15.0].phase == 1
    assert (rows[16.0].ctrl_h_prime, rows[16.0].ctrl_locked_sum) == (2.0, 20.0)
    # in the run, v0 jumps where the controller learns of the fault, not at the fault
    for d, jumps in ((0.0, {15.0}), (delay, {15.75})):
        res = mtnftc.simulate(_with(example1, detection_delay=d), engine="compiled")
        twice = np.flatnonzero((np.diff(res.t) == 0.0) & (res.t[1:] > 14.5) & (res.t[1:] < 15.9))
        jump = {float(res.t[i]): abs(res["v0"][i + 1] - res["v0"][i]) for i in twice}
        assert set(jump) == {15.0, 15.0 + d}
        assert {t for t, size in jump.items() if size > 1.0} == jumps
        assert all(jump[t] == 0.0 for t in set(jump) - jumps)  # the plant alone changes


def test_engines_agree_with_delay_and_lock_error(example1):
    sc = _with(example1.with_options(t_final=17.0), detection_delay=0.4, lock_estimate_error=2.5)
    com, _ = _agree(sc)
    assert com.status == "completed"


def test_lock_estimate_error_in_the_locked_sum(example1):
    # actuator 2 locks at 10 from 15 s: hbar_2 = 2 (mode 1), 1 (mode 2)
    for error, believed in ((1.5, 11.5), ([0.7, -2.5], 7.5)):
        sc = _with(example1, lock_estimate_error=error)
        rows = {g.start: g for g in ClosedLoop(sc).segments()}
        assert (rows[15.0].locked_sum, rows[15.0].ctrl_locked_sum) == (10.0, believed)
        assert (rows[16.0].locked_sum, rows[16.0].ctrl_locked_sum) == (20.0, 2 * believed)
        assert rows[12.0].ctrl_locked_sum == 0.0  # nothing locked yet: no error


@pytest.mark.parametrize(
    ("table", "key", "words"),
    [
        ({"detection_delay": -0.5}, "detection_delay", "must be >= 0, got -0.5"),
        ({"detection_delay": "1s"}, "detection_delay", "expected a number"),
        ({"lock_estimate_error": [1.0, 2.0, 3.0]}, "lock_estimate_error", "one number or 2"),
        ({"lock_estimate_error": []}, "lock_estimate_error", "got []"),
        ({"lock_estimate_error": [1.0, "x"]}, "lock_estimate_error[1]", "expected a number"),
        ({"detection_dely": 1.0}, None, "unknown key 'detection_dely'"),
    ],
)
def test_file_rejects(example1, table, key, words):
    data = scenario_to_dict(example1)
    data["implementation"] = table
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(data, "s.toml")
    assert info.value.key == "implementation" + (f".{key}" if key else "")
    assert words in info.value.reason and "\n" not in str(info.value)


def test_default_is_the_paper(example1):
    assert example1.implementation == Implementation()
    assert example1.implementation.non_default() == {}
    plain = [(g.start, g.ctrl_h_prime, g.ctrl_locked_sum) for g in ClosedLoop(example1).segments()]
    zero = _with(example1, detection_delay=0.0, lock_estimate_error=[0.0, 0.0])
    assert [
        (g.start, g.ctrl_h_prime, g.ctrl_locked_sum) for g in ClosedLoop(zero).segments()
    ] == plain


def test_starter_lists_the_new_keys_commented(tmp_path):
    from mtnftc.scenario.starter import default_starter, starter_toml

    sc = default_starter()
    text = starter_toml(sc)
    for line in ("# [implementation]", "# detection_delay = 0.1", "# lock_estimate_error = 0.5"):
        assert line in text.splitlines()
    assert "# until = 11.0" in text and '"float"' in text and '"bias"' in text
    path = tmp_path / "starter.toml"
    path.write_text(text, encoding="utf-8")
    assert scenario_to_dict(mtnftc.load_scenario(path)) == scenario_to_dict(sc)
    for old in ("# [implementation]", "# detection_delay", "# lock_estimate_error", "# until"):
        text = text.replace(old, old[2:])  # uncommented, each example is valid
    path.write_text(text, encoding="utf-8")
    back = mtnftc.load_scenario(path)
    assert back.implementation == Implementation(detection_delay=0.1, lock_estimate_error=0.5)
    assert back.actuators.faults[-1].until == 11.0
    assert "\n[implementation]" in starter_toml(back)  # given: written as a table


STUDIES = Path(__file__).resolve().parents[1] / "docs" / "studies" / "faults"
SPECS = sorted(STUDIES.glob("*detection-delay*.toml"))
RAMPS = sorted(STUDIES.glob("ex*-ramp*.toml"))


@pytest.mark.parametrize("spec", SPECS, ids=[p.stem for p in SPECS])
def test_study_spec_plans_and_runs(spec, tmp_path):
    pytest.importorskip("pyarrow")
    from mtnftc.studies.sweep.study import load_sweep_spec

    stated = re.search(r"(\d+) variants\.", spec.read_text(encoding="utf-8"))
    assert load_sweep_spec(spec).total == int(stated.group(1))
    data = tomllib.loads(spec.read_text(encoding="utf-8"))  # 2 s: two delays, one lock value
    data["set"] = ["simulation.t_final=2.0"]
    for axis in data["axis"]:
        axis["values"] = axis["values"][-2:] if "delay" in axis["path"] else axis["values"][:1]
    res = mtnftc.sweep(data, tmp_path / "out", threads=1, progress=False, figures=False)
    df = res.to_pandas()
    assert res.status == "complete" and set(df["status"]) == {"completed"}
    assert sorted(df["implementation.detection_delay"]) == [35.0, 50.0]


@pytest.mark.parametrize("spec", RAMPS, ids=[p.stem for p in RAMPS])
def test_gradual_study_spec_plans_and_runs(spec, tmp_path):
    pytest.importorskip("pyarrow")
    from mtnftc.studies.sweep.study import load_sweep_spec

    stated = re.search(r"(\d+) variants\.", spec.read_text(encoding="utf-8"))
    assert load_sweep_spec(spec).total == int(stated.group(1))
    data = tomllib.loads(spec.read_text(encoding="utf-8"))  # to 17 s: two ramps, aware
    data["set"] = ["simulation.t_final=17.0"]
    if data["scenario"].endswith(".toml"):  # relative to the spec file
        data["scenario"] = str(STUDIES / data["scenario"])
    for axis in data["axis"]:
        axis["values"] = axis["values"][-2:] if "ramp" in axis["path"] else axis["values"][:1]
    res = mtnftc.sweep(data, tmp_path / "out", threads=1, progress=False, figures=False)
    df = res.to_pandas()
    assert res.status == "complete" and set(df["status"]) == {"completed"}
    assert sorted(df["actuators.faults[0].ramp"]) == [20.0, 35.0]


def test_study_is_documented():
    page = (STUDIES.parents[1] / "faults.md").read_text(encoding="utf-8")
    assert "docs/studies/faults/run_all.py" in page
    assert '--8<-- "docs/studies/tables/detection-delay.md"' in page
    table = (STUDIES.parent / "tables" / "detection-delay.md").read_text(encoding="utf-8")
    assert table.count("| yes |") == 2 * 17 + 2 * 7  # every delay, every lock value
    assert '--8<-- "docs/studies/tables/gradual-faults.md"' in page
    table = (STUDIES.parent / "tables" / "gradual-faults.md").read_text(encoding="utf-8")
    assert table.count("| yes |") == 72  # every ramp, locked and stuck, aware and unaware


IMPLEMENTATION = STUDIES.parent / "implementation"


@pytest.mark.parametrize("spec", sorted(IMPLEMENTATION.glob("*.toml")), ids=lambda p: p.stem)
def test_implementation_study_spec_plans_and_runs(spec, tmp_path):
    pytest.importorskip("pyarrow")
    from mtnftc.studies.sweep.study import load_sweep_spec

    stated = re.search(r"(\d+) variants\.", spec.read_text(encoding="utf-8"))
    assert load_sweep_spec(spec).total == int(stated.group(1))
    data = tomllib.loads(spec.read_text(encoding="utf-8"))  # 0.5 s, the two mildest values
    data["set"] = [*data.get("set", []), "simulation.t_final=0.5"]
    axis = data["axis"][0]
    mild = sorted(axis["values"], reverse="saturation" in axis["path"])
    axis["values"] = mild[:2] if "sample_time" not in axis["path"] else [0.001, 0.0005]
    res = mtnftc.sweep(data, tmp_path / "out", threads=1, progress=False, figures=False)
    assert res.status == "complete" and set(res.to_pandas()["status"]) == {"completed"}


def test_implementation_study_is_documented():
    page = (STUDIES.parents[1] / "implementation.md").read_text(encoding="utf-8")
    assert "docs/studies/implementation/run_all.py" in page
    assert '--8<-- "docs/studies/tables/implementation.md"' in page
    table = (STUDIES.parent / "tables" / "implementation.md").read_text(encoding="utf-8")
    assert table.count("### Example") == 6 and "100 Hz**" in table


def test_known_phase_series_lags_the_plant_phase():
    data = scenario_to_dict(mtnftc.load_scenario("paper-example-1"))
    data["simulation"]["t_final"] = 16.5
    data["implementation"] = {"detection_delay": 0.75}
    res = mtnftc.simulate(scenario_from_dict(data), engine="compiled")
    t, phase, known = res.t, res["phase"], res["known_phase"]
    late = (t > 15.0) & (t < 15.75)
    assert np.all(phase[late] == 1.0) and np.all(known[late] == 0.0)
    assert np.all(known[t > 15.75] == 1.0) and np.all(known[t < 15.0] == 0.0)
    assert (
        "known_phase"
        not in mtnftc.simulate(mtnftc.load_scenario("paper-example-1"), t_final=1.0).names
    )
