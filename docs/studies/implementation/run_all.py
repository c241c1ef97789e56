"""Regenerate the implementation study of docs/implementation.md: run the sweeps, tabulate.

For every spec in this folder (NAME = SYSTEM-QUESTION) it runs, as a user would,

    mtnftc sweep docs/studies/implementation/NAME.toml --out OUT/NAME

(a folder that holds a finished sweep is kept, an unfinished one is resumed) and writes
docs/studies/tables/implementation.md, which docs/implementation.md includes. The Parquet
data stay in OUT (default /tmp/mtnftc-implementation-studies), outside the repository.

    PYTHONPATH=src python docs/studies/implementation/run_all.py [--out DIR] [--no-run]

Six sweeps, 48 variants: about half a minute on 2 cores.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # the scripts' shared helpers, docs/studies/_sweeps.py
from _sweeps import ROOT, run_sweep  # noqa: E402

TABLE = HERE.parent / "tables" / "implementation.md"
# question -> (swept key, its name in the table, how to print a value)
QUESTIONS = {
    "sample-rate": ("implementation.sample_time", "sample rate", lambda T: f"{1 / T:g} Hz"),
    "saturation": ("implementation.saturation", "saturation s", lambda s: f"{s:g}"),
    "noise": ("implementation.noise", "noise std", lambda s: f"{s:g}"),
}


def rows(out: Path, name: str, key: str) -> pd.DataFrame:
    """Return the rows of sweep ``name``, with ``peak_input`` and ``claims``, by ``key``."""
    from mtnftc import read_sweep
    from mtnftc.studies.sweep.figures import with_peak_input

    df = with_peak_input(read_sweep(out / name))
    # Theorem 1's claims on a run: completed (signals bounded) and the funnel kept
    df["claims"] = (df["status"] == "completed") & df["funnel_kept"]
    return df.sort_values(key)


def _g(x: float) -> str:
    return "-" if not np.isfinite(x) else f"{x:.4g}"


def table(df: pd.DataFrame, key: str, label: str, show) -> str:
    """Return one Markdown row per value: status, claims, margin, peak command, errors."""
    head = (
        f"| {label} | status (t_end, s) | claims hold | min margin | peak command | "
        "rms error |\n|---|---|---|---|---|---|\n"
    )
    lines = []
    for _, r in df.iterrows():
        status = r["status"] if r["status"] == "completed" else f"{r['status']} ({r['t_end']:.3g})"
        lines.append(
            f"| {show(r[key])} | {status} | {'yes' if r['claims'] else 'no'} | "
            f"{r['min_funnel_margin']:.4f} | {_g(r['peak_input'])} | "
            f"{_g(r['rms_tracking_error'])} |"
        )
    return head + "\n".join(lines) + "\n"


def limit(df: pd.DataFrame, key: str, show, mildest_first: bool) -> str:
    """Return the harshest value up to which, from the mildest, every run held the claims."""
    ordered = df.sort_values(key, ascending=mildest_first)
    last = None
    for _, r in ordered.iterrows():
        if not r["claims"]:
            break
        last = r[key]
    if last is None:
        return "none of the values"
    if last == ordered[key].iloc[-1]:
        return f"every value swept (down to {show(last)})"
    return show(last)


def main(argv: list[str] | None = None) -> None:
    """Run the sweeps and write the tables."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("/tmp/mtnftc-implementation-studies"))
    parser.add_argument("--no-run", action="store_true", help="only retabulate")
    args = parser.parse_args(argv)
    parts = ["<!-- written by docs/studies/implementation/run_all.py; do not edit by hand -->"]
    # the mildest end of each axis: the fastest sample rate, the highest saturation, no noise
    mildest_first = {"sample-rate": True, "saturation": False, "noise": True}
    for question, (key, label, show) in QUESTIONS.items():
        for ex in (1, 2):
            name = f"ex{ex}-{question}"
            if not args.no_run:
                run_sweep(HERE / f"{name}.toml", args.out / name)
            df = rows(args.out, name, key)
            held = limit(df, key, show, mildest_first[question])
            parts += [
                f"\n### Example {ex}: {label}\n",
                f"The claims hold from the mildest value to: **{held}**.\n",
                table(df, key, label, show),
            ]
    TABLE.parent.mkdir(parents=True, exist_ok=True)
    TABLE.write_text("\n".join(parts), encoding="utf-8")
    print(f"wrote {TABLE.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
