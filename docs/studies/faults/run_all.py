"""Regenerate the fault studies of docs/faults.md: run the sweeps, write their tables.

For every spec in this folder it runs, as a user would,

    mtnftc sweep docs/studies/faults/NAME.toml --out OUT/NAME

(a folder that holds a finished sweep is kept, an unfinished one is resumed) and writes
docs/studies/tables/detection-delay.md and docs/studies/tables/gradual-faults.md, which
docs/faults.md includes. The Parquet data stay in OUT (default
/tmp/mtnftc-fault-studies), outside the repository.

    PYTHONPATH=src python docs/studies/faults/run_all.py [--out DIR] [--no-run]

Eight sweeps, 344 variants: about 45 s on 2 cores.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # the scripts' shared helpers, docs/studies/_sweeps.py
from _sweeps import run_sweep  # noqa: E402

ROOT = HERE.parents[2]
TABLE = HERE.parent / "tables" / "detection-delay.md"
GRADUAL = HERE.parent / "tables" / "gradual-faults.md"
DELAY = "implementation.detection_delay"
LOCK = "actuators.faults[1].value"
RAMP = "actuators.faults[0].ramp"
AWARE = "controller.fault_aware"


def run(name: str, out: Path) -> None:
    """Run (or resume, or keep) the sweep ``name`` into ``out/name``."""
    run_sweep(HERE / f"{name}.toml", out / name)


def rows(out: Path, name: str, by: str = DELAY) -> pd.DataFrame:
    """Return the rows of sweep ``name`` with ``peak_input`` and ``claims``, sorted ``by``."""
    from mtnftc import read_sweep
    from mtnftc.studies.sweep.figures import with_peak_input

    df = with_peak_input(read_sweep(out / name))
    # Theorem 1's claims on a run: completed (signals bounded) and the funnel kept
    df["claims"] = (df["status"] == "completed") & df["funnel_kept"]
    return df.sort_values(by)


def _g(x: float) -> str:
    return "NaN" if not np.isfinite(x) else f"{x:.4g}"


def delay_table(df: pd.DataFrame) -> str:
    """Return one Markdown row per delay: claims, margin, peak command, errors."""
    head = (
        "| delay d, s | claims hold | funnel kept | min margin | peak command max_j max_t "
        "abs u_j | max abs error, 10 s after 15 s | rms error |\n|---|---|---|---|---|---|---|\n"
    )
    lines = [
        f"| {_g(r[DELAY])} | {'yes' if r['claims'] else 'no'} | {r['funnel_kept']} | "
        f"{r['min_funnel_margin']:.4f} | {_g(r['peak_input'])} | "
        f"{_g(r['max_abs_tracking_error_after_fault_1'])} | {_g(r['rms_tracking_error'])} |"
        for _, r in df.iterrows()
    ]
    return head + "\n".join(lines) + "\n"


def lock_table(df: pd.DataFrame) -> str:
    """Return one Markdown row per lock value: over the delays, claims and extremes."""
    head = (
        "| lock value vbar_2 | claims hold at every delay | least margin (at d) | margin at "
        "d = 0 | largest peak command (at d) | peak command at d = 0 |\n"
        "|---|---|---|---|---|---|\n"
    )
    lines = []
    for value, group in df.groupby(LOCK):
        low = group.loc[group["min_funnel_margin"].idxmin()]
        high = group.loc[group["peak_input"].idxmax()]
        first = group.loc[group[DELAY].idxmin()]
        lines.append(
            f"| {_g(value)} | {'yes' if group['claims'].all() else 'no'} | "
            f"{low['min_funnel_margin']:.4f} ({_g(low[DELAY])}) | "
            f"{first['min_funnel_margin']:.4f} | {_g(high['peak_input'])} ({_g(high[DELAY])}) | "
            f"{_g(first['peak_input'])} |"
        )
    return head + "\n".join(lines) + "\n"


def largest_delay(df: pd.DataFrame) -> str:
    """Return the largest swept delay up to which the claims held in every variant."""
    held = df.groupby(DELAY)["claims"].all()
    failed = held[~held]
    if failed.empty:
        return f"every swept delay (up to {_g(held.index.max())} s)"
    below = held[held.index < failed.index.min()]
    return f"{_g(below.index.max())} s" if len(below) else "none"


def ramp_table(lock: pd.DataFrame, stuck: pd.DataFrame, aware: bool) -> str:
    """Return one Markdown row per ramp: claims, error after the fault, peak command."""
    head = (
        "| ramp, s | locked: claims | locked: max abs error, 10 s after 15 s | locked: peak "
        "command | stuck: claims | stuck: max abs error, 10 s after 15 s | stuck: peak command "
        "|\n|---|---|---|---|---|---|---|\n"
    )
    pick = [df[df[AWARE] == aware].set_index(RAMP) for df in (lock, stuck)]
    lines = []
    for ramp in pick[0].index:
        cells = []
        for df in pick:
            r = df.loc[ramp]
            cells.append(
                f"{'yes' if r['claims'] else 'no'} | "
                f"{_g(r['max_abs_tracking_error_after_fault_1'])} | {_g(r['peak_input'])}"
            )
        lines.append(f"| {_g(ramp)} | " + " | ".join(cells) + " |")
    return head + "\n".join(lines) + "\n"


def gradual(out: Path, run_sweeps: bool) -> None:
    """Run the ramp sweeps (locked and stuck actuator 2) and write their tables."""
    parts = ["<!-- written by docs/studies/faults/run_all.py; do not edit by hand -->"]
    for ex in (1, 2):
        names = (f"ex{ex}-ramp", f"ex{ex}-ramp-stuck")
        if run_sweeps:
            for name in names:
                run(name, out)
        lock, stuck = (rows(out, name, RAMP) for name in names)
        for aware in (True, False):
            who = "fault-aware" if aware else "fault-unaware"
            parts += [f"\n### Example {ex}, the {who} controller\n"]
            parts += [ramp_table(lock, stuck, aware)]
    GRADUAL.write_text("\n".join(parts), encoding="utf-8")
    print(f"wrote {GRADUAL.relative_to(ROOT)}")


def main(argv: list[str] | None = None) -> None:
    """Run the sweeps and write the tables."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("/tmp/mtnftc-fault-studies"))
    parser.add_argument("--no-run", action="store_true", help="only retabulate")
    args = parser.parse_args(argv)
    parts = [
        "<!-- written by docs/studies/faults/run_all.py; do not edit by hand -->",
    ]
    for ex in (1, 2):
        for name in (f"ex{ex}-detection-delay", f"ex{ex}-detection-delay-x-lock"):
            if not args.no_run:
                run(name, args.out)
        one, two = (
            rows(args.out, f"ex{ex}-detection-delay"),
            rows(args.out, f"ex{ex}-detection-delay-x-lock"),
        )
        parts += [
            f"\n### Example {ex}: the paper's faults\n",
            f"Claims held up to: **{largest_delay(one)}**.\n",
            delay_table(one),
            f"\n### Example {ex}: detection delay x lock value of actuator 2\n",
            f"Claims held, over every lock value, up to: **{largest_delay(two)}**.\n",
            lock_table(two),
        ]
    TABLE.parent.mkdir(parents=True, exist_ok=True)
    TABLE.write_text("\n".join(parts), encoding="utf-8")
    print(f"wrote {TABLE.relative_to(ROOT)}")
    gradual(args.out, not args.no_run)


if __name__ == "__main__":
    main()
