"""The paper's computational claim, measured: what each approximator costs per evaluation.

The paper argues for its MTN against neural-network and fuzzy approximators by a
"simple structure" and "real-time approximation". This script measures, on the compiled
engine and one scenario:

* the cost of one closed-loop right-hand side (control law, adaptive laws, plant) in
  ns, median of timed loops in the compiled driver
  (:func:`mtnftc.studies.compare.rhs_nanoseconds`);
* the wall time of a whole ``mtnftc.simulate()`` per simulated second (median of 5);
* the tracking error it buys (rms after the settle time) and the funnel margin,

for the MTN (orders 1-4, pure and full bases) and for RBF and fuzzy grid networks of
growing size (:data:`NETWORKS`: a fixed range and width, more centres). The first size
whose rms error is within 10 % of the paper's MTN (pure, m = 2) is marked as the match
("sized to give a similar tracking error").

Usage::

    python benchmarks/approximator_cost.py [--scenario paper-example-1] [--out FILE]

writes the Markdown table to ``--out`` (default
``docs/studies/tables/approximator-cost.md``, included by docs/controllers.md) and
prints it.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from dataclasses import replace
from pathlib import Path

import mtnftc
from mtnftc.control.approximators import FuzzyBasis, RBFNetwork, grid_centres
from mtnftc.studies.compare import basis_terms, rhs_nanoseconds

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "docs" / "studies" / "tables" / "approximator-cost.md"
# (name, class, centre range, width, sizes): the widths and ranges for which some sizes
# complete Example 1 at the paper's gains (a scan of ranges 1-6 and widths 0.3-3)
NETWORKS = (
    ("RBF", RBFNetwork, (-3.0, 3.0), 1.5, (3, 5, 7, 9, 11, 15)),
    ("fuzzy", FuzzyBasis, (-4.0, 4.0), 0.6, (2, 3, 5, 7, 9)),
)
MATCH = 0.10  # rms error within 10 % of the paper's MTN


def _with(sc, basis):
    return replace(sc, controller=replace(sc.controller, basis=basis))


def run_row(label: str, sc) -> dict:
    """Run one controller once (compiling its model): its accuracy and terms."""
    result = mtnftc.simulate(sc, engine="compiled")
    m = result.metrics
    return {
        "approximator": label,
        "scenario": sc,
        "terms": basis_terms(sc),
        "status": result.status,
        "evals": result.n_rhs,
        "rms": m["rms_tracking_error"] if result.status == "completed" else math.nan,
        "margin": m["min_funnel_margin"],
    }


def time_rows(rows: list[dict], rounds: int = 9) -> None:
    """Add ``ns`` (per evaluation) and ``ms_per_s`` (a whole simulate()): medians of rounds.

    Each round times every row once, the rows in turn, so that the other load of a
    shared machine falls on all rows alike.
    """
    ns: list[list[float]] = [[] for _ in rows]
    walls: list[list[float]] = [[] for _ in rows]
    for _ in range(rounds):
        for k, row in enumerate(rows):
            sc = row["scenario"]
            ns[k].append(rhs_nanoseconds(sc, count=100_000, repeat=1))
            start = time.perf_counter()
            mtnftc.simulate(sc, engine="compiled")
            walls[k].append((time.perf_counter() - start) / sc.simulation.t_final)
    for row, a, b in zip(rows, ns, walls, strict=True):
        row["ns"], row["ms_per_s"] = statistics.median(a), 1e3 * statistics.median(b)


def rows_for(sc) -> list[dict]:
    """Every approximator of the study on ``sc``, the paper's MTN first."""
    rows = [run_row("MTN pure, m = 2 (the paper's)", sc)]
    for kind in ("pure", "full"):
        for order in (1, 2, 3, 4):
            if (kind, order) != ("pure", 2):
                basis = mtnftc.MTNBasis(kind, order)
                rows.append(run_row(f"MTN {kind}, m = {order}", _with(sc, basis)))
    paper_rms = rows[0]["rms"]
    for name, network, (low, high), width, sizes in NETWORKS:
        matched = False
        for size in sizes:
            basis = network(grid_centres(low, high, size), width)
            label = f"{name}, {size} centres on [{low:g}, {high:g}], w = {width:g}"
            row = run_row(label, _with(sc, basis))
            close = row["status"] == "completed" and abs(row["rms"] / paper_rms - 1) <= MATCH
            row["match"] = close and not matched
            matched = matched or close
            rows.append(row)
    time_rows(rows)
    return rows


def table(rows: list[dict], sc) -> str:
    """Return the rows as a Markdown table, costs also relative to the paper's MTN."""
    base = rows[0]
    lines = [
        f"{sc.name}, {sc.simulation.t_final:g} s, compiled engine (RK45), "
        f"`python benchmarks/approximator_cost.py --scenario {sc.name}`:",
        "",
        "| approximator | terms (all steps) | status | ns per evaluation | x the paper's | "
        "ms per simulated s | evaluations | rms error | min margin |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        mark = " (similar error)" if r.get("match") else ""
        rms = "-" if math.isnan(r["rms"]) else f"{r['rms']:.4f}"
        lines.append(
            f"| {r['approximator']}{mark} | {r['terms']} | {r['status']} | {r['ns']:.0f} | "
            f"{r['ns'] / base['ns']:.2f} | {r['ms_per_s']:.3f} | {r['evals']} | {rms} | "
            f"{r['margin']:.3f} |"
        )
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="paper-example-1")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args()
    sc = mtnftc.load_scenario(args.scenario)
    text = table(rows_for(sc), sc)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text, encoding="utf-8")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
