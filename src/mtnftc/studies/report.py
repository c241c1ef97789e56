"""One self-contained HTML page for a run folder, or for a folder of run folders.

The page is read from the files a run wrote (nothing is simulated again): the figures
(PNG and SVG, embedded as base64 ``data:`` URIs; PDF figures are listed, not shown), the
metrics (``metrics.json``), the claims check (``summary.txt``), the resolved scenario
(``scenario.toml``) and the provenance (``run.json``). It has no external asset (no
script, font, style sheet or image from anywhere), so it works offline, and its CSS is
responsive: figures shrink to a phone's width, wide tables scroll on their own. Every
value read from the folder is HTML-escaped, whatever its type: a folder's files are
data, never markup.

The page names its maker in its head (:data:`GENERATOR`). :func:`write_report` replaces
an existing file only if it is such a page (a report mtnftc wrote, of any version):
anything else there (``metrics.json``, a page of the user's, a folder, a FIFO) is
refused and left as it is.
"""

from __future__ import annotations

import base64
import html
import json
import os
import re
from pathlib import Path

from mtnftc._base.files import atomic_write_text
from mtnftc.errors import ScenarioError
from mtnftc.output import OutputFolderError, check_output_file
from mtnftc.scenario.reading import plant_labels, toml_dict
from mtnftc.simulation.metrics import metric_name

__all__ = [
    "GENERATOR",
    "REPORT_NAME",
    "check_report_target",
    "is_report",
    "is_run_folder",
    "report_html",
    "write_report",
]

REPORT_NAME = "report.html"
GENERATOR = '<meta name="generator" content="mtnftc report">'
_FOOTER = '<p class="muted">written by mtnftc report</p></body></html>'  # before GENERATOR
IMAGE_TYPES = {".png": "image/png", ".svg": "image/svg+xml"}
READ = 4  # significant digits of a metric in the page's tables (metrics.json has them all)

CSS = """
:root { color-scheme: light; --line: #d0d4da; --muted: #5b6470; }
* { box-sizing: border-box; }
body { margin: 0 auto; max-width: 72rem; padding: 0.75rem; line-height: 1.45;
  font: 16px/1.45 system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; color: #1d232b; }
h1 { font-size: 1.5rem; margin: 0.4rem 0 0.8rem; }
h2 { font-size: 1.25rem; border-bottom: 1px solid var(--line); padding-bottom: 0.2rem; }
h3 { font-size: 1.05rem; margin-top: 1.2rem; }
.status { display: inline-block; padding: 0.05rem 0.5rem; border-radius: 0.8rem;
  font-size: 0.85rem; color: #fff; background: #2f7d32; }
.status.partial, .status.failed { background: #b3261e; }
.muted { color: var(--muted); font-size: 0.9rem; }
.figures { display: grid; gap: 0.75rem;
  grid-template-columns: repeat(auto-fit, minmax(min(100%, 26rem), 1fr)); }
figure { margin: 0; border: 1px solid var(--line); border-radius: 0.3rem; padding: 0.4rem; }
figure img { display: block; width: 100%; height: auto; }
figure a.open { cursor: zoom-in; }
figcaption { font-size: 0.85rem; color: var(--muted); margin-top: 0.2rem; }
figcaption a { margin-left: 0.4rem; }
figure .close { display: none; }
figure:target { position: fixed; inset: 0; z-index: 10; margin: 0; border: 0;
  border-radius: 0; padding: 2.4rem 0.5rem 0.5rem; overflow: auto; background: #fff; }
figure:target img { width: auto; max-width: none; }
figure:target a.open { cursor: default; }
figure:target figcaption { position: fixed; top: 0; left: 0; right: 0; margin: 0;
  padding: 0.5rem; background: #fff; border-bottom: 1px solid var(--line); }
figure:target figcaption a.open { display: none; }
figure:target .close { display: inline; font-weight: 600; }
td.key { color: var(--muted); font-size: 0.8rem; font-family: ui-monospace, monospace; }
.scroll { overflow-x: auto; -webkit-overflow-scrolling: touch; }
table { border-collapse: collapse; font-size: 0.9rem; }
th, td { border: 1px solid var(--line); padding: 0.25rem 0.5rem; text-align: left;
  vertical-align: top; }
td.num { font-variant-numeric: tabular-nums; white-space: nowrap; }
td.held { color: #2f7d32; font-weight: 600; } td.FAILED { color: #b3261e; font-weight: 600; }
pre { background: #f5f6f8; padding: 0.6rem; border-radius: 0.3rem; font-size: 0.82rem;
  white-space: pre-wrap; overflow-wrap: anywhere; }
nav ul { padding-left: 1.2rem; }
@media (max-width: 40rem) { body { font-size: 15px; padding: 0.5rem; } h1 { font-size: 1.25rem; } }
"""


def is_run_folder(folder: str | Path) -> bool:
    """Return whether ``folder`` holds a run (its ``run.json`` and ``metrics.json``)."""
    path = Path(folder)
    return (path / "run.json").is_file() and (path / "metrics.json").is_file()


def is_sweep_folder(folder: str | Path) -> bool:
    """Return whether ``folder`` holds a sweep (``manifest.json`` and ``spec.toml``)."""
    path = Path(folder)
    return (path / "manifest.json").is_file() and (path / "spec.toml").is_file()


def is_compare_folder(folder: str | Path) -> bool:
    """Return whether ``folder`` holds a comparison (``compare.json`` and ``table.csv``)."""
    path = Path(folder)
    return (path / "compare.json").is_file() and (path / "table.csv").is_file()


def report_html(folder: str | Path) -> str:
    """Return the report page of a run, sweep or compare folder, or every run folder inside.

    Raises
    ------
    OutputFolderError
        If ``folder`` is neither a run folder nor a folder holding run folders.
    """
    path = Path(folder)
    if is_run_folder(path):
        run = _load_run(path)
        return _page(run["scenario"], [run])
    if is_sweep_folder(path):
        return _sweep_page(path)
    if is_compare_folder(path):
        return _compare_page(path)
    if not path.is_dir():
        raise OutputFolderError(f"{path}: no such folder")
    runs = [_load_run(p) for p in sorted(path.iterdir()) if p.is_dir() and is_run_folder(p)]
    if not runs:
        raise OutputFolderError(
            f"{path}: not a run folder (no run.json and metrics.json), and no run folder in it"
        )
    count = "1 run" if len(runs) == 1 else f"{len(runs)} runs"
    return _page(f"{count} in {path.name or path}", runs)


def is_report(path: str | Path) -> bool:
    """Return whether ``path`` is a regular file holding a page :func:`report_html` wrote.

    Such a page starts ``<!DOCTYPE html>`` and carries :data:`GENERATOR` in its head (or,
    written before it did, ends with the line that says mtnftc report wrote it). Only
    the first and last few kB are read.
    """
    path = Path(path)
    if not path.is_file():
        return False
    try:
        with path.open("rb") as fh:
            head = fh.read(4096)
            fh.seek(max(fh.seek(0, 2) - 256, 0))
            tail = fh.read()
    except OSError:
        return False
    if not head.startswith(b"<!DOCTYPE html>"):
        return False
    return GENERATOR.encode() in head or tail.rstrip().endswith(_FOOTER.encode())


def check_report_target(target: str | Path) -> Path:
    """Check that a report may be written at ``target`` (nothing is created).

    Raises
    ------
    OutputFolderError
        If ``target`` is a folder, a FIFO, a device..., or an existing file that is not
        a report mtnftc wrote (:func:`is_report`).
    """
    path = check_output_file(target)
    if os.path.lexists(path) and not is_report(path):
        raise OutputFolderError(
            f"{path}: exists and is not a report mtnftc wrote: it is left as it is (choose "
            "another --out, or move it away)"
        )
    return path


def write_report(
    folder: str | Path, out: str | Path | None = None, *, interactive: bool = False
) -> Path:
    """Write :func:`report_html` of ``folder`` to ``out`` (default ``folder/report.html``).

    ``interactive`` adds zoomable, hoverable figures (:func:`_with_interactive`; needs
    Bokeh, else ImportError).

    An existing ``out`` is replaced only if it is a report mtnftc wrote
    (:func:`check_report_target`), checked before the page is built.

    Raises
    ------
    OutputFolderError
        If ``folder`` holds nothing to report on, or ``out`` may not be written.
    """
    target = check_report_target(Path(out) if out is not None else Path(folder) / REPORT_NAME)
    page = report_html(folder)
    if interactive:
        page = _with_interactive(page, Path(folder))
    check_report_target(target)  # again: a file may have appeared while the page was built
    return atomic_write_text(target, page)


# -- the interactive figures (mtnftc report --interactive) ---------------------------------


def _with_interactive(page: str, path: Path) -> str:
    """Return ``page`` with the interactive section of ``path`` before its footer.

    The section (:func:`mtnftc.studies.interactive.interactive_section`) carries Bokeh's
    JavaScript inlined, so the page stays one self-contained file.
    """
    from mtnftc.studies.interactive import interactive_section

    if is_run_folder(path):
        kind = "run"
    elif is_sweep_folder(path):
        kind = "sweep"
    elif is_compare_folder(path):
        kind = "compare"
    else:
        kind = "runs"
    head, footer, tail = page.rpartition(_FOOTER)
    if not footer:  # a page without the footer line: before the end of its body
        head, footer, tail = page.rpartition("</body>")
    return f"{head}{interactive_section(path, kind)}\n{footer}{tail}"


# -- reading a run folder ------------------------------------------------------------------


def _load_run(path: Path) -> dict:
    info = _json(path / "run.json")
    metrics = _json(path / "metrics.json")
    return {
        "path": path,
        "info": info,
        "metrics": metrics,
        "scenario": str(info.get("scenario") or path.name),
        "summary": _text(path / "summary.txt"),
        "toml": _text(path / "scenario.toml"),
        "figures": _figure_files(path),
    }


def _json(path: Path) -> dict:
    try:
        value = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise OutputFolderError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(value, dict):
        raise OutputFolderError(f"{path}: not a JSON object")
    return value


def _text(path: Path) -> str:
    return path.read_text(encoding="utf-8", errors="replace") if path.is_file() else ""


def _figure_files(path: Path) -> list[Path]:
    """Return the figure files in the figure set's order (overview first), then the rest."""
    from mtnftc.simulation.plotting import FIGURES

    order = {name: i for i, name in enumerate(("overview", *FIGURES[:-1]))}

    def key(p: Path) -> tuple[int, str]:
        stem = p.stem.split("-", 1)[1] if p.stem.startswith("fig") and "-" in p.stem else p.stem
        return order.get(stem, len(order)), p.name

    files = [p for p in path.iterdir() if p.suffix in (*IMAGE_TYPES, ".pdf") and p.is_file()]
    return sorted(files, key=key)


# -- a sweep folder ------------------------------------------------------------------------

# The metrics a sweep page summarises (min, median, max over the finished variants).
SWEEP_METRICS = (
    "min_funnel_margin",
    "rms_tracking_error",
    "max_abs_tracking_error",
    "control_energy",
    "max_abs_state",
    "n_steps",
)


def _sweep_page(path: Path) -> str:
    """Return the page of a sweep: counts, metric ranges, figures, sensitivity, spec."""
    from mtnftc.studies.sweep.store import read_sweep

    manifest = _json(path / "manifest.json")
    table = read_sweep(path)
    state = manifest.get("state", {}) if isinstance(manifest.get("state"), dict) else {}
    total = state.get("total", manifest.get("variants", len(table)))
    kept = int(table["funnel_kept"].fillna(False).astype(bool).sum()) if len(table) else 0
    counts = table["status"].value_counts().to_dict() if len(table) else {}
    rows = [f"<tr><td>{_e(k)}</td><td class='num'>{_e(v)}</td></tr>" for k, v in counts.items()]
    summary = (
        f'<p class="muted">{len(table)} of {_e(total)} variants finished; funnel kept in '
        f"{kept} ({100.0 * kept / max(len(table), 1):.1f} %)</p>"
        f'<div class="scroll"><table><tr><th>status</th><th>variants</th></tr>'
        f"{''.join(rows)}</table></div>"
    )
    stats = []
    for name in SWEEP_METRICS:
        if name in table and len(table):
            col = table[name].astype(float)
            cells = "".join(f'<td class="num">{_e(_num(float(v), READ))}</td>'
                            for v in (col.min(), col.median(), col.max()))  # fmt: skip
            stats.append(
                f"<tr><td>{_e(_label(name))}</td>{cells}<td>{_e(_unit(name))}</td>"
                f'<td class="key">{_e(name)}</td></tr>'
            )
    ranges = (
        '<div class="scroll"><table><tr><th>metric</th><th>min</th><th>median</th>'
        f"<th>max</th><th>unit</th><th>column</th></tr>{''.join(stats)}</table></div>"
    )
    figures = sorted((path / "figures").glob("*")) if (path / "figures").is_dir() else []
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        GENERATOR,
        f"<title>sweep {_e(path.name)} - mtnftc report</title>",
        f"<style>{CSS}</style></head><body>",
        f"<h1>sweep {_e(path.name)}</h1>",
        "<h2>Variants</h2>",
        summary,
        "<h2>Metrics over the variants</h2>",
        ranges,
        _figures(figures),
        *_csv_section(path / "sensitivity.csv", "Sensitivity (Sobol indices)"),
        *_csv_section(path / "boundary.csv", "Funnel boundary"),
        "<details><summary>Sweep spec (spec.toml)</summary>",
        f"<pre>{_e(_text(path / 'spec.toml'))}</pre></details>",
        "<details><summary>Resolved base scenario (scenario.toml)</summary>",
        f"<pre>{_e(_text(path / 'scenario.toml'))}</pre></details>",
        _FOOTER,
    ]
    return "\n".join(parts) + "\n"


def _compare_page(path: Path) -> str:
    """Return the page of a comparison: the table, the overlaid figures, each scenario."""
    info = _json(path / "compare.json")
    name = _e(info.get("scenario", path.name))
    figures = [path / f"{n}.png" for n in ("tracking", "funnel", "inputs")]
    scenarios = [
        f"<details><summary>{_e(p.stem.removeprefix('scenario-'))} ({_e(p.name)})</summary>"
        f"<pre>{_e(_text(p))}</pre></details>"
        for p in sorted(path.glob("scenario-*.toml"))
    ]
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        GENERATOR,
        f"<title>compare {name} - mtnftc report</title>",
        f"<style>{CSS}</style></head><body>",
        f"<h1>{name}: controllers side by side</h1>",
        f'<p class="muted">{_e(_listed(info.get("controllers", [])))}</p>',
        *_compare_table(info, path),
        _figures([p for p in figures if p.is_file()]),
        "<h3>Scenarios</h3>",
        *scenarios,
        _FOOTER,
    ]
    return "\n".join(parts) + "\n"


def _compare_table(info: dict, path: Path) -> list[str]:
    """Return a comparison's table for reading: 4 significant digits, in a box that scrolls.

    The rows come from ``compare.json`` (an older folder without them: ``table.csv`` as
    it is); ``table.csv`` and ``compare.json`` keep every digit.
    """
    rows = [r for r in info.get("rows") or [] if isinstance(r, dict)]
    if not rows:
        return _csv_section(path / "table.csv", "The table")
    from mtnftc.studies.compare import cell

    cols = list(dict.fromkeys(c for r in rows for c in r))
    head = "".join(f"<th>{_e(c)}</th>" for c in cols)
    body = "".join(
        "<tr>"
        + "".join(
            f'<td class="num">{_e(cell(r.get(c)))}</td>'
            if isinstance(r.get(c), int | float) and not isinstance(r.get(c), bool)
            else f"<td>{_e(cell(r.get(c)))}</td>"
            for c in cols
        )
        + "</tr>"
        for r in rows
    )
    return [
        "<h3>The table</h3>",
        '<p class="muted">4 significant digits (table.csv and compare.json hold every '
        "digit); a wide table scrolls in its box</p>",
        f'<div class="scroll"><table><tr>{head}</tr>{body}</table></div>',
    ]


def _csv_section(path: Path, title: str) -> list[str]:
    """Return a CSV file of the sweep as a table (nothing if it is not there)."""
    import csv

    if not path.is_file():
        return []
    with path.open(encoding="utf-8", newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        return []
    head = "".join(f"<th>{_e(c)}</th>" for c in rows[0])
    body = "".join(
        "<tr>" + "".join(f"<td>{_e(c)}</td>" for c in row) + "</tr>" for row in rows[1:]
    )
    return [
        f"<h3>{_e(title)}</h3>",
        f'<div class="scroll"><table><tr>{head}</tr>{body}</table></div>',
    ]


# -- writing the page ----------------------------------------------------------------------


def _page(title: str, runs: list[dict]) -> str:
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        GENERATOR,
        f"<title>{_e(title)} - mtnftc report</title>",
        f"<style>{CSS}</style></head><body>",
        f"<h1>{_e(title)}</h1>",
    ]
    if len(runs) > 1:
        parts.append(_contents(runs))
    parts += [_run_section(run, i) for i, run in enumerate(runs)]
    parts.append(_FOOTER)
    return "\n".join(parts) + "\n"


def _contents(runs: list[dict]) -> str:
    rows = ["<nav><ul>"]
    for i, run in enumerate(runs):
        m = run["metrics"]
        rows.append(
            f'<li><a href="#run-{i}">{_e(run["path"].name)}</a> ({_e(run["scenario"])}): '
            f"{_status_badge(m)} {_e(_claims_line(run['summary']))}</li>"
        )
    return "\n".join([*rows, "</ul></nav>"])


def _run_section(run: dict, index: int) -> str:
    m, info = run["metrics"], run["info"]
    head = (
        f'<section id="run-{index}"><h2>{_e(run["path"].name)} {_status_badge(m)}</h2>'
        f'<p class="muted">scenario {_e(run["scenario"])}; {_e(m.get("message", ""))}; '
        f"t = 0..{_e(_num(m.get('t_end')))} s of {_e(_num(m.get('t_final')))} s; "
        f"engine {_e(m.get('engine', info.get('engine', '')))}; "
        f"mtnftc {_e(info.get('mtnftc_version', '?'))}</p>"
    )
    return "\n".join(
        [
            head,
            _figures(run["figures"], f"run-{index}-fig"),
            "<h3>Claims</h3>",
            _claims_table(run["summary"]),
            "<h3>Metrics</h3>",
            _metrics_table(m, _labels(run["toml"])),
            "<h3>Summary</h3>",
            f"<pre>{_e(run['summary'])}</pre>",
            "<details><summary>Resolved scenario (scenario.toml)</summary>",
            f"<pre>{_e(run['toml'])}</pre></details>",
            "<details><summary>Provenance (run.json)</summary>",
            f"<pre>{_e(json.dumps(info, indent=2))}</pre></details>",
            "</section>",
        ]
    )


def _figures(files: list[Path], prefix: str = "fig") -> str:
    """Return the figures, each opening full size on a click (``prefix``: their ids').

    A figure is its own full-size view: its image links to the figure's id, and the
    CSS shows the figure ``:target`` over the page, the image at its own size (in a view
    that scrolls), with a link back to where it was. No script: it works with
    JavaScript off, and each image is in the page once.
    """
    shown = [p for p in files if p.suffix in IMAGE_TYPES]
    other = [p for p in files if p.suffix not in IMAGE_TYPES]
    out = ["<h3>Figures</h3>"] if files else []
    if shown:
        out.append('<div class="figures">')
        for k, p in enumerate(shown):
            data = base64.b64encode(p.read_bytes()).decode("ascii")
            name, here = f"{prefix}-{k}", f"{prefix}-{k}-cell"
            out.append(
                f'<div class="cell" id="{here}"><figure id="{name}">'
                f'<a class="open" href="#{name}" title="open full size">'
                f'<img src="data:{IMAGE_TYPES[p.suffix]};base64,{data}" '
                f'alt="{_e(p.stem)}" loading="eager"></a>'
                f'<figcaption>{_e(p.name)} <a class="open" href="#{name}">full size</a>'
                f'<a class="close" href="#{here}">close</a></figcaption></figure></div>'
            )
        out.append("</div>")
    if other:
        names = ", ".join(p.name for p in other)
        out.append(f'<p class="muted">not embedded (PDF): {_e(names)}</p>')
    return "\n".join(out)


def _claims_table(summary: str) -> str:
    rows = []
    for line in summary.splitlines():
        text = line.strip()
        for tag in ("held", "FAILED"):
            if text.startswith(f"[{tag}] "):
                claim = _e(text[len(tag) + 3 :])
                rows.append(f'<tr><td class="{tag}">{tag}</td><td>{claim}</td></tr>')
    if not rows:
        return '<p class="muted">no claims check recorded</p>'
    body = "\n".join(rows)
    return f'<div class="scroll"><table><tr><th>result</th><th>claim</th></tr>{body}</table></div>'


def _claims_line(summary: str) -> str:
    lines = [ln for ln in summary.splitlines() if ln.startswith("status:")]
    return lines[-1] if lines else ""


def _metrics_table(metrics: dict, labels: dict | None = None) -> str:
    """Return the metrics by their readable names, rounded for reading, with units and keys.

    ``labels`` (:func:`_labels`): the run's input names and its output's, states' and
    inputs' units, which take the place of ``u_j`` and of the registry's "y's unit".
    """
    labels = labels or {}
    rows = [
        f'<tr><td>{_e(_label(key, labels))}</td><td class="num">{_e(_value(value, READ))}</td>'
        f'<td>{_e(_unit(key, labels))}</td><td class="key">{_e(key)}</td></tr>'
        for key, value in _flatten(metrics)
    ]
    body = "\n".join(rows)
    return (
        '<div class="scroll"><table><tr><th>metric</th><th>value</th><th>unit</th>'
        f"<th>key (metrics.json)</th></tr>{body}</table></div>"
    )


def _labels(toml_text: str) -> dict:
    """Return the ``[plant]`` names and units of a run's ``scenario.toml`` that the tables use.

    ``inputs``: the input names (empty: none given); ``y``, ``x``, ``u``: the unit of the
    output (the first state's), of the states and of the inputs, where the file gives one
    (the states' and the inputs' only if they all share it). Nothing for a file that
    does not parse: the registry's generic names stay.
    """
    try:
        given = plant_labels(toml_dict(toml_text, "scenario.toml"))
    except ScenarioError:
        return {}

    def shared(units: tuple[str, ...]) -> str:
        return units[0] if units and units[0] and len(set(units)) == 1 else ""

    units = given["units"]
    return {
        "inputs": list(given["input_names"]),
        "y": units[0] if units else "",
        "x": shared(units),
        "u": shared(given["input_units"]),
    }


_INPUT_METRIC = re.compile(r"(max_abs_input|max_abs_actuator_output)_(\d+)")


def _label(key: str, labels: dict | None = None) -> str:
    """Return a metric's readable name (:data:`~mtnftc.simulation.metrics.METRIC_NAMES`).

    With the run's input names (``labels``, :func:`_labels`): ``max |coolant| (command)``
    for ``max |u_1| (command)``.
    """
    entry = metric_name(key)
    name = entry[0] if entry else key
    names = (labels or {}).get("inputs", [])
    found = _INPUT_METRIC.fullmatch(key)
    if names and found and 0 < int(found.group(2)) <= len(names):
        j = int(found.group(2))
        return name.replace(f"u_{j}", names[j - 1]).replace(f"v_{j}", names[j - 1])
    if names and key in ("max_abs_input", "max_abs_actuator_output"):
        return f"{name}: {', '.join(names)}"
    return name


def _unit(key: str, labels: dict | None = None) -> str:
    """Return a metric's unit, the registry's generic one made the run's (``labels``)."""
    entry = metric_name(key)
    unit = entry[1] if entry else ""
    for generic, mark in (("y's unit", "y"), ("x's unit", "x"), ("u's unit", "u")):
        given = (labels or {}).get(mark, "")
        if given and generic in unit:
            power = unit != generic  # u's unit^2 s: a compound unit
            unit = unit.replace(generic, f"({given})" if power and "/" in given else given)
    return unit


def _flatten(value: object, prefix: str = "") -> list[tuple[str, object]]:
    """Return (dotted key, leaf) pairs of nested dicts; an empty dict is one ``-`` leaf."""
    if isinstance(value, dict) and value:
        out = []
        for key, item in value.items():
            out += _flatten(item, f"{prefix}.{key}" if prefix else str(key))
        return out
    return [(prefix, "-" if value == {} else value)]


def _value(value: object, digits: int = 6) -> str:
    if isinstance(value, list):
        return ", ".join(_value(v, digits) for v in value)
    if value is None:
        return "-"
    return _num(value, digits) if isinstance(value, float) else str(value)


def _num(value: object, digits: int = 6) -> str:
    """Return a number as text (``digits`` significant), anything else as ``str``: to escape.

    Rounded for reading (``digits`` below 6), a number from ``10**digits`` to 1e9 is
    shown to its units (22803, not 2.28e+04).
    """
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return str(value)
    if digits < 6 and 10**digits <= abs(value) < 1e9:  # to its units, not 2.988e+04
        return f"{value:.0f}"
    return f"{value:.{digits}g}"


def _listed(value: object) -> str:
    """Return a list's items joined by commas, anything else as ``str``: to escape."""
    return ", ".join(map(str, value)) if isinstance(value, list) else str(value)


def _status_badge(metrics: dict) -> str:
    status = str(metrics.get("status", "unknown"))
    kind = "" if status == "completed" else " partial"
    return f'<span class="status{kind}">{_e(status)}</span>'


def _e(text: object) -> str:
    return html.escape(str(text), quote=True)
