"""The committed sweep studies (docs/studies/*.toml) stay valid, run, and are documented.

Each spec is loaded and planned as `mtnftc sweep` would (every key path checked), its
size checked against the count its header states, and each is run for real on 4
variants with a 2 s horizon: every variant must run (none `invalid`), so a spec that
rots (a renamed key, a scenario change, the 63-bit seed a random-switching sweep
cannot take) fails here, not at the next regeneration.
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
STUDIES = ROOT / "docs" / "studies"
# The sweep studies; the tune spec beside them (tune-*.toml) is docs/tuning.md's.
SPECS = sorted(p for p in STUDIES.glob("*.toml") if not p.name.startswith("tune-"))
TUNE_SPECS = sorted(STUDIES.glob("tune-*.toml"))
PAGE = ROOT / "docs" / "studies.md"


def test_the_committed_tune_spec_and_its_best_scenario_load():
    from mtnftc.studies.tune.study import load_tune_spec

    assert [p.name for p in TUNE_SPECS] == ["tune-example-1-best.toml", "tune-example-1.toml"]
    plan = load_tune_spec(STUDIES / "tune-example-1.toml")
    assert [a.path for a in plan.axes] == [f"controller.mu[{i}]" for i in range(3)]
    best = mtnftc.load_scenario(STUDIES / "tune-example-1-best.toml")
    assert best.controller.mu != mtnftc.load_scenario("paper-example-1").controller.mu


def test_there_are_the_twelve_studies():
    names = {p.stem for p in SPECS}
    for ex in ("ex1", "ex2"):
        for study in (f"{ex}-fault-time-x-severity", f"{ex}-lock-x-fault-time"):
            assert {study, f"{study}-unaware"} <= names
        assert {f"mc-random-switching-{ex}", f"mc-random-switching-{ex}-unaware"} <= names
    assert len(names) == 12


@pytest.mark.parametrize("spec", SPECS, ids=[p.stem for p in SPECS])
def test_spec_plans_with_the_size_its_header_states(spec):
    plan = load_sweep_spec(spec)
    stated = re.search(r"([\d ]+) variants\.", spec.read_text(encoding="utf-8"))
    assert stated, "the header comment states the number of variants"
    assert plan.total == int(stated.group(1).replace(" ", "").split("=")[-1])
    aware = plan.scenario["controller"].get("fault_aware", True)
    assert aware is not spec.stem.endswith("-unaware")
    if spec.stem.startswith("mc-"):
        switching = plan.scenario["switching"]
        assert (switching["kind"], switching["min_dwell"], switching["max_dwell"]) == (
            "random",
            0.5,
            4.0,
        )


def _tiny(spec: Path) -> dict:
    """The spec's content with a 2 s horizon and 4 variants (2 x 2, or 4 draws)."""
    data = tomllib.loads(spec.read_text(encoding="utf-8"))
    data["set"] = [*data.get("set", []), "simulation.t_final=2.0"]
    for axis in data["axis"]:
        if "range" in axis:
            axis["range"]["num"] = 2
    if data.get("monte_carlo", 1) > 1:
        data["monte_carlo"] = 4
    return data


@pytest.mark.parametrize("spec", SPECS, ids=[p.stem for p in SPECS])
def test_spec_runs_every_variant(spec, tmp_path):
    res = mtnftc.sweep(_tiny(spec), tmp_path / "out", threads=1, progress=False, figures=False)
    df = res.to_pandas()
    assert res.status == "complete" and len(df) == 4
    assert set(df["status"]) == {"completed"}, df["message"].tolist()
    assert np.all(df["t_end"] == 2.0)
    if spec.stem.startswith("mc-"):  # one switching realisation per variant
        assert df["switching.seed"].nunique() == 4


def test_monte_carlo_without_a_seed_axis_runs_a_realisation_per_variant(tmp_path):
    # The sweep's own 63-bit variant seeds go into switching.seed (they were refused once).
    data = _tiny(STUDIES / "mc-random-switching-ex1.toml")
    data["axis"] = [a for a in data["axis"] if a["path"] != "switching.seed"]
    res = mtnftc.sweep(data, tmp_path / "out", threads=1, progress=False, figures=False)
    df = res.to_pandas()
    assert set(df["status"]) == {"completed"}, df["message"].tolist()
    assert df["seed"].nunique() == 4 and int(df["seed"].max()) > 2**53


def test_paired_monte_carlo_specs_draw_the_same_variants():
    """The aware and unaware Monte-Carlo specs differ in fault_aware only."""
    from mtnftc.studies.sweep.variants import variants

    for ex in ("ex1", "ex2"):
        aware = load_sweep_spec(STUDIES / f"mc-random-switching-{ex}.toml")
        unaware = load_sweep_spec(STUDIES / f"mc-random-switching-{ex}-unaware.toml")
        va, vu = variants(aware, 0, 50), variants(unaware, 0, 50)
        np.testing.assert_array_equal(va["seed"], vu["seed"])
        for path in va["values"]:
            np.testing.assert_array_equal(va["values"][path], vu["values"][path])
        assert unaware.scenario["controller"]["fault_aware"] is False


def test_the_page_shows_every_spec_and_figure():
    page = PAGE.read_text(encoding="utf-8")
    for spec in SPECS:
        assert f"studies/{spec.name}" in page, spec.name
    figures = re.findall(r"\]\((figures/studies/[^)]+\.png)\)", page)
    assert len(figures) >= 14
    for figure in figures:
        assert (ROOT / "docs" / figure).is_file(), figure
    assert "docs/studies/run_all.py" in page
