"""Regenerate the committed sweep studies of docs/studies.md: run, plot, tabulate.

For every spec in this folder it runs, as a user would,

    mtnftc sweep docs/studies/NAME.toml --out OUT/NAME
    mtnftc sweep-plot OUT/NAME

(a folder that holds a finished sweep is kept, an unfinished one is resumed), copies
the figures into docs/figures/studies/, draws the aware-vs-unaware comparisons and
writes the summary tables docs/studies/tables/*.md that docs/studies.md includes.
The Parquet data stay in OUT (default /tmp/mtnftc-studies), outside the repository.

    PYTHONPATH=src python docs/studies/run_all.py [--out DIR] [--only NAME ...] [--no-run]

``--no-run`` redraws and retabulates from the folders in OUT without running a sweep.
About 40,000 variants: 10-15 minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

import numpy as np
import pandas as pd

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))  # the scripts' shared helpers, docs/studies/_sweeps.py
from _sweeps import mtnftc, run_sweep  # noqa: E402

DOCS = HERE.parent
FIGURES = DOCS / "figures" / "studies"
TABLES = HERE / "tables"
PAIRS = [  # (table name, aware spec, unaware spec)
    (f"{stem}", f"{stem}", f"{stem}-unaware")
    for stem in (
        "ex1-fault-time-x-severity",
        "ex1-lock-x-fault-time",
        "ex2-fault-time-x-severity",
        "ex2-lock-x-fault-time",
        "mc-random-switching-ex1",
        "mc-random-switching-ex2",
    )
]
QUANTILES = (0.0, 0.05, 0.5, 0.95, 1.0)
METRICS = {  # column -> how the tables name it
    "min_funnel_margin": "min funnel margin",
    "rms_tracking_error": "rms tracking error",
    "max_abs_tracking_error_after_fault_1": "max abs error, 10 s after fault 1",
    "max_abs_tracking_error_after_fault_2": "max abs error, 10 s after fault 2",
    "peak_input": "peak input max_j max_t abs u_j",
    "control_energy": "control energy",
}


def run(name: str, out: Path, sweep: bool = True) -> None:
    """Run (or resume, or keep) the sweep ``name`` into ``out/name``; redraw its figures."""
    folder = out / name
    if sweep:
        run_sweep(HERE / f"{name}.toml", folder)
    mtnftc("sweep-plot", str(folder))


def copy_figures(name: str, out: Path) -> list[Path]:
    """Copy ``out/name/figures/*.png`` to ``docs/figures/studies/name-KIND.png``."""
    FIGURES.mkdir(parents=True, exist_ok=True)
    copied = []
    for png in sorted((out / name / "figures").glob("*.png")):
        target = FIGURES / f"{name}-{png.name}"
        shutil.copyfile(png, target)
        copied.append(target)
    return copied


def table(out: Path, name: str) -> pd.DataFrame:
    """Return the rows of sweep ``name``, with ``peak_input``."""
    from mtnftc import read_sweep
    from mtnftc.studies.sweep.figures import with_peak_input

    return with_peak_input(read_sweep(out / name))


def _g(x: float) -> str:
    return "NaN" if not np.isfinite(x) else f"{x:.4g}"


def summary(aware: pd.DataFrame, unaware: pd.DataFrame) -> str:
    """Return a Markdown table: counts and the quantiles of each metric, aware beside unaware."""
    head = "| | fault-aware | fault-unaware |\n|---|---|---|\n"
    rows = [
        f"| variants | {len(aware)} | {len(unaware)} |",
        "| status | "
        + " | ".join(
            ", ".join(f"{s} {n}" for s, n in df["status"].value_counts().items())
            for df in (aware, unaware)
        )
        + " |",
        "| funnel kept | "
        + " | ".join(f"{df['funnel_kept'].mean():.2%}" for df in (aware, unaware))
        + " |",
    ]
    for column, label in METRICS.items():
        if column not in aware:
            continue
        cells = [
            " / ".join(_g(q) for q in df[column].quantile(QUANTILES).to_numpy())
            for df in (aware, unaware)
        ]
        rows.append(f"| {label}: min / 5 % / median / 95 % / max | {cells[0]} | {cells[1]} |")
    return head + "\n".join(rows) + "\n"


def extremes(df: pd.DataFrame, x: str, y: str) -> str:
    """Return one Markdown line per controller: where the margin is least, the input largest."""
    low = df.loc[df["min_funnel_margin"].idxmin()]
    high = df.loc[df["peak_input"].idxmax()]
    spread = np.ptp(df["min_funnel_margin"])
    return (
        f"least margin {_g(low['min_funnel_margin'])} (spread over the map {_g(spread)}) "
        f"at {x} = {_g(low[x])}, {y} = {_g(low[y])}; "
        f"largest peak input {_g(high['peak_input'])} at {x} = {_g(high[x])}, "
        f"{y} = {_g(high[y])}"
    )


def paired(aware: pd.DataFrame, unaware: pd.DataFrame) -> str:
    """Return the variant-by-variant comparison of a Monte-Carlo pair (same draws in both)."""
    a, u = aware.set_index("variant"), unaware.set_index("variant")
    same = all(
        np.array_equal(a[c].to_numpy(), u[c].to_numpy())
        for c in a.columns
        if c.startswith(("actuators.", "switching."))
    )
    d = (u["min_funnel_margin"] - a["min_funnel_margin"]).to_numpy()
    r = (u["rms_tracking_error"] / a["rms_tracking_error"]).to_numpy()
    return (
        f"Paired over the {len(d)} variants (same draws in both: {same}): unaware minus aware "
        f"min funnel margin {_g(np.nanmin(d))} / {_g(np.nanmedian(d))} / {_g(np.nanmax(d))} "
        f"(min / median / max), lower for the unaware controller in {np.mean(d < 0):.1%} "
        f"of them; rms tracking error ratio unaware / aware {_g(np.nanmin(r))} / "
        f"{_g(np.nanmedian(r))} / {_g(np.nanmax(r))}.\n"
    )


def sensitivity(out: Path, name: str) -> str:
    """Return the first-order Sobol indices (RBD-FAST) of a Monte-Carlo sweep as Markdown."""
    path = out / name / "sensitivity.csv"
    if not path.is_file():
        return ""
    s = pd.read_csv(path)
    s = s[s["metric"].isin(["min_funnel_margin", "rms_tracking_error", "control_energy"])]
    wide = s.pivot_table("S1", index="metric", columns="axis").round(2)
    lines = ["| S1 (RBD-FAST) | " + " | ".join(wide.columns) + " |"]
    lines.append("|---" * (len(wide.columns) + 1) + "|")
    for metric, row in wide.iterrows():
        cells = (f"{v:.2f}".replace("-0.00", "0.00") for v in row)  # estimates may dip below 0
        lines.append(f"| {metric} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def ecdf_figure(aware: pd.DataFrame, unaware: pd.DataFrame, title: str):
    """Empirical CDFs of the min margin, rms error and peak input, aware and unaware overlaid."""
    from mtnftc.studies.sweep.figures import _figure, ecdf

    names = ("min_funnel_margin", "rms_tracking_error", "peak_input")
    fig, axes = _figure(1, len(names), (4.4 * len(names), 3.4))
    for ax, name in zip(axes, names, strict=True):
        for df, label, colour in ((aware, "aware", "C0"), (unaware, "unaware", "C1")):
            xs, cdf = ecdf(df[name].to_numpy(float))
            kept = df["funnel_kept"].mean()
            ax.step(xs, cdf, where="post", color=colour, label=f"{label} (kept {kept:.1%})")
        ax.set_xlabel(name.replace("_", " "))
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("empirical CDF")
    axes[0].legend(fontsize=8, loc="lower right")
    fig.suptitle(title)
    return fig


def save(fig, path: Path) -> None:
    """Save ``fig`` as a PNG (the sweep figures' resolution)."""
    fig.savefig(path, format="png", dpi=110)


def tabulate(stem: str, aware_name: str, unaware_name: str, out: Path) -> Path:
    """Write ``tables/stem.md`` (and the Monte-Carlo comparison figure) for one pair."""
    aware, unaware = table(out, aware_name), table(out, unaware_name)
    text = [summary(aware, unaware)]
    if stem.startswith("mc-"):
        text.append("\n" + paired(aware, unaware))
        for name, label in ((aware_name, "fault-aware"), (unaware_name, "fault-unaware")):
            indices = sensitivity(out, name)
            if indices:
                text.append(f"\nFirst-order Sobol indices, {label}:\n\n{indices}")
        example = stem.rsplit("-", 1)[1].replace("ex", "Example ")
        title = f"{example}, random switching and fault times: {len(aware)} paired variants"
        save(ecdf_figure(aware, unaware, title), FIGURES / f"{stem}-aware-vs-unaware.png")
    else:
        axes = [c for c in aware.columns if c.startswith("actuators.")][:2]
        for df, label in ((aware, "fault-aware"), (unaware, "fault-unaware")):
            text.append(f"\n{label}: {extremes(df, *axes)}.\n")
    TABLES.mkdir(exist_ok=True)
    path = TABLES / f"{stem}.md"
    path.write_text(
        f"<!-- written by docs/studies/run_all.py from OUT/{aware_name} and "
        f"OUT/{unaware_name}; do not edit -->\n" + "".join(text),
        encoding="utf-8",
    )
    return path


def main(argv: list[str] | None = None) -> int:
    """Run, plot and tabulate the studies; return 0."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("/tmp/mtnftc-studies"))
    parser.add_argument("--only", nargs="+", metavar="NAME", help="table names (default: all)")
    parser.add_argument("--no-run", action="store_true", help="only redraw and retabulate")
    args = parser.parse_args(argv)
    pairs = [p for p in PAIRS if args.only is None or p[0] in args.only]
    for stem, aware_name, unaware_name in pairs:
        for name in (aware_name, unaware_name):
            run(name, args.out, sweep=not args.no_run)
            copy_figures(name, args.out)
        print(tabulate(stem, aware_name, unaware_name, args.out).relative_to(DOCS.parent))
    return 0


if __name__ == "__main__":
    sys.exit(main())
