"""Regenerate the controller study of docs/controller-study.md: run, tabulate, draw.

For every spec in this folder (NAME = SYSTEM-QUESTION) it runs, as a user would,

    mtnftc sweep docs/studies/controllers/NAME.toml --out OUT/NAME

(a folder that holds a finished sweep is kept, an unfinished one is resumed), then
writes the tables docs/studies/tables/ctl-QUESTION.md that the page includes and the
figures docs/figures/controller-study/QUESTION.png (one row per system). Each spec's
first axis is ``controller``: seven whole [controller] tables (the paper's, its three
ablations, the RBF network, and the baselines ppc and pid), named in the order of
``LABELS``. The Parquet data stay in OUT (default /tmp/mtnftc-controller-study).

    PYTHONPATH=src python docs/studies/controllers/run_all.py [--out DIR] [--no-run]

``--no-run`` only redraws and retabulates from the folders in OUT.
About 24,750 variants: 4-5 minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # the scripts' shared helpers, docs/studies/_sweeps.py
from _sweeps import run_sweep  # noqa: E402

ROOT = HERE.parents[2]
FIGURES = ROOT / "docs" / "figures" / "controller-study"
TABLES = ROOT / "docs" / "studies" / "tables"
SYSTEMS = {"ex1": "Example 1", "ex2": "Example 2", "demo": "demo-4state"}
QUESTIONS = ("severity", "lock", "ext-scale", "fault-time", "mc")
LABELS = ("mtn-ftc", "unaware", "no-vF", "no-lock", "rbf", "ppc", "pid")
COLOURS = dict(zip(LABELS, ("C0", "C1", "C2", "C3", "C4", "C5", "C6"), strict=True))
# The swept parameter of each one-axis question: (column, how the page names it).
PARAMETER = {
    "severity": ("actuators.faults[0].w", "w"),
    "lock": ("actuators.faults[1].value", "vbar2"),
    "ext-scale": ("S", "S"),
}
EFFORT = ("min_funnel_margin", "peak_input", "control_energy")
PANELS = (*EFFORT, "n_steps")


def run(name: str, out: Path) -> None:
    """Run (or resume, or keep) the sweep ``name`` into ``out/name``."""
    run_sweep(HERE / f"{name}.toml", out / name)


def _key(table: dict) -> str:
    return json.dumps(table, sort_keys=True)


def frame(out: Path, name: str) -> pd.DataFrame:
    """Return the rows of sweep ``name``, labelled and with the columns the tables use.

    Added: ``ctl`` (the controller's label), ``peak_input``, ``held`` and, for the
    external-fault scale, ``S`` (the factor in front of ``(E)``).
    """
    from mtnftc import read_sweep
    from mtnftc.studies.sweep.figures import with_peak_input

    spec = tomllib.loads((HERE / f"{name}.toml").read_text(encoding="utf-8"))
    tables = spec["axis"][0]["values"]
    labels = {_key(t): label for t, label in zip(tables, LABELS, strict=True)}
    df = with_peak_input(read_sweep(out / name))
    df["ctl"] = [labels[_key(json.loads(text))] for text in df["controller"]]
    # Held: the run reached t_final with the funnel kept. A run that diverged or ran out of
    # solver steps has funnel_kept = true (the funnel held until it stopped), but not held.
    df["held"] = (df["status"] == "completed") & df["funnel_kept"].astype(bool)
    if "plant.external_fault.E" in df:
        df["S"] = [float(e.split("*(", 1)[0]) for e in df["plant.external_fault.E"]]
    return df


def _g(x: float) -> str:
    return "-" if not np.isfinite(x) else f"{x:.4g}"


def _per_controller(frames: dict):
    """Yield ``(system, label, its rows, the held ones)`` per system and controller."""
    for key, df in frames.items():
        for label in LABELS:
            d = df[df["ctl"] == label]
            yield SYSTEMS[key], label, d, d[d["held"]]


def _statuses(d: pd.DataFrame) -> str:
    return ", ".join(f"{s} {n}" for s, n in d["status"].value_counts().items())


def _stopped(d: pd.DataFrame) -> str:
    """Where the runs that were not held stopped: ``t_end``, min .. max (``-``: none)."""
    t_end = d.loc[~d["held"], "t_end"]
    return "-" if t_end.empty else f"{_g(t_end.min())} .. {_g(t_end.max())}"


def first_lost(d: pd.DataFrame, column: str, question: str) -> str:
    """Where the funnel is first lost, going from the mild end of the axis to the severe one."""
    lost = d.loc[~d["held"], column]
    if question == "lock":  # from 0 outwards, each side on its own
        sides = [("below 0", lost[lost < 0].max()), ("above 0", lost[lost > 0].min())]
        found = [f"{_g(v)} ({side})" for side, v in sides if np.isfinite(v)]
        limits = f"{_g(d[column].min())} .. {_g(d[column].max())}"
        return ", ".join(found) if found else f"none in {limits}"
    if lost.empty:
        edge = d[column].min() if question == "severity" else d[column].max()
        return f"none {'down' if question == 'severity' else 'up'} to {_g(edge)}"
    return _g(lost.max() if question == "severity" else lost.min())  # w falls, S grows


def one_axis_table(frames: dict, question: str) -> str:
    """Markdown: per system and controller, where the funnel is first lost and the effort."""
    column, symbol = PARAMETER[question]
    head = (
        f"| system | controller | held / variants | statuses | first lost at {symbol} "
        f"| not held: stopped at t [s] | least min margin (at {symbol}) "
        f"| peak abs(u): min .. max over held "
        f"| control energy: min .. max over held | solver steps: max over held |\n"
        f"|---|---|---|---|---|---|---|---|---|---|\n"
    )
    rows = []
    for system, label, d, kept in _per_controller(frames):
        low = d.loc[d["min_funnel_margin"].idxmin()]
        rows.append(
            f"| {system} | {label} | {len(kept)} / {len(d)} | {_statuses(d)} "
            f"| {first_lost(d, column, question)} | {_stopped(d)} "
            f"| {_g(low['min_funnel_margin'])} ({_g(low[column])}) "
            f"| {_g(kept['peak_input'].min())} .. {_g(kept['peak_input'].max())} "
            f"| {_g(kept['control_energy'].min())} .. {_g(kept['control_energy'].max())} "
            f"| {_g(kept['n_steps'].max())} |"
        )
    return head + "\n".join(rows) + "\n"


def fault_time_table(frames: dict) -> str:
    """Markdown: per system and controller, the funnel over the fault-time grid and the effort."""
    head = (
        "| system | controller | held / variants | statuses | not held: stopped at t [s] "
        "| least min margin (at t_1, t_2) | median min margin "
        "| peak abs(u): median / max over held | control energy: median / max over held |\n"
        "|---|---|---|---|---|---|---|---|---|\n"
    )
    rows = []
    for system, label, d, kept in _per_controller(frames):
        low = d.loc[d["min_funnel_margin"].idxmin()]
        t1, t2 = low["actuators.faults[0].time"], low["actuators.faults[1].time"]
        rows.append(
            f"| {system} | {label} | {len(kept)} / {len(d)} | {_statuses(d)} "
            f"| {_stopped(d)} | {_g(low['min_funnel_margin'])} ({_g(t1)}, {_g(t2)}) "
            f"| {_g(d['min_funnel_margin'].median())} "
            f"| {_g(kept['peak_input'].median())} / {_g(kept['peak_input'].max())} "
            f"| {_g(kept['control_energy'].median())} / {_g(kept['control_energy'].max())} |"
        )
    return head + "\n".join(rows) + "\n"


def mc_table(frames: dict) -> str:
    """Markdown: per system and controller, the Monte-Carlo funnel-kept rate and quantiles."""
    head = (
        "| system | controller | held | statuses | not held: stopped at t [s] "
        "| min margin: min / median | rms error: median / max over held "
        "| peak abs(u): median / 95 % / max over held "
        "| control energy: median / 95 % over held |\n|---|---|---|---|---|---|---|---|---|\n"
    )
    rows = []
    for system, label, d, kept in _per_controller(frames):
        u = kept["peak_input"].quantile([0.5, 0.95, 1.0]).to_numpy()
        e = kept["control_energy"].quantile([0.5, 0.95]).to_numpy()
        rows.append(
            f"| {system} | {label} | {d['held'].mean():.1%} of {len(d)} "
            f"| {_statuses(d)} | {_stopped(d)} "
            f"| {_g(d['min_funnel_margin'].min())} / {_g(d['min_funnel_margin'].median())} "
            f"| {_g(kept['rms_tracking_error'].median())} / "
            f"{_g(kept['rms_tracking_error'].max())} "
            f"| {' / '.join(_g(x) for x in u)} | {' / '.join(_g(x) for x in e)} |"
        )
    return head + "\n".join(rows) + "\n"


def one_axis_figure(frames: dict, question: str):
    """Rows: systems; columns: min margin, peak |u|, control energy, solver steps against it."""
    from matplotlib.ticker import NullFormatter

    from mtnftc.studies.sweep.figures import _figure

    column, symbol = PARAMETER[question]
    fig, axes = _figure(len(frames), len(PANELS), (4.0 * len(PANELS), 3.0 * len(frames)))
    axes = np.asarray(axes).reshape(len(frames), len(PANELS))
    for row, (key, df) in zip(axes, frames.items(), strict=True):
        for label in LABELS:
            d = df[df["ctl"] == label].sort_values(column)
            lost = ~d["held"]
            for ax, metric in zip(row, PANELS, strict=True):
                held = d[metric].where(d["held"])  # a line through the held variants only
                ax.plot(d[column], held, color=COLOURS[label], marker=".", label=label)
                ax.plot(d.loc[lost, column], d.loc[lost, metric], "x", color=COLOURS[label])
        for ax, metric in zip(row, PANELS, strict=True):
            if question == "lock":
                ax.set_xscale("symlog", linthresh=10)
            else:
                ax.set_xscale("log")
            if metric != "min_funnel_margin":
                ax.set_yscale("log")
                ax.yaxis.set_minor_formatter(NullFormatter())
            ax.set_title(f"{SYSTEMS[key]}: {metric.replace('_', ' ')}", fontsize=9)
            ax.grid(alpha=0.3)
        row[0].set_ylim(bottom=0)
    for ax in axes[-1]:
        ax.set_xlabel(symbol)
    axes[0][0].legend(fontsize=7, loc="lower left")
    fig.suptitle(
        f"{question}: x marks a variant that did not hold the funnel to t_final "
        "(its value until the run stopped)"
    )
    return fig


def fault_time_figure(frames: dict):
    """Rows: systems; columns: controllers; the min funnel margin over (t_1, t_2)."""
    from mtnftc.studies.sweep.figures import _figure

    fig, axes = _figure(len(frames), len(LABELS), (3.0 * len(LABELS), 2.8 * len(frames)))
    axes = np.asarray(axes).reshape(len(frames), len(LABELS))
    for row, (key, df) in zip(axes, frames.items(), strict=True):
        held = df.loc[df["held"], "min_funnel_margin"]
        lo, hi = held.min(), held.max()
        for ax, label in zip(row, LABELS, strict=True):
            d = df[df["ctl"] == label]
            d = d.assign(margin=d["min_funnel_margin"].where(d["held"]))
            grid = d.pivot_table(
                "margin", "actuators.faults[1].time", "actuators.faults[0].time", dropna=False
            )
            x, y = grid.columns.to_numpy(), grid.index.to_numpy()
            image = ax.pcolormesh(x, y, grid.to_numpy(), vmin=lo, vmax=hi, shading="nearest")
            lost = d[~d["held"]]
            ax.plot(lost["actuators.faults[0].time"], lost["actuators.faults[1].time"], "kx", ms=4)
            ax.set_title(f"{SYSTEMS[key]}, {label}", fontsize=9)
        fig.colorbar(image, ax=list(row), label="min funnel margin")
        row[0].set_ylabel("t_2 (lock) [s]")
    for ax in axes[-1]:
        ax.set_xlabel("t_1 (loss of effectiveness) [s]")
    fig.suptitle("fault times: min funnel margin of the held variants; x marks one not held")
    return fig


def mc_figure(frames: dict):
    """Rows: systems; columns: empirical CDFs of min margin, peak |u|, control energy."""
    from matplotlib.ticker import NullFormatter

    from mtnftc.studies.sweep.figures import _figure, ecdf

    fig, axes = _figure(len(frames), 3, (13.2, 3.0 * len(frames)))
    axes = np.asarray(axes).reshape(len(frames), 3)
    for row, (key, df) in zip(axes, frames.items(), strict=True):
        for label in LABELS:
            d = df[df["ctl"] == label]
            kept = d["held"].mean()
            for ax, metric in zip(row, EFFORT, strict=True):
                # the margin of every draw (until its run stopped); the effort of the held
                values = d[metric] if metric == "min_funnel_margin" else d.loc[d["held"], metric]
                xs, cdf = ecdf(values.to_numpy(float))
                ax.step(xs, cdf, where="post", color=COLOURS[label], label=f"{label} ({kept:.1%})")
        for ax, metric in zip(row, EFFORT, strict=True):
            if metric != "min_funnel_margin":
                ax.set_xscale("log")
                ax.xaxis.set_minor_formatter(NullFormatter())  # no overlapping 3x10^3 labels
            ax.set_title(f"{SYSTEMS[key]}: {metric.replace('_', ' ')}", fontsize=9)
            ax.set_ylim(0, 1)
            ax.grid(alpha=0.3)
        row[0].set_ylabel("empirical CDF")
        row[0].legend(fontsize=7, loc="lower right", title="held", title_fontsize=7)
    fig.suptitle(
        "random switching (dwell 0.5-4 s) and random fault times: "
        "min margin of every draw, effort of the held ones"
    )
    return fig


def tabulate(question: str, out: Path) -> Path:
    """Write ``tables/ctl-QUESTION.md`` and ``figures/controller-study/QUESTION.png``."""
    frames = {key: frame(out, f"{key}-{question}") for key in SYSTEMS}
    if question in PARAMETER:
        text, fig = one_axis_table(frames, question), one_axis_figure(frames, question)
    elif question == "fault-time":
        text, fig = fault_time_table(frames), fault_time_figure(frames)
    else:
        text, fig = mc_table(frames), mc_figure(frames)
    FIGURES.mkdir(parents=True, exist_ok=True)
    fig.savefig(FIGURES / f"{question}.png", format="png", dpi=100)
    path = TABLES / f"ctl-{question}.md"
    sources = ", ".join(f"OUT/{key}-{question}" for key in SYSTEMS)
    path.write_text(
        f"<!-- written by docs/studies/controllers/run_all.py from {sources}; do not edit -->\n"
        + text,
        encoding="utf-8",
    )
    return path


def main(argv: list[str] | None = None) -> int:
    """Run, tabulate and draw the controller study; return 0."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("/tmp/mtnftc-controller-study"))
    parser.add_argument("--no-run", action="store_true", help="only redraw and retabulate")
    args = parser.parse_args(argv)
    for question in QUESTIONS:
        if not args.no_run:
            for key in SYSTEMS:
                run(f"{key}-{question}", args.out)
        print(tabulate(question, args.out).relative_to(ROOT))
    return 0


if __name__ == "__main__":
    sys.exit(main())
