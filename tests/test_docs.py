"""The documentation site builds with --strict, and the tutorial notebook runs."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK = ROOT / "docs" / "tutorial.ipynb"


def _env() -> dict[str, str]:
    """The environment of this process, with this tree's sources first on the path."""
    env = dict(os.environ)
    src = str(ROOT / "src")
    env["PYTHONPATH"] = os.pathsep.join(p for p in (src, env.get("PYTHONPATH")) if p)
    env["NO_MKDOCS_2_WARNING"] = "1"
    return env


def test_mkdocs_build_strict(tmp_path):
    pytest.importorskip("mkdocs", reason="mkdocs is not installed (pip install -e '.[docs]')")
    pytest.importorskip("mkdocstrings", reason="mkdocstrings is not installed")
    site = tmp_path / "site"
    proc = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site)],
        cwd=ROOT,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for page in ("index.html", "getting-started/index.html", "cli/index.html", "api/index.html"):
        assert (site / page).is_file(), page
    cli_page = (site / "cli" / "index.html").read_text(encoding="utf-8")
    for command in ("reproduce", "run", "validate", "sweep", "report"):
        assert f"mtnftc {command}" in cli_page, command
    tutorial = (site / "tutorial" / "index.html").read_text(encoding="utf-8")
    assert "simulate_many" in tutorial
    gallery = (site / "gallery" / "index.html").read_text(encoding="utf-8")
    assert gallery.count("<img") >= 15
    assert (site / "figures" / "work-precision.png").is_file()


def test_tutorial_notebook_runs(tmp_path, monkeypatch):
    nbformat = pytest.importorskip("nbformat", reason="nbformat is not installed")
    nbclient = pytest.importorskip("nbclient", reason="nbclient is not installed")
    pytest.importorskip("ipykernel", reason="ipykernel is not installed")
    pytest.importorskip("pandas", reason="pandas is not installed")
    for key, value in _env().items():  # the kernel inherits this process's environment
        monkeypatch.setenv(key, value)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    client = nbclient.NotebookClient(
        nb, timeout=120, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    )
    client.execute()
    errors = [
        out
        for cell in nb.cells
        if cell.cell_type == "code"
        for out in cell.get("outputs", [])
        if out.get("output_type") == "error"
    ]
    assert not errors
    assert any(cell.cell_type == "code" and cell.outputs for cell in nb.cells)


def test_the_tutorial_opens_with_the_result_and_a_figure():
    """The committed notebook: a run and its figure first, the scenario's TOML only after."""
    import json

    cells = json.loads(NOTEBOOK.read_text(encoding="utf-8"))["cells"]
    code = [c for c in cells if c["cell_type"] == "code"]
    first = "".join(code[0]["source"])
    assert "mtnftc.simulate(" in first and not first.rstrip().endswith("\nsc")
    shown = [o.get("data", {}) for o in code[1]["outputs"]]
    assert any("image/png" in d for d in shown), "the second cell shows a figure"
    assert "res.plot(" in "".join(code[1]["source"])
    toml = next(i for i, c in enumerate(cells) if "What was simulated" in "".join(c["source"]))
    claims = next(i for i, c in enumerate(cells) if "res.claims()" in "".join(c["source"]))
    assert claims < toml  # the claims before what was simulated
    for section in ("pandas", "Many variants"):  # the later sections kept
        assert any(section in "".join(c["source"]) for c in cells if c["cell_type"] == "markdown")


def test_a_result_s_figure_shows_itself_in_a_notebook():
    """Without pyplot's inline backend IPython shows a figure by its _repr_png_."""
    import mtnftc

    sc = mtnftc.load_scenario("paper-example-2", ["simulation.t_final=1"])
    png = mtnftc.simulate(sc, engine="reference").plot("funnel")._repr_png_()
    assert png.startswith(b"\x89PNG\r\n\x1a\n")
