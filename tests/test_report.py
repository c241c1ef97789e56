"""mtnftc report: one self-contained HTML page, checked as text and in a headless Chromium."""

from __future__ import annotations

import base64
import json
import re
import shutil
import subprocess

import pytest

import mtnftc
from mtnftc.cli import main
from mtnftc.output import OutputFolderError, is_run_record, write_run
from mtnftc.studies.report import report_html, write_report

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A folder of two runs: one with PNG figures, one with the SVG overview only."""
    root = tmp_path_factory.mktemp("runs")
    sc = mtnftc.load_scenario("paper-example-2", ["simulation.t_final=2"])
    res = mtnftc.simulate(sc)
    write_run(res, root / "png-run", figures="all")
    write_run(res, root / "svg-run", fmt="svg", figures="summary")
    return root


def _images(page: str) -> list[tuple[str, bytes]]:
    found = re.findall(r'<img src="data:(image/[a-z+]+);base64,([A-Za-z0-9+/=]+)"', page)
    return [(mime, base64.b64decode(data)) for mime, data in found]


def test_run_page_embeds_every_figure_byte_for_byte(runs):
    folder = runs / "png-run"
    page = report_html(folder)
    pngs = sorted(folder.glob("*.png"))
    assert len(pngs) == 7
    embedded = {data for mime, data in _images(page) if mime == "image/png"}
    assert embedded == {p.read_bytes() for p in pngs}
    assert page.index("overview.png") < page.index("tracking.png")  # the overview first


def test_run_page_tables_and_scenario(runs):
    folder = runs / "png-run"
    page = report_html(folder)
    metrics = json.loads((folder / "metrics.json").read_text())
    margin = f"{metrics['min_funnel_margin']:.4g}"  # rounded for reading
    assert (
        f'<td>min funnel margin</td><td class="num">{margin}</td><td>of the funnel width</td>'
        '<td class="key">min_funnel_margin</td>'
    ) in page
    peak = '<td>tracking error: time of the peak</td><td class="num">'
    assert peak in page and '<td class="key">step_info.tracking_error.PeakTime</td>' in page
    held = (folder / "summary.txt").read_text().count("[held] ")
    assert held >= 3 and page.count('<td class="held">held</td>') == held
    # the resolved scenario, escaped (its TOML has quotes, which must not break the page)
    toml = (folder / "scenario.toml").read_text()
    assert "name = &quot;paper-example-2&quot;" in page and len(toml) > 500


def test_page_is_self_contained(runs):
    page = report_html(runs)
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:|//)""", page)
    assert "<script" not in page  # figures open full size with JavaScript off (CSS :target)
    assert "@import" not in page and "url(" not in page
    assert '<meta name="viewport" content="width=device-width, initial-scale=1">' in page


def test_folder_of_runs_lists_each(runs):
    page = report_html(runs)
    assert "2 runs in" in page
    assert '<a href="#run-0">png-run</a>' in page and '<a href="#run-1">svg-run</a>' in page
    mimes = [mime for mime, _ in _images(page)]
    assert mimes.count("image/png") == 7 and mimes.count("image/svg+xml") == 1


def test_cli_report_and_run_record_kept(runs, tmp_path, capsys):
    folder = runs / "png-run"
    assert main(["report", str(folder)]) == 0
    assert (folder / "report.html").read_text().startswith("<!DOCTYPE html>")
    assert is_run_record(folder, "paper-example-2")  # reproduce may still replace it
    assert main(["report", str(runs), "--out", str(tmp_path / "all.html")]) == 0
    assert "wrote" in capsys.readouterr().out
    (tmp_path / "empty").mkdir()
    assert main(["report", str(tmp_path / "empty")]) == 2
    assert "not a run folder" in capsys.readouterr().err
    with pytest.raises(OutputFolderError, match="no such folder"):
        write_report(tmp_path / "missing")


CHECK = """<script>
window.addEventListener("load", () => {
  const imgs = Array.from(document.images);
  const ok = imgs.filter((i) => i.complete && i.naturalWidth > 0).length;
  const d = document.createElement("div");
  d.id = "mtnftc-check";
  d.textContent = `images=${imgs.length} rendered=${ok} ` +
    `overflow=${document.documentElement.scrollWidth > window.innerWidth}`;
  // a click on the first figure opens it full size: over the page, at its own size
  const img = document.images[0], fig = img.closest("figure");
  const before = Math.round(img.getBoundingClientRect().width);
  img.click();
  setTimeout(() => {
    const box = fig.getBoundingClientRect(), style = getComputedStyle(fig);
    const close = fig.querySelector("a.close");
    const view = document.documentElement;  // the view, its scroll bar left out
    const covers = box.left <= 0 && box.top <= 0 && box.right >= view.clientWidth &&
      box.bottom >= view.clientHeight;
    d.textContent += ` | target=${location.hash === "#" + fig.id} ` +
      `fixed=${style.position === "fixed"} ` +
      `covers=${covers} ` +
      `thumb=${before < img.naturalWidth} ` +
      `full=${Math.round(img.getBoundingClientRect().width) === img.naturalWidth} ` +
      `close=${getComputedStyle(close).display !== "none"}`;
    close.click();
    setTimeout(() => {
      d.textContent += ` | closed=${getComputedStyle(fig).position === "static"}`;
      document.body.appendChild(d);
    }, 50);
  }, 50);
});
</script>"""


def _chromium(tmp_path, *args: str) -> subprocess.CompletedProcess:
    profile = tmp_path / f"profile-{len(list(tmp_path.iterdir()))}"
    command = [
        CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
        "--no-first-run", "--disable-background-networking", "--disable-component-update",
        "--disable-sync", f"--user-data-dir={profile}", "--window-size=390,844",
        "--enable-logging=stderr", "--v=0", "--virtual-time-budget=5000", *args,
    ]  # fmt: skip
    return subprocess.run(command, capture_output=True, text=True, timeout=120, check=False)


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed")
def test_page_in_headless_chromium(runs, tmp_path):
    page = report_html(runs).replace("</body>", CHECK + "</body>")
    html_file = tmp_path / "report.html"
    html_file.write_text(page, encoding="utf-8")
    dom = _chromium(tmp_path, "--dump-dom", html_file.as_uri())
    assert dom.returncode == 0, dom.stderr[-2000:]
    console = [ln for ln in dom.stderr.splitlines() if ":CONSOLE" in ln]
    assert not console, console  # no errors (nor any message) in the console
    marker = re.search(r'<div id="mtnftc-check">([^<]*)</div>', dom.stdout)
    assert marker, dom.stdout[-2000:]
    narrow, opened, closed = marker.group(1).split(" | ")
    assert narrow == "images=8 rendered=8 overflow=false"  # narrow: no side scroll
    # clicked, the figure covers the view with its image at its own (full) size
    assert opened == "target=true fixed=true covers=true thumb=true full=true close=true"
    assert closed == "closed=true"
    shot = tmp_path / "phone.png"
    res = _chromium(tmp_path, "--hide-scrollbars", f"--screenshot={shot}", html_file.as_uri())
    assert res.returncode == 0 and shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert shot.stat().st_size > 10_000  # figures, not a blank page


SWEEP_SPEC = """\
scenario = "paper-example-2"
set = ["simulation.t_final=2.0"]
chunk = 4

[[axis]]
path = "actuators.faults[0].time"
values = [0.5, 1.5]

[[axis]]
path = "controller.mu[0]"
values = [5.0, 25.0]
"""


def test_sweep_folder_page(tmp_path):
    pytest.importorskip("pyarrow")
    spec = tmp_path / "sweep.toml"
    spec.write_text(SWEEP_SPEC, encoding="utf-8")
    result = mtnftc.sweep(spec, tmp_path / "sweep")
    table = result.to_pandas()
    page = report_html(tmp_path / "sweep")
    assert f"{len(table)} of 4 variants finished" in page
    kept = int(table["funnel_kept"].sum())
    assert f"funnel kept in {kept} ({100.0 * kept / len(table):.1f} %)" in page
    for status, count in table["status"].value_counts().items():
        assert f"<td>{status}</td><td class='num'>{count}</td>" in page
    low = float(table["min_funnel_margin"].min())
    row = f'<tr><td>min funnel margin</td><td class="num">{low:.4g}</td>'  # readable, rounded
    assert row in page and '<td class="key">min_funnel_margin</td>' in page
    for figure in sorted((tmp_path / "sweep" / "figures").glob("*.png")):
        assert base64.b64encode(figure.read_bytes()).decode("ascii") in page
    assert "controller.mu[0]" in page  # the spec, shown as written
    assert main(["report", str(tmp_path / "sweep")]) == 0
    assert (tmp_path / "sweep" / "report.html").is_file()


def test_compare_folder_page(tmp_path):
    sc = mtnftc.load_scenario("paper-example-1").with_options(t_final=3.0)
    from mtnftc.studies.compare import compare, write_comparison

    cmp = compare(sc, ["mtn-ftc", "no-lock"], timing=False)
    info = {"scenario": sc.name, "controllers": ["mtn-ftc", "no-lock"]}
    folder = write_comparison(cmp, tmp_path / "cmp", info)
    page = report_html(folder)
    assert "paper-example-1: controllers side by side" in page
    for row in cmp.rows:
        assert f"<td>{row['controller']}</td><td>{row['status']}</td>" in page
    for name in ("tracking", "funnel", "inputs"):
        data = (folder / f"{name}.png").read_bytes()
        assert base64.b64encode(data).decode("ascii") in page
    assert page.count("<details>") == 2 and "scenario-no-lock.toml" in page
    assert main(["report", str(folder)]) == 0
    assert (folder / "report.html").is_file()
