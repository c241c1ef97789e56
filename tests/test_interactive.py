"""Figures you can explore: the interactive report, the notebook reprs, ``mtnftc explore``.

The pages are checked as text (self-contained: no script from anywhere) and in a real
headless Chromium driven by Playwright (Debian's ``chromium``, .ci/run installs it):
the page loads without console errors, a hover shows values, a slider move on the
explorer's page changes the plotted data, and a screenshot is taken.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import subprocess
import sys

import numpy as np
import pytest

import mtnftc
from mtnftc.cli import main
from mtnftc.output import write_run

pytest.importorskip("bokeh", reason="bokeh is not installed (the interactive extra)")

from mtnftc.simulation import interactive
from mtnftc.studies.explore import Explorer, knobs
from mtnftc.studies.report import _FOOTER, report_html, write_report

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
try:
    from playwright.sync_api import sync_playwright
except ImportError:  # pragma: no cover - the test extra installs it
    sync_playwright = None
BROWSER = pytest.mark.skipif(
    CHROMIUM is None or sync_playwright is None,
    reason="needs chromium and playwright (.ci/run installs both)",
)
SCRIPT_SRC = re.compile(r"<script[^>]*\bsrc\s*=", re.IGNORECASE)
# an HTML element taking something from the network (BokehJS itself holds the address of
# MathJax, fetched only for TeX labels, which mtnftc's figures have none of: the browser
# tests see that nothing is requested)
REMOTE = re.compile(r"""<[a-z]+\s[^>]*(?:src|href)\s*=\s*["']?(?:https?:)?//""", re.IGNORECASE)


@pytest.fixture(scope="module")
def short(example1):
    return mtnftc.simulate(example1.with_options(t_final=3.5))


@pytest.fixture(scope="module")
def run_folder(short, tmp_path_factory):
    folder = tmp_path_factory.mktemp("interactive") / "run"
    write_run(short, folder, figures="none")
    return folder


def _self_contained(page: str) -> None:
    assert not SCRIPT_SRC.search(page), "a script loaded from a file or URL"
    assert not REMOTE.search(page), "a resource from the network"
    assert "<link" not in page


# -- the figures' data ----------------------------------------------------------------------


def test_event_lines_are_the_runs_switches_faults_and_end():
    t = np.linspace(0.0, 7.5, 16)
    sigma = np.where(t < 2.5, 1.0, np.where(t < 5.0, 2.0, 1.0))
    events = interactive.event_data(t, sigma, [3.25, 3.25, 9.0], 6.5, "diverged")
    assert events["x"] == [2.5, 5.0, 3.25, 6.5, 7.5]
    assert events["kind"] == [
        "switching", "switching", "actuator fault", "external fault", "stopped",
    ]  # fmt: skip
    assert events["color"][-1] == interactive.EVENT_COLORS["stopped"]
    many = np.arange(2 * interactive.MAX_SWITCH_LINES + 4) % 2
    crowded = interactive.event_data(np.arange(many.size) * 0.5, many, [2.5])
    assert crowded["kind"] == ["actuator fault"]  # switching lines would hide the data


def test_panels_take_every_actuator_and_state_and_thin_long_series(short, monkeypatch):
    panels, events = interactive.result_data(short)
    assert list(panels) == list(interactive.PANELS)
    assert set(panels["inputs"]) == {"t", "v1", "v2"}
    assert set(panels["states"]) == {"t", "x2", "x3"}
    np.testing.assert_array_equal(panels["funnel"]["gamma"], short["gamma"])
    assert events["kind"].count("switching") == 0  # dwell 4 s > 3.5 s
    monkeypatch.setattr(interactive, "MAX_POINTS", 100)
    thin, _ = interactive.result_data(short)
    assert len(thin["tracking"]["t"]) <= 100
    np.testing.assert_array_equal(thin["tracking"]["y"], short["y"][:: -(-short.t.size // 100)])


# -- mtnftc report --interactive ------------------------------------------------------------


def test_interactive_report_of_a_run_is_one_self_contained_page(run_folder, tmp_path):
    static = report_html(run_folder)
    out = write_report(run_folder, tmp_path / "page.html", interactive=True)
    page = out.read_text(encoding="utf-8")
    _self_contained(page)
    head, _, _ = static.rpartition(_FOOTER)
    assert page.startswith(head) and page.endswith(static[len(head) :])  # the page, plus
    assert page.count("/* BEGIN bokeh.min.js */") == 1
    for name in (*interactive.PANELS, "events"):
        assert f'"mtnftc-{name}"' in page
    assert "Interactive figures" in page and len(page) > len(static) + 1_000_000


def test_cli_report_interactive_and_without_bokeh(run_folder, tmp_path, monkeypatch, capsys):
    out = tmp_path / "r.html"
    assert main(["report", str(run_folder), "--out", str(out), "--interactive"]) == 0
    assert "Interactive figures" in out.read_text(encoding="utf-8")

    def missing():
        raise ImportError(interactive.MISSING)

    monkeypatch.setattr(interactive, "require_bokeh", missing)
    capsys.readouterr()
    other = tmp_path / "none.html"
    assert main(["report", str(run_folder), "--out", str(other), "--interactive"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "mtnftc: error: --interactive: interactive figures need bokeh: python -m pip install "
        "'mtnftc[interactive]' (try 'mtnftc report --help')"
    ]
    assert not other.exists()


def test_interactive_pages_of_a_folder_of_runs_a_comparison_and_a_sweep(short, tmp_path):
    write_run(short, tmp_path / "runs" / "a", figures="none")
    write_run(short, tmp_path / "runs" / "b", figures="none")
    page = write_report(tmp_path / "runs", interactive=True).read_text(encoding="utf-8")
    _self_contained(page)
    assert page.count("/* BEGIN bokeh.min.js */") == 1 and page.count('"mtnftc-funnel"') == 2
    assert "<h3>a</h3>" in page and "<h3>b</h3>" in page

    from mtnftc.studies.compare import compare, write_comparison

    cmp = compare(short.scenario.with_options(t_final=1.5), ["mtn-ftc", "no-lock"], timing=False)
    folder = write_comparison(cmp, tmp_path / "cmp", {"scenario": short.scenario.name})
    page = write_report(folder, interactive=True).read_text(encoding="utf-8")
    _self_contained(page)
    assert "mtn-ftc (completed)" in page and "no-lock (completed)" in page
    assert "simulated again from the scenario-*.toml files" in page

    pytest.importorskip("pyarrow")
    spec = tmp_path / "sweep.toml"
    spec.write_text(
        'scenario = "paper-example-2"\nset = ["simulation.t_final=1.5"]\n'
        '[[axis]]\npath = "controller.mu[0]"\nvalues = [3.5, 7.5, 12.5]\n',
        encoding="utf-8",
    )
    mtnftc.sweep(spec, tmp_path / "sweep")
    page = write_report(tmp_path / "sweep", interactive=True).read_text(encoding="utf-8")
    _self_contained(page)
    assert "min_funnel_margin against controller.mu[0]" in page
    assert "3 finished variants, one point each" in page


# -- the notebook reprs ---------------------------------------------------------------------


def test_notebook_reprs_embed_the_figures(short, example1, monkeypatch):
    text = short._repr_html_()
    assert "claims of the paper" in text and text.count("/* BEGIN bokeh.min.js */") == 1
    _self_contained(text)
    batch = mtnftc.simulate_many(
        example1.with_options(t_final=1.5), {"controller.mu[0]": [7.5, 12.5, 0.0]}
    )
    text = batch._repr_html_()
    assert "<b>BatchResult</b>: 3 variants" in text and "invalid 1" in text
    assert "min_funnel_margin against controller.mu[0]" in text
    monkeypatch.setattr(interactive, "NOTEBOOK_FIGURES", False)
    assert "bokeh" not in short._repr_html_() and "bokeh" not in batch._repr_html_()


# -- the explorer ---------------------------------------------------------------------------


def test_knobs_of_a_scenario(example1):
    found = {k.path: k for k in knobs(example1.with_options(t_final=12.0))}
    assert list(found)[:4] == ["controller.q_m", "controller.mu[0]", "controller.mu[1]",
                               "controller.mu[2]"]  # fmt: skip
    assert "controller.betahat0[0]" not in found and "controller.fault_aware" not in found
    mu = found["controller.mu[0]"]
    assert (mu.value, mu.start, mu.end) == (15.0, 0.0, 60.0) and mu.step == 60.0 / 200
    assert (found["actuators.faults[0].w"].start, found["actuators.faults[0].w"].end) == (
        0.05,
        1.0,
    )
    assert "actuators.faults[1].w" not in found  # a lock-in-place has no w
    late = found["plant.external_fault.time"]
    assert (late.value, late.end) == (25.0, 25.0)  # past t_final: the range reaches it
    dwell = found["switching.dwell"]
    assert (dwell.value, dwell.start, dwell.end) == (4.0, 0.4, 16.0)
    random = {k.path for k in knobs(mtnftc.load_scenario("demo-4state"))}
    assert {"switching.min_dwell", "switching.max_dwell"} <= random
    assert "switching.dwell" not in random


def test_explorer_redraws_on_a_change_and_reports_a_refused_value(example1):
    ex = Explorer(example1.with_options(t_final=3.5))
    gamma = np.array(ex.sources["funnel"].data["gamma"])
    assert ex.runs == 1 and "error inside the funnel" in ex.claims.text
    ex.sliders["controller.mu[0]"].value = 37.5
    assert ex.runs == 2
    assert not np.array_equal(ex.sources["funnel"].data["gamma"], gamma)
    ex.sliders["switching.dwell"].value = 1.25
    assert ex.events.data["x"][:2] == [1.25, 2.5]
    drawn = ex.sources["funnel"].data["gamma"]
    ex.sliders["controller.q_m"].value = 2.75  # above h: Assumption 1 refuses it
    assert ex.runs == 3 and "not simulated: controller.q_m: 2.75 exceeds" in ex.claims.text
    assert ex.sources["funnel"].data["gamma"] is drawn  # the last run stays
    ex.reset()  # three sliders move: three runs, as no session folds them
    assert ex.values()["controller.q_m"] == 0.8 and ex.runs == 6


class _Session:
    """A browser session's document, as far as the explorer uses it: next-tick callbacks."""

    def __init__(self):
        self.callbacks = []

    def add_next_tick_callback(self, callback):
        self.callbacks.append(callback)


def test_explorer_folds_the_changes_of_a_session_into_one_run(example1):
    doc = _Session()
    ex = Explorer(example1.with_options(t_final=2.5), doc=doc)
    ex.sliders["controller.mu[1]"].value = 12.5
    ex.sliders["controller.c[0]"].value = 2.5
    ex.sliders["actuators.faults[0].w"].value = 0.35
    assert len(doc.callbacks) == 1 and ex.runs == 1
    doc.callbacks.pop()()
    assert ex.runs == 2 and not ex._pending
    ex.reset()
    assert len(doc.callbacks) == 1


def test_explore_command_rejects_bad_input(tmp_path, capsys):
    assert main(["explore", str(tmp_path / "none.toml")]) == 2
    assert main(["explore", "paper-example-1", "--port", "70000"]) == 2
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        capsys.readouterr()
        assert main(["explore", "paper-example-1", "--port", str(port)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == (
        f"mtnftc: error: Invalid value for --port: {port}: in use (choose another --port, "
        "or 0 for a free one) (try 'mtnftc explore --help')"
    )


# -- in a real browser ----------------------------------------------------------------------


def _browser(playwright):
    return playwright.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])


def _watch(page) -> list[str]:
    problems: list[str] = []
    page.on("console", lambda m: problems.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: problems.append(str(e)))
    return problems


READY = "() => window.Bokeh !== undefined && Bokeh.documents.length > 0"
GAMMA = (
    "() => Array.from(Bokeh.documents[0].get_model_by_name('mtnftc-funnel').data.gamma)"
    ".slice(0, 200)"
)


@BROWSER
def test_interactive_report_in_headless_chromium(short, run_folder, tmp_path):
    out = write_report(run_folder, tmp_path / "page.html", interactive=True)
    with sync_playwright() as pw:
        browser = _browser(pw)
        page = browser.new_page(viewport={"width": 1100, "height": 900})
        problems = _watch(page)
        asked: list[str] = []
        page.on("request", lambda r: asked.append(r.url))
        page.goto(out.as_uri())
        page.wait_for_function(READY)
        page.locator(".bk-Figure").nth(1).scroll_into_view_if_needed()
        assert page.evaluate(GAMMA) == pytest.approx(short["gamma"][:200].tolist(), rel=1e-8)
        canvas = page.locator(".bk-Figure").nth(1)
        box = canvas.bounding_box()
        page.mouse.move(box["x"] + box["width"] * 0.5, box["y"] + box["height"] * 0.5)
        page.wait_for_selector(".bk-Tooltip", state="attached")
        shot = tmp_path / "report.png"
        page.screenshot(path=str(shot), full_page=True)
        browser.close()
    assert not problems, problems
    assert asked == [out.as_uri()]  # the page, and nothing else: it works offline
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and shot.stat().st_size > 20_000


def _start_explorer(*args: str) -> tuple[subprocess.Popen, str]:
    command = [sys.executable, "-m", "mtnftc", "explore", "paper-example-1", *args]
    proc = subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=os.environ.copy()
    )
    for line in proc.stdout:
        found = re.search(r"(http://127\.0\.0\.1:\d+/)", line)
        if found:
            return proc, found.group(1)
    proc.wait()
    raise AssertionError(f"mtnftc explore printed no address: {proc.stderr.read()[-2000:]}")


@BROWSER
def test_explore_page_in_headless_chromium(tmp_path):
    proc, url = _start_explorer("--set", "simulation.t_final=3.5", "--port", "0")
    try:
        with sync_playwright() as pw:
            browser = _browser(pw)
            page = browser.new_page(viewport={"width": 1300, "height": 1000})
            problems = _watch(page)
            page.goto(url)
            page.wait_for_function(READY + " && Bokeh.documents[0].get_model_by_name"
                                   "('mtnftc-funnel') !== null")  # fmt: skip
            before = page.evaluate(GAMMA)
            handle = page.locator(".bk-Slider").nth(1).locator(".noUi-handle")  # mu[0]
            box = handle.bounding_box()
            y = box["y"] + box["height"] / 2
            page.mouse.move(box["x"] + box["width"] / 2, y)
            page.mouse.down()
            page.mouse.move(box["x"] + 90, y, steps=4)
            page.mouse.up()
            page.wait_for_function(f"(b) => JSON.stringify(({GAMMA})()) !== JSON.stringify(b)",
                                   arg=before)  # fmt: skip
            mu = "() => Bokeh.documents[0].get_model_by_name('knob-controller.mu[0]').value"
            assert page.evaluate(mu) > 15.0
            claims = page.evaluate("() => Bokeh.documents[0].get_model_by_name('claims').text")
            assert "completed" in claims and "held" in claims
            shot = tmp_path / "explore.png"
            page.screenshot(path=str(shot), full_page=True)
            browser.close()
        assert not problems, problems
        assert shot.stat().st_size > 20_000
    finally:
        proc.send_signal(signal.SIGINT)
        code = proc.wait()
        err = proc.stderr.read()
    assert code == 0, err[-2000:]
    assert err.strip().splitlines()[-1] == "mtnftc explore: stopped"


def test_explorer_says_what_failed_when_no_run_can_be_made(example1, monkeypatch):
    import mtnftc.simulation.simulate as simulate_module

    def broken(*args, **kwargs):
        raise RuntimeError("the engine is gone")

    monkeypatch.setattr(simulate_module, "simulate", broken)
    ex = Explorer(example1.with_options(t_final=2.5))
    assert ex.result is None and ex.runs == 0
    assert "not simulated: RuntimeError: the engine is gone" in ex.claims.text
    assert len(ex.sources["funnel"].data["gamma"]) == 0
    ex.sliders["controller.mu[0]"].value = 22.5
    assert "not simulated: RuntimeError" in ex.claims.text


def test_explore_server_listens_on_the_loopback_only(example1):
    from mtnftc.studies.explore import ExploreServer

    server = ExploreServer(example1.with_options(t_final=2.5), port=0)
    try:
        assert server.addresses == ["127.0.0.1"] and server.port > 0
        assert server.url == f"http://127.0.0.1:{server.port}/"
    finally:
        server.stop()
    server.stop()  # once is enough; again does nothing
    with socket.socket() as probe:  # the port is free again
        probe.bind(("127.0.0.1", server.port))
