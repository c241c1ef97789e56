"""Interactive figures of a run: zoomable, hoverable, self-contained (Bokeh).

The static figure set (:mod:`mtnftc.simulation.plotting`) is for papers and files; these
are for looking: every panel pans and zooms (wheel, box), a hover shows the values under
the cursor, and the panels share their time axis, so that zooming one zooms them all.

========== ==================================================================
panel      content
========== ==================================================================
tracking   the output y and the reference y_d
funnel     the tracking error gamma between -s_min xi and s_max xi
inputs     the actuator outputs v_1..v_p
states     the states x_2..x_n
switching  the switching signal sigma(t)
========== ==================================================================

Switching instants (up to :data:`MAX_SWITCH_LINES`), actuator-fault and external-fault
times, and a partial run's end are vertical lines on every panel, as on the static
figures.

The figures are made from plain arrays (:func:`panel_data`, :func:`event_data`), so
that a run folder's ``timeseries.csv`` draws the same figures as a
:class:`~mtnftc.simulation.result.SimulationResult` (:func:`result_data`), and the
explorer (:mod:`mtnftc.studies.explore`) replaces the data of the figures it shows.
Each panel's data is a Bokeh ``ColumnDataSource`` named ``mtnftc-<panel>`` (and
``mtnftc-events``), so that a page's script (or a test) finds it by name.

:func:`standalone_html` returns a figure as HTML with Bokeh's JavaScript inlined
(:func:`bokeh_script`: about 1.3 MB, once per page): no script, style sheet or font
from anywhere, so a page works offline and a saved notebook keeps its figures. Bokeh is
optional (``pip install "mtnftc[interactive]"``); :func:`require_bokeh` says so in
one line when it is missing.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from mtnftc.simulation.batch import BatchResult
    from mtnftc.simulation.result import SimulationResult

__all__ = [
    "MAX_POINTS",
    "NOTEBOOK_FIGURES",
    "PANELS",
    "batch_html",
    "bokeh_available",
    "bokeh_script",
    "event_data",
    "figure_labels",
    "notebook_html",
    "panel_data",
    "require_bokeh",
    "result_data",
    "result_labels",
    "run_figures",
    "scatter_grid",
    "standalone_html",
]

PANELS = ("tracking", "funnel", "inputs", "states", "switching")
MAX_POINTS = 20_000  # per line: longer series are thinned (every k-th point) for the browser
MAX_SWITCH_LINES = 200  # past this many switching instants, lines would hide the data
PALETTE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2")
EVENT_COLORS = {
    "switching": "#ff7f0e",
    "actuator fault": "#404040",
    "external fault": "#8c564b",
    "stopped": "#d62728",
}
TOOLS = "pan,box_zoom,wheel_zoom,reset,save"
NOTEBOOK_FIGURES = True  # the notebook reprs add the interactive figures (with Bokeh)
MISSING = "interactive figures need bokeh: python -m pip install 'mtnftc[interactive]'"


def bokeh_available() -> bool:
    """Return whether Bokeh (3.4 or later) can be imported."""
    try:
        require_bokeh()
    except ImportError:
        return False
    return True


def require_bokeh() -> None:
    """Raise ImportError, in one line naming the extra, if Bokeh 3.4+ is not installed."""
    try:
        import bokeh
    except ImportError:
        raise ImportError(MISSING) from None
    major, minor = (int(x) for x in bokeh.__version__.split(".")[:2])
    if (major, minor) < (3, 4):
        raise ImportError(f"{MISSING} (bokeh {bokeh.__version__} is older than 3.4)")


# -- the data ------------------------------------------------------------------------------


def panel_data(series: Mapping[str, np.ndarray], n: int, p: int) -> dict[str, dict]:
    """Return each panel's columns (``t`` and its lines) from a run's named series.

    ``series`` maps ``t`` and the names of :attr:`SimulationResult.names` (or the columns
    of ``timeseries.csv``) to arrays; ``n`` and ``p`` are the numbers of states and
    actuators. Series longer than :data:`MAX_POINTS` are thinned.
    """
    t = np.asarray(series["t"], dtype=float)
    step = max(1, -(-t.size // MAX_POINTS))

    def cols(**names: str) -> dict:
        out = {"t": t[::step]}
        out.update({k: np.asarray(series[v], dtype=float)[::step] for k, v in names.items()})
        return out

    return {
        "tracking": cols(y="y", y_d="y_d"),
        "funnel": cols(gamma="gamma", lower="funnel_lower", upper="funnel_upper"),
        "inputs": cols(**{f"v{j}": f"v{j}" for j in range(1, p + 1)}),
        "states": cols(**{f"x{i}": f"x{i}" for i in range(2, n + 1)}),
        "switching": cols(sigma="sigma"),
    }


def event_data(
    t: np.ndarray,
    sigma: np.ndarray,
    fault_times: Sequence[float] = (),
    external_time: float | None = None,
    stopped: str | None = None,
) -> dict[str, list]:
    """Return the vertical lines of a run: ``x`` (time), ``kind``, ``color``.

    The switching instants (where ``sigma`` changes; none past
    :data:`MAX_SWITCH_LINES`), the actuator-fault times and the external fault's that
    the run reached, and, if ``stopped`` names a status, the run's end.
    """
    t, sigma = np.asarray(t, dtype=float), np.asarray(sigma, dtype=float)
    t_end = float(t[-1]) if t.size else 0.0
    switches = np.unique(t[1:][np.diff(sigma) != 0]) if t.size > 1 else np.empty(0)
    lines: list[tuple[float, str]] = []
    if switches.size <= MAX_SWITCH_LINES:
        lines += [(float(x), "switching") for x in switches]
    lines += [(float(x), "actuator fault") for x in sorted(set(fault_times)) if x <= t_end]
    if external_time is not None and external_time <= t_end:
        lines.append((float(external_time), "external fault"))
    if stopped:
        lines.append((t_end, "stopped"))
    return {
        "x": [x for x, _ in lines],
        "kind": [k for _, k in lines],
        "color": [EVENT_COLORS[k] for _, k in lines],
    }


def result_data(result: SimulationResult) -> tuple[dict[str, dict], dict[str, list]]:
    """Return :func:`panel_data` and :func:`event_data` of a run."""
    sc = result.scenario
    series = {"t": result.t, **{name: result[name] for name in result.names}}
    ext = sc.plant.external_fault
    events = event_data(
        result.t,
        result["sigma"],
        sc.actuators.times,
        None if ext is None else ext.time,
        None if result.status == "completed" else result.status,
    )
    return panel_data(series, sc.n, sc.p), events


def figure_labels(
    names: Sequence[str] = (),
    units: Sequence[str] = (),
    input_names: Sequence[str] = (),
    input_units: Sequence[str] = (),
    mode_names: Sequence[str] = (),
) -> dict:
    """Return the labels :func:`run_figures` takes from a plant's names and units.

    The arguments are ``[plant] names``, ``units``, ``input_names``, ``input_units`` and
    ``mode_names`` (empty where not given). The result maps a column (``v1``, ``x2``,
    ``y``) to its legend, a panel (``inputs``) to its y axis label, and ``"modes"`` to
    the mode ticks' labels; a label not given keeps its default, so without names and
    units the dict is empty and the figures are as they always were.
    """
    out: dict = {}
    if names:
        out["y"] = f"output y = x1 ({names[0]})"
        out.update({f"x{i}": f"x{i}: {name}" for i, name in enumerate(names, start=1)})
    if input_names:
        out.update({f"v{j}": f"v{j} ({name})" for j, name in enumerate(input_names, start=1)})
    if units and units[0]:
        out["tracking"], out["funnel"] = f"y, y_d [{units[0]}]", f"gamma [{units[0]}]"
    _units(
        out,
        "states",
        "x_i",
        {f"x{i}": (u, f"x{i}") for i, u in enumerate(units, start=1) if i > 1},
    )
    inputs = {f"v{j}": (u, f"v{j} (actuator {j})") for j, u in enumerate(input_units, start=1)}
    _units(out, "inputs", "v_j", inputs)
    if mode_names:
        out["modes"] = {k: f"{name} ({k})" for k, name in enumerate(mode_names, start=1)}
    return out


def _units(out: dict, panel: str, axis: str, lines: Mapping[str, tuple[str, str]]) -> None:
    """Put the units of a panel's ``lines`` (column: unit, default legend) into ``out``.

    One unit shared by every line goes on the y axis; units apart go in each legend.
    """
    shared = {unit for unit, _ in lines.values()}
    if len(shared) == 1 and "" not in shared:
        out[panel] = f"{axis} [{shared.pop()}]"
        return
    for key, (unit, default) in lines.items():
        if unit:
            out[key] = f"{out.get(key, default)} [{unit}]"


def result_labels(result: SimulationResult) -> dict:
    """Return :func:`figure_labels` of a run's plant."""
    pl = result.scenario.plant
    return figure_labels(pl.names, pl.units, pl.input_names, pl.input_units, pl.mode_names)


# -- the figures ---------------------------------------------------------------------------


def run_figures(
    panels: Mapping[str, dict],
    events: Mapping[str, list],
    *,
    t_final: float | None = None,
    names: Sequence[str] = PANELS,
    height: int = 250,
    scroll_zoom: bool = False,
    labels: Mapping | None = None,
):
    """Return the panels ``names`` of a run as a Bokeh grid (two columns, one time axis).

    ``panels`` and ``events`` are :func:`panel_data` and :func:`event_data` (or
    :func:`result_data`); ``t_final`` fixes the initial time axis (default: the data's).
    With ``scroll_zoom`` the scroll wheel zooms at once (an app's page); without, a page
    scrolls past the figures until the wheel-zoom tool is chosen in the toolbar.
    ``labels`` (:func:`figure_labels`, :func:`result_labels`) names the lines, axes and
    modes by the plant's names and units.
    """
    require_bokeh()
    from bokeh.layouts import gridplot
    from bokeh.models import ColumnDataSource, HoverTool, Range1d
    from bokeh.plotting import figure

    t = panels["tracking"]["t"]
    end = float(t_final) if t_final is not None else float(t[-1]) if len(t) else 1.0
    x_range = Range1d(0.0, end if end > 0 else 1.0)
    ev = ColumnDataSource(dict(events), name="mtnftc-events")
    labels = labels or {}
    figures = []
    for name in names:
        source = ColumnDataSource(dict(panels[name]), name=f"mtnftc-{name}")
        fig = figure(
            title=_TITLES[name],
            height=height,
            sizing_mode="stretch_width",
            x_range=x_range,
            tools=TOOLS,
            active_scroll="wheel_zoom" if scroll_zoom else None,
            x_axis_label="time t [s]",
            y_axis_label=labels.get(name, _YLABELS[name]),
            name=f"figure-{name}",
        )
        lines = _DRAW[name](fig, source, panels[name], labels)
        fig.vspan(x="x", source=ev, line_color="color", line_dash="dashed", line_alpha=0.6)
        tips = [("t", "@t{0.000}")] + [
            (k, f"@{{{k}}}{{0.0000}}") for k in panels[name] if k != "t"
        ]
        fig.add_tools(HoverTool(renderers=lines, tooltips=tips, mode="vline"))
        fig.legend.location = "top_right"
        fig.legend.click_policy = "hide"
        fig.legend.background_fill_alpha = 0.7
        figures.append(fig)
    return gridplot(figures, ncols=2, sizing_mode="stretch_width", merge_tools=True)


def _tracking(fig, source, data, labels) -> list:
    ref = fig.line(
        "t", "y_d", source=source, color="black", line_dash="dashed", legend_label="reference y_d"
    )
    out = fig.line(
        "t",
        "y",
        source=source,
        color=PALETTE[0],
        line_width=1.6,
        legend_label=labels.get("y", "output y = x1"),
    )
    return [out, ref]


def _funnel(fig, source, data, labels) -> list:
    fig.varea("t", "lower", "upper", source=source, fill_color=PALETTE[2], fill_alpha=0.08)
    up = fig.line(
        "t",
        "upper",
        source=source,
        color=PALETTE[3],
        line_dash="dashed",
        legend_label="s_max xi(t)",
    )
    lo = fig.line(
        "t",
        "lower",
        source=source,
        color=PALETTE[2],
        line_dash="dashed",
        legend_label="-s_min xi(t)",
    )
    err = fig.line(
        "t",
        "gamma",
        source=source,
        color=PALETTE[0],
        line_width=1.6,
        legend_label="gamma = y - y_d",
    )
    return [err, up, lo]


def _many(prefix: str, label: str):
    """Return a panel drawing one line per column ``<prefix><i>``, labelled ``label``."""

    def draw(fig, source, data, labels) -> list:
        keys = [k for k in data if k.startswith(prefix)]
        return [
            fig.line(
                "t",
                k,
                source=source,
                color=PALETTE[i % len(PALETTE)],
                line_width=1.4,
                legend_label=labels.get(k, label.replace("#", k[len(prefix) :])),
            )
            for i, k in enumerate(keys)
        ]

    return draw


def _switching(fig, source, data, labels) -> list:
    from bokeh.models import SingleIntervalTicker

    fig.yaxis.ticker = SingleIntervalTicker(interval=1)
    if "modes" in labels:
        fig.yaxis.major_label_overrides = dict(labels["modes"])
    return [
        fig.step(
            "t",
            "sigma",
            source=source,
            mode="after",
            color=PALETTE[1],
            line_width=1.6,
            legend_label="sigma(t)",
        )
    ]


_DRAW = {
    "tracking": _tracking,
    "funnel": _funnel,
    "inputs": _many("v", "v# (actuator #)"),
    "states": _many("x", "x#"),
    "switching": _switching,
}
_TITLES = {
    "tracking": "output tracking",
    "funnel": "tracking error inside the prescribed funnel",
    "inputs": "actuator outputs",
    "states": "states",
    "switching": "switching signal",
}
_YLABELS = {
    "tracking": "y, y_d",
    "funnel": "gamma",
    "inputs": "v_j",
    "states": "x_i",
    "switching": "mode sigma",
}


def scatter_grid(
    axes: Mapping[str, np.ndarray],
    metrics: Mapping[str, np.ndarray],
    status: Sequence[str],
    kept: np.ndarray,
):
    """Return each metric against each axis, one point per variant, as a Bokeh grid.

    ``axes`` and ``metrics`` map names (a key path, a metric) to one value per variant;
    a point is blue where the funnel was kept (``kept``), red where not, and its hover
    shows the variant's axes, status and metrics.
    """
    require_bokeh()
    from bokeh.layouts import gridplot
    from bokeh.models import ColumnDataSource, HoverTool
    from bokeh.plotting import figure

    data = {f"a{i}": np.asarray(v, dtype=float) for i, v in enumerate(axes.values())}
    data.update({f"m{i}": np.asarray(v, dtype=float) for i, v in enumerate(metrics.values())})
    data["status"] = [str(x) for x in status]
    data["color"] = np.where(np.asarray(kept, dtype=bool), PALETTE[0], PALETTE[3])
    source = ColumnDataSource(data, name="mtnftc-variants")
    tips = [(a, f"@a{i}{{0.0000}}") for i, a in enumerate(axes)]
    tips += [("status", "@status")] + [(m, f"@m{i}{{0.0000}}") for i, m in enumerate(metrics)]
    figures = []
    for j, metric in enumerate(metrics):
        for i, axis in enumerate(axes):
            fig = figure(
                title=f"{metric} against {axis}",
                height=280,
                sizing_mode="stretch_width",
                tools=TOOLS,
                x_axis_label=axis,
                y_axis_label=metric,
            )
            dots = fig.scatter(f"a{i}", f"m{j}", source=source, color="color", size=7, alpha=0.7)
            fig.add_tools(HoverTool(renderers=[dots], tooltips=tips))
            figures.append(fig)
    return gridplot(figures, ncols=2, sizing_mode="stretch_width", merge_tools=True)


# -- HTML ----------------------------------------------------------------------------------


def bokeh_script() -> str:
    """Return Bokeh's JavaScript (the core library) as inline ``<script>`` elements."""
    require_bokeh()
    from bokeh.resources import Resources

    return Resources(mode="inline", components=["bokeh"]).render_js()


def standalone_html(root, *, script: bool = True) -> str:
    """Return a Bokeh layout as HTML: its ``<div>`` and the ``<script>`` that draws it.

    With ``script``, Bokeh's own JavaScript (:func:`bokeh_script`) comes first; a page
    showing several layouts needs it once.
    """
    require_bokeh()
    from bokeh.embed import components

    code, div = components(root)
    return (bokeh_script() if script else "") + div + code


def notebook_html(result: SimulationResult) -> str:
    """Return a run's interactive panels as HTML for a notebook (Bokeh's JS inlined)."""
    panels, events = result_data(result)
    grid = run_figures(
        panels,
        events,
        t_final=result.scenario.simulation.t_final,
        height=220,
        labels=result_labels(result),
    )
    return standalone_html(grid)


BATCH_METRICS = ("min_funnel_margin", "rms_tracking_error")


def batch_html(batch: BatchResult) -> str:
    """Return a batch as HTML (Jupyter): its statuses and metric ranges.

    With Bokeh and parameter arrays, each metric against each parameter too
    (:func:`scatter_grid`).
    """
    import html

    m = batch.metrics
    status = [str(x) for x in np.asarray(m["status"]).tolist()]
    counts = {s: status.count(s) for s in dict.fromkeys(status)}
    head = (
        f"<b>BatchResult</b>: {len(batch)} variants ({html.escape(batch.engine)}); "
        + ", ".join(f"{html.escape(k)} {v}" for k, v in counts.items())
    )
    rows = []
    for name in BATCH_METRICS:
        values = np.asarray(m.get(name, []), dtype=float)
        values = values[np.isfinite(values)]
        if values.size:
            low, mid, high = np.min(values), np.median(values), np.max(values)
            rows.append(
                f"<tr><th style='text-align:left'>{name}</th><td>{low:.4g}</td>"
                f"<td>{mid:.4g}</td><td>{high:.4g}</td></tr>"
            )
    table = (
        "<table><tr><th>metric</th><th>min</th><th>median</th><th>max</th></tr>"
        f"{''.join(rows)}</table>"
    )
    out = f"<div>{head}{table}</div>"
    axes = {k: v for k, v in batch.params.items() if np.asarray(v).dtype.kind in "fiu"}
    if NOTEBOOK_FIGURES and axes and bokeh_available():
        kept = np.asarray(m.get("funnel_kept", np.zeros(len(batch))), dtype=bool)
        grid = scatter_grid(axes, {k: m[k] for k in BATCH_METRICS if k in m}, status, kept)
        out += standalone_html(grid)
    return out
