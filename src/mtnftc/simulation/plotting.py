"""The paper's figure set, as pure functions of a :class:`~.result.SimulationResult`.

Every function returns a :class:`matplotlib.figure.Figure` drawn on the Agg canvas
(pyplot is never used, so nothing is shown and no global state changes). The figures
are those of the paper's examples, for any scenario:

========== ==================================================================
name       content
========== ==================================================================
tracking   the output y and the reference y_d (Figs. 2, 8)
funnel     the tracking error gamma between -s_min xi and s_max xi (Figs. 3, 9)
inputs     the actuator outputs v_1..v_p (Figs. 4, 10)
v_F        the compensation term v_F (Figs. 5, 11); for a baseline, its own terms
states     the states x_2..x_n (Figs. 6, 12)
switching  the switching signal sigma(t) (Figs. 7, 13)
overview   all of the above in one grid
========== ==================================================================

Switching instants, actuator-fault and external-fault times are marked by vertical lines
in colours no signal uses (the overview has one legend for them); a run that ended early
is marked in every title and by a magenta line where it stopped, and its y axes show the
part before the blow-up (:func:`blow_up_time`). An initial transient that would squash
the actuator, v_F and state panels (more than half of the y axis before the funnel's
settling time) is cut off their y axes, with a note giving its extreme; the funnel panel
has its zoom instead. Two styles: ``screen`` and ``paper`` (:mod:`._plot_style`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from mtnftc.simulation._plot_style import (
    EVENT_COLOURS,
    REFERENCE_COLOUR,
    FigureStyle,
    get_style,
)

if TYPE_CHECKING:
    from mtnftc.simulation.result import SimulationResult

__all__ = [
    "FIGURES",
    "blow_up_time",
    "command_label",
    "figure_title",
    "output_unit",
    "plot_figure",
    "plot_overview",
    "plot_result",
    "status_note",
    "switching_times",
]

FIGURES = ("tracking", "funnel", "inputs", "v_F", "states", "switching", "overview")
TIME_LABEL = "time t [s]"


# -- panels: each draws one figure's content on an Axes ------------------------------------


def _text(label: str) -> str:
    """Return a user's label as Matplotlib text: plain, a ``$`` never starts mathtext."""
    return label.replace("$", r"\$")


def _unit(units) -> str:
    """Return `` [unit]`` when every one of ``units`` is the same non-empty unit, else ``""``."""
    units = set(units)
    return f" [{_text(units.pop())}]" if len(units) == 1 and "" not in units else ""


def _indexed(symbol: str, i: int) -> str:
    """Return ``$symbol_i$`` (braces from i = 10 on, where ``$x_10$`` would read x_1 0)."""
    return f"${symbol}_{i}$" if i < 10 else f"${symbol}_{{{i}}}$"


def _state_label(r: SimulationResult, i: int, unit: bool = True) -> str:
    """Return ``$x_i$``, after the state's name if it has one, with its unit if any."""
    pl = r.scenario.plant
    label = _indexed("x", i)
    if pl.names:
        label = f"{_text(pl.state_name(i))} {label}"
    return label + (_unit([pl.state_unit(i)]) if unit else "")


def command_label(plant, j: int) -> str:
    """Return an axis label of actuator ``j``'s command: ``command $u_j$``.

    After the input's name if ``[plant] input_names`` gives one, with its unit if any:
    ``pump command $u_1$ [L/s]``.
    """
    label = f"command $u_{{{j}}}$"
    if plant.input_names:
        label = f"{_text(plant.input_name(j))} {label}"
    return label + _unit([plant.input_unit(j)])


def output_unit(plant) -> str:
    """Return `` [unit]`` of the output ``y`` (``x1``'s unit), ``""`` without one."""
    return _unit([plant.state_unit(1)])


def _output_unit(r: SimulationResult) -> str:
    return _unit([r.scenario.plant.state_unit(1)])


def _inputs_unit(r: SimulationResult) -> str:
    """Return `` [unit]`` of the inputs if they share one (v_F is in it too), else ``""``."""
    pl = r.scenario.plant
    return _unit([pl.input_unit(j) for j in range(1, pl.p + 1)])


def _tracking(ax: Axes, r: SimulationResult) -> None:
    pl = r.scenario.plant
    named = f" ({_text(pl.state_name(1))})" if pl.names else ""
    ax.plot(r.t, r["y_d"], color=REFERENCE_COLOUR, lw=1.2, ls="--", label="reference $y_d$")
    ax.plot(r.t, r["y"], color="C0", lw=1.4, label=f"output $y = x_1${named}")
    ax.set_ylabel(f"output $y${named}, reference $y_d${_output_unit(r)}")
    ax.set_title("output tracking")


def _funnel(ax: Axes, r: SimulationResult) -> None:
    sc = r.scenario.funnel
    lower, upper = r["funnel_lower"], r["funnel_upper"]
    ax.fill_between(r.t, lower, upper, color="C2", alpha=0.08, lw=0)
    ax.plot(
        r.t,
        upper,
        color="C3",
        lw=1.2,
        ls="--",
        label=rf"$\varsigma_{{max}}\xi(t)$, "
        rf"$\varsigma_{{max}} = {sc.s_max:g}$",
    )
    ax.plot(
        r.t,
        lower,
        color="C2",
        lw=1.2,
        ls="--",
        label=rf"$-\varsigma_{{min}}\xi(t)$, "
        rf"$\varsigma_{{min}} = {sc.s_min:g}$",
    )
    ax.plot(r.t, r["gamma"], color="C0", lw=1.4, label=r"tracking error $\gamma = y - y_d$")
    ax.axhline(0.0, color="0.6", lw=0.6)
    ax.set_ylabel(r"tracking error $\gamma$" + _output_unit(r))
    ax.set_title("tracking error inside the prescribed funnel")


def _inputs(ax: Axes, r: SimulationResult) -> None:
    styles = ("-", "--", ":", "-.")
    pl = r.scenario.plant
    # sampled: the commands are held (zero-order hold), drawn as steps
    steps = "steps-post" if r.scenario.implementation.sampled else "default"
    common = _inputs_unit(r)
    for j in range(1, r.scenario.p + 1):
        what = _text(pl.input_name(j)) if pl.input_names else f"actuator {j} output"
        own = "" if common else _unit([pl.input_unit(j)])  # units apart: each in its entry
        ax.plot(
            r.t,
            r[f"v{j}"],
            lw=1.2,
            ls=styles[(j - 1) % len(styles)],
            drawstyle=steps,
            label=f"{_indexed('v', j)} ({what}){own}",
        )
    ax.set_ylabel(f"actuator output $v_j${common}")
    ax.set_title("actuator outputs")


def _v_f(ax: Axes, r: SimulationResult) -> None:
    kind = r.scenario.controller.kind
    if kind == "pid":  # the baselines have no v_F: their own terms in its place
        for k, (name, label) in enumerate((("pid_p", "P"), ("pid_i", "I"), ("pid_d", "D"))):
            ax.plot(r.t, r[name], color=f"C{k + 4}", lw=1.1, label=f"{label} term")
        ax.set_ylabel("PID terms of $v_0$")
        ax.set_title("the PID's terms (no $v_F$)")
        return
    if kind == "ppc":
        for i in range(1, r.scenario.n):
            ax.plot(r.t, r[f"alpha{i}"], color=f"C{(i + 3) % 10}", lw=1.1, label=rf"$\alpha_{i}$")
        ax.set_ylabel(r"virtual controls $\alpha_i$")
        ax.set_title(r"the PPC's virtual controls (no $v_F$)")
        return
    ax.plot(r.t, r["v_F"], color="C4", lw=1.2, label="$v_F$")
    ax.set_ylabel(f"compensation $v_F${_inputs_unit(r)}")
    ax.set_title("fault-compensation term $v_F$")


def _states(ax: Axes, r: SimulationResult) -> None:
    n, pl = r.scenario.n, r.scenario.plant
    for i in range(2, n + 1):  # x2 on top: it is often the smallest
        ax.plot(r.t, r[f"x{i}"], lw=1.2, label=_state_label(r, i), zorder=2 + n - i)
    names = ", ".join(f"$x_{i}$" for i in range(2, n + 1)) if n <= 5 else f"$x_2$..$x_{n}$"
    shown = names
    if pl.names and n <= 4:  # the names too, while the label stays short
        shown = ", ".join(_state_label(r, i, unit=False) for i in range(2, n + 1))
    unit = _unit([pl.state_unit(i) for i in range(2, n + 1)])
    ax.set_ylabel((f"state {shown}" if n == 2 else f"states {shown}") + unit)
    ax.set_title(f"states {names}" if n > 2 else "state $x_2$")


def _switching(ax: Axes, r: SimulationResult) -> None:
    ax.plot(r.t, r["sigma"], color="C1", lw=1.4, drawstyle="steps-post", label=r"$\sigma(t)$")
    modes = np.arange(1, r.scenario.s + 1)
    pl = r.scenario.plant
    if pl.mode_names:
        ax.set_yticks(modes, labels=[f"{_text(pl.mode_name(k))} ({k})" for k in modes])
    else:
        ax.set_yticks(modes)
    ax.set_ylim(0.5, r.scenario.s + 0.5)
    ax.set_ylabel(r"mode $\sigma(t)$")
    ax.set_title("switching signal")


INSET = (0.3, 0.53, 0.67, 0.37)  # where the funnel zoom goes, in axes coordinates


def _funnel_zoom(ax: Axes, r: SimulationResult) -> None:
    """Add an inset of the settled funnel above the data, if room can be made for it."""
    from mtnftc.simulation.metrics import settle_time

    start = settle_time(r)
    sel = r.t >= start
    t0, t1 = ax.get_xlim()
    under = r.t >= t0 + (INSET[0] - 0.02) * (t1 - t0)  # the times below the inset
    if sel.sum() < 2 or not under.any():
        return
    lo, hi = ax.get_ylim()
    top = max(np.max(r["funnel_upper"][under]), np.max(r["gamma"][under]))
    needed = lo + (top - lo) / (INSET[1] - 0.1)  # the data stay below the inset and its ticks
    if not np.isfinite(needed) or needed - lo > 1.6 * (hi - lo):
        return
    ax.set_ylim(lo, max(hi, needed))
    inset = ax.inset_axes(INSET)
    t = r.t[sel]
    inset.plot(t, r["funnel_upper"][sel], color="C3", lw=1.0, ls="--")
    inset.plot(t, r["funnel_lower"][sel], color="C2", lw=1.0, ls="--")
    inset.plot(t, r["gamma"][sel], color="C0", lw=1.0)
    inset.axhline(0.0, color="0.6", lw=0.5)
    for times, style, _ in _event_lines(r):
        for tf in times:
            if tf >= start:
                inset.axvline(tf, alpha=0.85, **style)
    inset.set_xlim(t[0], t[-1])
    inset.tick_params(labelsize="x-small")
    inset.set_title(f"zoom: t >= {start:.3g} s", fontsize="small", pad=3)
    inset.grid(True, alpha=0.3)


PANELS: dict[str, Callable[[Axes, SimulationResult], None]] = {
    "tracking": _tracking,
    "funnel": _funnel,
    "inputs": _inputs,
    "v_F": _v_f,
    "states": _states,
    "switching": _switching,
}


# -- decorations ---------------------------------------------------------------------------


def status_note(result: SimulationResult) -> str:
    """Return ``""`` for a completed run, else ``"PARTIAL: <status> at t=<stop_time> s"``."""
    if result.status == "completed":
        return ""
    return f"PARTIAL: {result.status} at t={result.stop_time:.4g} s"


def figure_title(result: SimulationResult, what: str = "") -> str:
    """Return the title naming the scenario (and the status of a partial run)."""
    parts = [result.scenario.name]
    if what:
        parts.append(what)
    note = status_note(result)
    return " - ".join(parts) + (f"\n{note}" if note else "")


# in colours no signal uses (_plot_style.EVENT_COLOURS)
ACTUATOR_FAULT_STYLE = {"color": EVENT_COLOURS["actuator_fault"], "ls": "--", "lw": 0.9}
EXTERNAL_FAULT_STYLE = {"color": EVENT_COLOURS["external_fault"], "ls": (0, (7, 3)), "lw": 1.1}
SWITCH_STYLE = {"color": EVENT_COLOURS["switching"], "ls": ":", "lw": 0.9}
STOP_STYLE = {"color": EVENT_COLOURS["stop"], "ls": "-", "lw": 1.5}
MAX_SWITCH_LINES = 200  # past this many switching instants, lines would hide the data
BLOW_UP_FACTOR = 10.0  # a signal past 10 times its size over the first 90 % has blown up
TRANSIENT_FACTOR = 2.0  # an initial transient that would take half the y axis is cut off
TRANSIENT_PANELS = ("inputs", "v_F", "states")  # where it is (the funnel panel zooms)
TRANSIENT_SHARE = 0.5  # ... when the transient is at most half of the run


def switching_times(r: SimulationResult) -> np.ndarray:
    """Return the instants at which sigma(t) changes (each once)."""
    sigma = np.asarray(r["sigma"])
    return np.unique(r.t[1:][np.diff(sigma) != 0])


def _event_lines(r: SimulationResult) -> list[tuple[list[float], dict, str]]:
    """Return (times, style, label) of the switching instants, faults reached and the end."""
    sc = r.scenario
    out = []
    switches = switching_times(r)
    if 0 < switches.size <= MAX_SWITCH_LINES:
        out.append((list(switches), SWITCH_STYLE, f"switching instants ({switches.size})"))
    act = [tf for tf in sc.actuators.times if tf <= r.t_end]
    if act:
        times = ", ".join(f"{tf:g}" for tf in act)
        out.append((act, ACTUATOR_FAULT_STYLE, f"actuator fault (t = {times} s)"))
    ext = sc.plant.external_fault
    if ext is not None and ext.time <= r.t_end:
        out.append(([ext.time], EXTERNAL_FAULT_STYLE, f"external fault (t = {ext.time:g} s)"))
    if r.status != "completed":
        out.append(([r.t_end], STOP_STYLE, f"run stopped: {r.status}"))
    return out


def _mark_events(ax: Axes, r: SimulationResult) -> list:
    """Draw the event lines; return one legend handle per kind."""
    from matplotlib.lines import Line2D

    handles = []
    for times, style, label in _event_lines(r):
        for tf in times:
            ax.axvline(tf, alpha=0.85, zorder=1, **style)
        handles.append(Line2D([], [], label=label, **style))
    return handles


def _time_limits(r: SimulationResult) -> tuple[float, float]:
    """Return the time axis: the run, with a margin after a partial run's end."""
    if r.status == "completed" or r.t_end <= 0:
        return 0.0, r.scenario.simulation.t_final
    return 0.0, min(r.scenario.simulation.t_final, 1.04 * r.t_end)


def blow_up_time(r: SimulationResult) -> float:
    """Return when a run that failed began to blow up (its end if it never did).

    That is the first time at which a plotted signal (``y``, ``gamma``, ``v_j``, ``v_F``,
    ``x_i``) exceeds :data:`BLOW_UP_FACTOR` times (plus one) its largest magnitude over
    the first 90 % of the run. A completed run never blows up: its end is returned.
    """
    if r.status == "completed" or r.t.size < 3:
        return float(r.t_end)
    head = r.t <= 0.9 * r.t_end
    names = ["y", "gamma", "v_F"]
    names += [f"v{j}" for j in range(1, r.scenario.p + 1)]
    names += [f"x{i}" for i in range(2, r.scenario.n + 1)]
    first = float(r.t_end)
    for name in names:
        mag = np.abs(np.asarray(r[name], dtype=float))
        mag[~np.isfinite(mag)] = np.inf
        limit = BLOW_UP_FACTOR * np.max(mag[head], initial=0.0) + 1.0
        past = np.flatnonzero(mag > limit)
        if past.size:
            first = min(first, float(r.t[past[0]]))
    return first


def _data_lines(ax: Axes) -> list[tuple[np.ndarray, np.ndarray]]:
    """Return the (t, y) of the data lines on ``ax`` (event lines have two points)."""
    out = []
    for line in ax.get_lines():
        x = np.asarray(line.get_xdata(), dtype=float)
        y = np.asarray(line.get_ydata(), dtype=float)
        if x.size >= 3 and x.shape == y.shape:
            out.append((x, y))
    return out


def _padded_range(lines, t0: float, t1: float) -> tuple[float, float] | None:
    """Return the range of the finite data at ``t0 <= t <= t1``, 5 % wider; None if none."""
    parts = [y[(x >= t0) & (x <= t1) & np.isfinite(y)] for x, y in lines]
    parts = [y for y in parts if y.size]
    if not parts:
        return None
    lo, hi = min(float(y.min()) for y in parts), max(float(y.max()) for y in parts)
    pad = 0.05 * (hi - lo) if hi > lo else max(abs(hi), 1.0) * 0.05
    return lo - pad, hi + pad


def _clip_y(ax: Axes, r: SimulationResult, *, transient: bool) -> None:
    """Limit the y axis to the run's behaviour; say on the axes what is cut off.

    Two cuts, each said in a note on the axes: a run that failed shows the part before its
    blow-up (:func:`blow_up_time`), as before; and with ``transient``, an initial
    transient (before the funnel's settling time, when that is at most
    :data:`TRANSIENT_SHARE` of the run before any blow-up) that would take more than
    ``1 - 1 / TRANSIENT_FACTOR`` of the axis is cut, the note giving its extreme value and
    time. Only data before the settling time are ever cut for a transient: whatever the
    run does after it, a late blow-up too, stays in view.
    """
    lines = _data_lines(ax)
    t_clip = blow_up_time(r)
    whole = _padded_range(lines, 0.0, t_clip)
    if whole is None:
        return
    notes, limits, mark = [], None, None
    if r.status != "completed" and any(
        np.any((y[np.isfinite(y)] < whole[0]) | (y[np.isfinite(y)] > whole[1])) for _, y in lines
    ):
        limits = whole
        notes.append(f"y axis clipped: blow-up after t = {t_clip:.4g} s")
    cut = _transient_cut(lines, r, t_clip) if transient else None
    if cut is not None:
        limits, note, mark = cut
        notes.append(note)
    if limits is None:
        return
    ax.set_ylim(*limits)
    if mark is not None:  # a triangle on the edge the transient leaves by, at its extreme
        when, value = mark
        edge, marker = (limits[1], "^") if value > limits[1] else (limits[0], "v")
        ax.plot([when], [edge], ls="none", marker=marker, ms=6, color="firebrick", clip_on=False)
    ax.text(
        0.01,
        0.02,
        "\n".join(notes),
        transform=ax.transAxes,
        fontsize="x-small",
        color="firebrick",
        va="bottom",
        bbox={"facecolor": "white", "alpha": 0.8, "lw": 0, "pad": 1.5},
    )


def _transient_cut(lines, r: SimulationResult, t_clip: float):
    """Return ``((lo, hi), note, (t, value))`` to cut an initial transient off, or None."""
    from mtnftc.simulation.metrics import settle_time

    start = settle_time(r)
    # A run that failed during its transient: that is its behaviour. A run not twice as long
    # as its transient: what follows is too short to stand for the run.
    if start > TRANSIENT_SHARE * t_clip:
        return None
    steady = _padded_range(lines, start, t_clip)
    whole = _padded_range(lines, 0.0, t_clip)
    if steady is None or whole is None:
        return None
    if whole[1] - whole[0] <= TRANSIENT_FACTOR * (steady[1] - steady[0]):
        return None
    worst, value, when = 0.0, 0.0, 0.0  # the point of the transient furthest outside
    for x, y in lines:
        early = (x < start) & np.isfinite(y)
        if not early.any():
            continue
        out = np.maximum(steady[0] - y[early], y[early] - steady[1])
        k = int(np.argmax(out))
        if out[k] > worst:
            worst, value, when = float(out[k]), float(y[early][k]), float(x[early][k])
    if worst <= 0.0:
        return None
    note = (
        f"y axis clipped to t >= {start:.3g} s: "
        f"the initial transient reaches {value:.3g} at t = {when:.3g} s"
    )
    return steady, note, (when, value)


def _finish_axes(
    ax: Axes,
    r: SimulationResult,
    *,
    fault_lines: bool,
    legend: str,
    events_in_legend: bool,
    transient: bool = False,
) -> list:
    """Add time axis, grid, event lines, clipping and the legend; return the event handles.

    ``legend`` is ``"outside"`` (right of the axes), ``"inside"`` (upper right, above the
    data) or ``"lower"`` (lower right, where the funnel settles); ``transient``: cut an
    initial transient off the y axis (:func:`_clip_y`).
    """
    handles, _ = ax.get_legend_handles_labels()
    events = _mark_events(ax, r) if fault_lines else []
    if events_in_legend:
        handles += events
    ax.set_xlim(*_time_limits(r))
    ax.set_xlabel(TIME_LABEL)
    ax.grid(True, alpha=0.3)
    _clip_y(ax, r, transient=transient)
    if legend == "outside":
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0))
        return events
    ncols = 1 if len(handles) <= 5 else 2
    if legend == "lower":
        ax.legend(handles=handles, loc="lower right", framealpha=0.85, ncols=ncols)
        return events
    _pad_for_legend(ax, -(-len(handles) // ncols))
    ax.legend(handles=handles, loc="upper right", framealpha=0.85, ncols=ncols)
    return events


def _pad_for_legend(ax: Axes, rows: int) -> None:
    """Leave room above the data so that the legend (upper right) does not cover it."""
    share = min(0.6, 0.04 + 0.062 * rows)  # the legend's share of the axes height
    lo, hi = ax.get_ylim()
    ax.set_ylim(lo, hi + (hi - lo) * share / (1.0 - share))


class _ShownFigure(Figure):
    """A Matplotlib figure that shows itself in a notebook, as a PNG.

    The figures are made without pyplot (no global state); IPython shows a plain
    ``Figure`` as ``<Figure size 700x400 with 1 Axes>`` until pyplot's inline backend
    is loaded, so ``res.plot("funnel")`` in a notebook's first cell drew nothing.
    """

    def _repr_png_(self) -> bytes:
        import io

        buffer = io.BytesIO()
        self.savefig(buffer, format="png")
        return buffer.getvalue()


def _new_figure(size: tuple[float, float]) -> Figure:
    fig = _ShownFigure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


# -- public API ----------------------------------------------------------------------------


def plot_figure(
    result: SimulationResult,
    name: str,
    *,
    fault_lines: bool = True,
    style: str | FigureStyle = "screen",
) -> Figure:
    """Return one figure of the set.

    Parameters
    ----------
    result
        A run (complete or partial).
    name
        One of :data:`FIGURES`.
    fault_lines
        Mark the switching instants, the fault times (and a partial run's end) by vertical
        lines.
    style
        ``"screen"`` or ``"paper"`` (single-column width, print font sizes, no title but a
        partial run's note); see :mod:`mtnftc.simulation._plot_style`. Save a paper figure inside
        ``get_style("paper").context()`` for its tick sizes to apply.
    """
    st = get_style(style)
    with st.context():
        if name == "overview":
            return _overview(result, fault_lines, st)
        return _single(result, name, fault_lines, st)


def _single(result: SimulationResult, name: str, fault_lines: bool, st: FigureStyle) -> Figure:
    panel = _panel(name)
    fig = _new_figure(st.single_size)
    ax = fig.add_subplot()
    panel(ax, result)
    if st.legend_outside:
        legend = "outside"
    else:
        legend = "lower" if name == "funnel" else "inside"
    _finish_axes(
        ax,
        result,
        fault_lines=fault_lines,
        legend=legend,
        events_in_legend=True,
        transient=name in TRANSIENT_PANELS,
    )
    if name == "funnel":
        _funnel_zoom(ax, result)
    if st.titles:
        ax.set_title(figure_title(result, ax.get_title()), color=_title_color(result))
    else:
        ax.set_title(status_note(result), color=_title_color(result))
    return fig


def plot_overview(
    result: SimulationResult, *, fault_lines: bool = True, style: str | FigureStyle = "screen"
) -> Figure:
    """Return every panel in one 3 x 2 grid, titled by the scenario, one events legend."""
    return plot_figure(result, "overview", fault_lines=fault_lines, style=style)


def _overview(result: SimulationResult, fault_lines: bool, st: FigureStyle) -> Figure:
    fig = _new_figure(st.overview_size)
    axes = fig.subplots(3, 2, sharex=True)
    events: list = []
    for ax, (name, panel) in zip(axes.flat, PANELS.items(), strict=True):
        panel(ax, result)
        legend = "lower" if name == "funnel" else "inside"
        events = _finish_axes(
            ax,
            result,
            fault_lines=fault_lines,
            legend=legend,
            events_in_legend=False,
            transient=name in TRANSIENT_PANELS,
        )
        if name == "funnel":
            _funnel_zoom(ax, result)
    for ax in axes[:-1].flat:
        ax.set_xlabel("")
    if events:
        fig.legend(handles=events, loc="outside lower center", ncols=min(4, len(events)))
    fig.suptitle(figure_title(result, "overview"), color=_title_color(result))
    return fig


def plot_result(
    result: SimulationResult,
    which: str | None = None,
    *,
    fault_lines: bool = True,
    style: str | FigureStyle = "screen",
) -> dict[str, Figure] | Figure:
    """Plot the paper's figure set for a run.

    Parameters
    ----------
    result
        A run (complete or partial).
    which
        A name of :data:`FIGURES` for that figure only; ``None`` for all of them.
    fault_lines
        Mark the switching instants, fault times (and a partial run's end) by vertical
        lines.
    style
        ``"screen"`` or ``"paper"`` (see :func:`plot_figure`).

    Returns
    -------
    dict of str to Figure, or Figure
        Every figure by name (in :data:`FIGURES` order), or the one asked for.
    """
    if which is not None:
        return plot_figure(result, which, fault_lines=fault_lines, style=style)
    return {
        name: plot_figure(result, name, fault_lines=fault_lines, style=style) for name in FIGURES
    }


def _panel(name: str) -> Callable[[Axes, SimulationResult], None]:
    try:
        return PANELS[name]
    except KeyError:
        raise ValueError(f"no figure {name!r}; available: {', '.join(FIGURES)}") from None


def _title_color(result: SimulationResult) -> str:
    return "black" if result.status == "completed" else "firebrick"
