"""The committed controller study (docs/studies/controllers/*.toml) stays valid and runs.

Each spec is loaded and planned as `mtnftc sweep` would (every key path checked), its size
checked against the count its header states, its controller axis checked against the
seven controllers the page names (the baselines' gains against the built-ins of
`mtnftc compare`), and each is run for real on 6 variants with a 2 s horizon: every
variant must run (none `invalid`).
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pandas")
pytest.importorskip("pyarrow")

import mtnftc
from mtnftc.studies.sweep.study import load_sweep_spec

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
STUDY = ROOT / "docs" / "studies" / "controllers"
SPECS = sorted(STUDY.glob("*.toml"))
PAGE = ROOT / "docs" / "controller-study.md"
RBF = {"kind": "rbf", "centres": {"low": -3.0, "high": 3.0, "num": 7}, "width": 1.5}
SCENARIOS = {"ex1": "paper-example-1", "ex2": "paper-example-2", "demo": "demo-4state"}


def _controllers(spec: Path) -> list[dict]:
    return tomllib.loads(spec.read_text(encoding="utf-8"))["axis"][0]["values"]


def test_there_are_five_questions_on_three_systems():
    names = {p.stem for p in SPECS}
    questions = ("severity", "lock", "ext-scale", "fault-time", "mc")
    assert names == {f"{s}-{q}" for s in ("ex1", "ex2", "demo") for q in questions}


@pytest.mark.parametrize("spec", SPECS, ids=[p.stem for p in SPECS])
def test_spec_plans_with_the_size_and_controllers_its_header_states(spec):
    plan = load_sweep_spec(spec)
    stated = re.search(r"([\d x]+) = (\d+) variants\.", spec.read_text(encoding="utf-8"))
    assert stated, "the header comment states the number of variants"
    factors = [int(f) for f in stated.group(1).split(" x ")]
    assert plan.total == int(stated.group(2)) == int(np.prod(factors))
    tables = _controllers(spec)
    assert len(tables) == 7
    base = tables[0]
    # mtn-ftc, unaware, no-vF, no-lock: the same table but for one switch; rbf: the MTN
    # replaced by the RBF network of the page.
    switches = ("fault_aware", "external_fault_term", "locked_compensation")
    for table, key in zip(tables[1:4], switches, strict=True):
        assert table == {**base, key: False}
    assert tables[4] == {**{k: v for k, v in base.items() if k != "mtn"}, "approximator": RBF}
    # ppc: the built-in's gains, k_i = 2 x 4^(i-1) for the system's n, default funnels.
    n = len(base["mu"])
    assert tables[5] == {"kind": "ppc", "k": [2.0 * 4.0**i for i in range(n)]}
    assert tables[6]["kind"] == "pid" and tables[6]["tf"] == 0.01
    # One system, one pid: every spec of a system holds the same gains.
    for other in STUDY.glob(f"{spec.stem.split('-', 1)[0]}-*.toml"):
        assert _controllers(other)[6] == tables[6], other.name
    if spec.stem.endswith("-mc"):
        switching = plan.scenario["switching"]
        assert (switching["kind"], switching["min_dwell"], switching["max_dwell"]) == (
            "random",
            0.5,
            4.0,
        )
    elif spec.stem.startswith("demo-"):  # the same switching in every variant
        assert plan.scenario["switching"]["seed"] == 7


@pytest.mark.slow
@pytest.mark.parametrize("system", SCENARIOS)
def test_pid_gains_are_those_compare_tunes(system):
    # The specs' numbers were written from compare.tuned_pid; a change of the tuner (or of
    # the scenario) shows here instead of leaving the study on stale gains.
    import warnings

    from mtnftc.studies.compare import tuned_pid

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        pid = tuned_pid(mtnftc.load_scenario(SCENARIOS[system]))
    # no PID stabilises the 3rd- and 4th-order chains (docs/controllers.md): it says so
    assert bool(caught) == (system != "ex2")
    table = _controllers(STUDY / f"{system}-severity.toml")[6]
    assert table.keys() == {"kind", "kp", "ki", "kd", "tf"} and table["kind"] == "pid"
    # The same candidate of the seeded search, to the last bits: its gains are 10**x of the
    # search's point (log scale), and libm's pow rounds the last bit differently on machines
    # whose CPU it dispatches on (glibc's FMA and SSE2 variants); another candidate would
    # differ from the third significant digit on.
    for key in ("kp", "ki", "kd", "tf"):
        assert table[key] == pytest.approx(getattr(pid, key), rel=1e-13, abs=0.0), key


def _tiny(spec: Path) -> dict:
    """The spec with a 2 s horizon and 6 variants: 3 controllers x 2 values (or 2 draws)."""
    data = tomllib.loads(spec.read_text(encoding="utf-8"))
    data["set"] = [*data.get("set", []), "simulation.t_final=2.0"]
    controllers = data["axis"][0]
    controllers["values"] = controllers["values"][4:]  # rbf, ppc and pid
    grid = [a for a in data["axis"][1:] if "values" in a or "range" in a]
    for axis in data["axis"][1:]:
        if "range" in axis:
            axis["range"]["num"] = 2
        elif "values" in axis:
            axis["values"] = axis["values"][-2:]
    if len(grid) == 2:  # the fault-time grid: 2 times of the first fault, 1 of the second
        grid[1]["range"].update(start=1.0, stop=1.0, num=1)
    if data.get("monte_carlo", 1) > 1:
        data["monte_carlo"] = 2
    return data


@pytest.mark.parametrize("spec", SPECS, ids=[p.stem for p in SPECS])
def test_spec_runs_every_variant(spec, tmp_path):
    data = _tiny(spec)
    res = mtnftc.sweep(data, tmp_path / "out", threads=1, progress=False, figures=False)
    df = res.to_pandas()
    assert res.status == "complete" and len(df) == 6
    assert df["controller"].nunique() == 3
    pid = df["controller"].str.contains('"pid"')
    assert set(df.loc[~pid, "status"]) == {"completed"}, df["message"].tolist()
    assert np.all(df.loc[~pid, "t_end"] == 2.0)
    # The built-in pid diverges within 2 s on Example 1 and demo-4state (docs/controller-study.md)
    # and completes on Example 2: it runs, as a status, never as `invalid`.
    expected = {"completed"} if spec.stem.startswith("ex2-") else {"diverged"}
    assert set(df.loc[pid, "status"]) == expected, df.loc[pid, "message"].tolist()


def test_the_page_shows_every_spec_table_and_figure():
    page = PAGE.read_text(encoding="utf-8")
    for spec in SPECS:
        assert f"studies/controllers/{spec.name}" in page, spec.name
    figures = re.findall(r"\]\((figures/controller-study/[^)]+\.png)\)", page)
    assert len(figures) == 5
    for figure in figures:
        assert (ROOT / "docs" / figure).is_file(), figure
    for table in re.findall(r'--8<-- "(docs/studies/tables/ctl-[^"]+\.md)"', page):
        assert (ROOT / table).is_file(), table
    assert "docs/studies/controllers/run_all.py" in page
