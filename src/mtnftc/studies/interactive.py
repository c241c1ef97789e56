"""The interactive figures of ``mtnftc report --interactive``: runs, comparisons, sweeps.

:func:`interactive_section` returns one HTML section for a folder ``mtnftc report``
reads, with Bokeh's JavaScript inlined once (:mod:`mtnftc.simulation.interactive`), so
that the page stays one self-contained file that works offline:

- a run folder (or each run of a folder of runs): the panels of
  :func:`mtnftc.simulation.interactive.run_figures` from its ``timeseries.csv``, with
  the fault times of its ``scenario.toml`` and the status of its ``metrics.json``;
- a comparison folder: the output, the tracking error in the funnel and the first
  actuator's output of every controller overlaid, one line each, hidden by a click on
  its legend entry. A comparison keeps no time series, so these are simulated again
  from its ``scenario-<controller>.toml`` files (the compiled engine, milliseconds
  each); the table above them is the one the comparison wrote;
- a sweep folder: every axis against the smallest funnel margin and the RMS tracking
  error, one point per finished variant (blue: funnel kept, red: not), its parameters,
  status and metrics in the hover.
"""

from __future__ import annotations

import html
import json
from pathlib import Path

import numpy as np

from mtnftc.output import OutputFolderError
from mtnftc.simulation.interactive import (
    PALETTE,
    TOOLS,
    bokeh_script,
    event_data,
    figure_labels,
    panel_data,
    require_bokeh,
    result_data,
    result_labels,
    run_figures,
    scatter_grid,
    standalone_html,
)

__all__ = ["KINDS", "SWEEP_METRICS", "interactive_section", "read_series"]

SWEEP_METRICS = ("min_funnel_margin", "rms_tracking_error")
HEAD = (
    '<section id="interactive"><h2>Interactive figures</h2>'
    '<p class="muted">drag to pan, draw a box to zoom (or choose the wheel-zoom tool '
    "in the toolbar and scroll), hover for the values; the panels of a run share their "
    "time axis; a click on a legend entry hides its line; the reset tool brings the whole "
    "run back</p>"
)


KINDS = ("run", "runs", "sweep", "compare")
_FAULTS = ("actuator fault", "external fault")


def interactive_section(folder: str | Path, kind: str) -> str:
    """Return the interactive section of ``folder``'s report page (one ``<section>``).

    ``kind`` is what :mod:`mtnftc.studies.report` found the folder to be: ``run``,
    ``runs`` (a folder of run folders), ``sweep`` or ``compare``.

    Raises
    ------
    ImportError
        If Bokeh is not installed (one line naming the extra).
    OutputFolderError
        If a run's ``timeseries.csv`` cannot be read.
    """
    require_bokeh()
    path = Path(folder)
    if kind == "run":
        parts = [_run_part(path, heading=False)]
    elif kind == "sweep":
        parts = [_sweep_part(path)]
    elif kind == "compare":
        parts = [_compare_part(path)]
    elif kind == "runs":
        runs = [p for p in sorted(path.iterdir()) if _has_series(p)]
        parts = [_run_part(p, heading=True) for p in runs]
    else:
        raise ValueError(f"kind: expected one of {', '.join(KINDS)}, got {kind!r}")
    return "\n".join([HEAD, bokeh_script(), *parts, "</section>"])


# -- a run folder --------------------------------------------------------------------------


def read_series(path: Path) -> dict[str, np.ndarray]:
    """Return the columns of a run's ``timeseries.csv`` by name."""
    try:
        with path.open(encoding="utf-8") as fh:
            names = fh.readline().strip().split(",")
            values = np.loadtxt(fh, delimiter=",", ndmin=2)
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise OutputFolderError(f"{path}: cannot read the time series ({exc})") from None
    if values.shape[1] != len(names) or "t" not in names:
        raise OutputFolderError(f"{path}: not a time series of mtnftc (columns {names[:3]}...)")
    return {name: values[:, i] for i, name in enumerate(names)}


def _has_series(path: Path) -> bool:
    return all((path / name).is_file() for name in ("run.json", "metrics.json", "timeseries.csv"))


def _count(names, prefix: str) -> int:
    """Return how many of ``<prefix>1``, ``<prefix>2``, ... are in ``names``, in a row."""
    count = 0
    while f"{prefix}{count + 1}" in names:
        count += 1
    return count


def _fault_times(path: Path) -> tuple[list[float], float | None, float | None, dict]:
    """Return a run's actuator-fault times, external-fault time, t_final and labels.

    Read from its ``scenario.toml``: the labels are :func:`figure_labels` of its
    ``[plant]`` names and units (none if the file has none or cannot be read).
    """
    from mtnftc.errors import ScenarioError
    from mtnftc.scenario.reading import plant_labels, read_scenario_dict

    try:
        data, _ = read_scenario_dict(path)
    except (ScenarioError, OSError):
        return [], None, None, {}
    labels = figure_labels(**plant_labels(data))
    faults = data.get("actuators", {}).get("faults", [])
    times = [float(f["time"]) for f in faults if isinstance(f, dict) and "time" in f]
    ext = data.get("plant", {}).get("external_fault")
    ext_time = float(ext["time"]) if isinstance(ext, dict) and "time" in ext else None
    t_final = data.get("simulation", {}).get("t_final")
    return times, ext_time, float(t_final) if isinstance(t_final, (int, float)) else None, labels


def _run_part(path: Path, heading: bool) -> str:
    series = read_series(path / "timeseries.csv")
    status = _status(path)
    times, ext, t_final, labels = _fault_times(path / "scenario.toml")
    events = event_data(
        series["t"],
        series.get("sigma", np.ones_like(series["t"])),
        times,
        ext,
        None if status == "completed" else status,
    )
    names = series.keys()
    try:
        panels = panel_data(series, _count(names, "x"), _count(names, "v"))
    except KeyError as exc:
        raise OutputFolderError(
            f"{path / 'timeseries.csv'}: no column {exc}: not a time series of mtnftc"
        ) from None
    grid = run_figures(
        panels, events, t_final=t_final if status == "completed" else None, labels=labels
    )
    title = f"<h3>{html.escape(path.name)}</h3>" if heading else ""
    return title + standalone_html(grid, script=False)


def _status(path: Path) -> str:
    try:
        return str(json.loads((path / "metrics.json").read_text(encoding="utf-8"))["status"])
    except (OSError, ValueError, KeyError, TypeError):
        return "unknown"


# -- a comparison folder -------------------------------------------------------------------


def _compare_part(path: Path) -> str:
    from bokeh.layouts import gridplot
    from bokeh.models import HoverTool, Range1d
    from bokeh.plotting import figure

    from mtnftc.scenario.files import load_scenario
    from mtnftc.simulation.simulate import simulate

    runs = []
    for file in sorted(path.glob("scenario-*.toml")):
        label = file.stem.removeprefix("scenario-")
        runs.append((label, simulate(load_scenario(file))))
    if not runs:
        return '<p class="muted">no scenario-*.toml files: nothing to draw</p>'
    t_final = max(r.scenario.simulation.t_final for _, r in runs)
    _, events = result_data(runs[0][1])  # the fault times are the scenario's, not a run's
    keep = [kind in _FAULTS for kind in events["kind"]]
    faults = {k: [v for v, on in zip(col, keep, strict=True) if on] for k, col in events.items()}
    x_range = Range1d(0.0, t_final)
    labels = result_labels(runs[0][1])
    specs = (
        ("output y of each controller", "y", labels.get("tracking", "y").replace(", y_d", "")),
        (
            "tracking error gamma of each controller in the funnel",
            "gamma",
            labels.get("funnel", "gamma"),
        ),
        ("actuator 1's output of each controller", "v1", labels.get("v1", "v1")),
    )
    figures = []
    for title, column, label in specs:
        fig = figure(
            title=title,
            height=280,
            sizing_mode="stretch_width",
            x_range=x_range,
            tools=TOOLS,
            x_axis_label="time t [s]",
            y_axis_label=label,
        )
        first = runs[0][1]
        fig.vspan(x="x", source=faults, line_color="color", line_dash="dashed", line_alpha=0.6)
        if column == "y":
            fig.line(
                first.t,
                first["y_d"],
                color="black",
                line_dash="dashed",
                legend_label="reference y_d",
            )
        if column == "gamma":
            fig.line(
                first.t,
                first["funnel_upper"],
                color="#888",
                line_dash="dashed",
                legend_label="funnel",
            )
            fig.line(
                first.t,
                first["funnel_lower"],
                color="#888",
                line_dash="dashed",
                legend_label="funnel",
            )
        lines = []
        for i, (name, r) in enumerate(runs):
            data = panel_data({"t": r.t, **{k: r[k] for k in r.names}}, r.scenario.n, 1)
            group = "tracking" if column == "y" else "funnel" if column == "gamma" else "inputs"
            source = {
                "t": data[group]["t"],
                "value": data[group][column],
                "controller": [name] * len(data[group]["t"]),
            }
            lines.append(
                fig.line(
                    "t",
                    "value",
                    source=source,
                    line_width=1.5,
                    color=PALETTE[i % len(PALETTE)],
                    legend_label=f"{name} ({r.status})",
                )
            )
        tips = [("controller", "@controller"), ("t", "@t{0.000}"), (label, "@value{0.0000}")]
        fig.add_tools(HoverTool(renderers=lines, tooltips=tips))
        fig.legend.click_policy = "hide"
        fig.legend.background_fill_alpha = 0.7
        figures.append(fig)
    grid = gridplot(figures, ncols=1, sizing_mode="stretch_width", merge_tools=True)
    note = (
        '<p class="muted">simulated again from the scenario-*.toml files of the '
        "comparison (it keeps no time series)</p>"
    )
    return note + standalone_html(grid, script=False)


# -- a sweep folder ------------------------------------------------------------------------


def _sweep_part(path: Path) -> str:
    from mtnftc.studies.sweep.store import read_manifest, read_sweep

    table = read_sweep(path)
    plan = read_manifest(path).get("plan", {})
    axes = [a["path"] for a in plan.get("axes", []) if a.get("path") in table]
    axes = [a for a in axes if table[a].dtype.kind in "fiub"]
    if not len(table) or not axes:
        return '<p class="muted">no finished variant with a numeric axis: nothing to draw</p>'
    kept = table["funnel_kept"].fillna(False).astype(bool).to_numpy()
    grid = scatter_grid(
        {a: table[a].astype(float).to_numpy() for a in axes},
        {m: table[m].astype(float).to_numpy() for m in SWEEP_METRICS if m in table},
        table["status"].astype(str).tolist(),
        kept,
    )
    note = (
        f'<p class="muted">{len(table)} finished variants, one point each; blue: funnel '
        "kept, red: not</p>"
    )
    return note + standalone_html(grid, script=False)
