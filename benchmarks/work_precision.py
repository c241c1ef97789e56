"""Work-precision diagram of the compiled engine's methods on the paper's two examples.

For RK45 and DOP853 over a range of tolerances (``atol = rtol / 1000``) and fixed-step
RK4 over a range of steps: the error ``max |y - y_tight|`` on the output grid against
a DOP853 run at rtol 1e-13, against the wall time of ``mtnftc.simulate()`` (median of
3, warm) and against the number of right-hand-side evaluations. Runs that do not
complete (a step too large for the funnel) are left out and listed.

Usage::

    python benchmarks/work_precision.py [--out docs/figures/work-precision.png]

writes the figure and ``benchmarks/work_precision.md`` (the numbers).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.ticker import NullFormatter

import mtnftc

EXAMPLES = ("paper-example-1", "paper-example-2")
SETTINGS = {
    "RK45": [{"rtol": r, "atol": r * 1e-3} for r in (1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9)],
    "DOP853": [
        {"rtol": r, "atol": r * 1e-3} for r in (1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10, 1e-11)
    ],
    "RK4": [{"dt": d} for d in (0.01, 0.005, 0.0025, 0.00125, 0.000625)],
}
COLORS = {"RK45": "tab:blue", "DOP853": "tab:green", "RK4": "tab:red"}


def error(res, tight) -> float:
    """Max |y - y_tight| on the output grid (breakpoint duplicates removed)."""
    _, first = np.unique(res.t, return_index=True)
    _, first_tight = np.unique(tight.t, return_index=True)
    return float(np.max(np.abs(res["y"][first] - tight["y"][first_tight])))


def measure(name: str) -> tuple[dict, list]:
    """Return ``{method: [(seconds, evaluations, error, setting)]}`` and the skipped runs."""
    sc = mtnftc.load_scenario(name)
    tight = mtnftc.simulate(sc, method="DOP853", rtol=1e-13, atol=1e-16)
    out, skipped = {}, []
    for method, settings in SETTINGS.items():
        out[method] = []
        for setting in settings:
            run = lambda: mtnftc.simulate(sc, method=method, **setting)  # noqa: B023, E731
            res = run()
            if res.status != "completed":
                skipped.append((name, method, setting, res.status))
                continue
            times = []
            for _ in range(3):
                start = time.perf_counter()
                run()
                times.append(time.perf_counter() - start)
            out[method].append((statistics.median(times), res.n_rhs, error(res, tight), setting))
    return out, skipped


def plot(results: dict, path: Path) -> None:
    """Draw error against time and against evaluations, one row per example."""
    fig, axes = plt.subplots(len(results), 2, figsize=(9, 3.4 * len(results)), squeeze=False)
    for row, (name, data) in enumerate(results.items()):
        for method, points in data.items():
            if not points:
                continue
            seconds, evals, errs, _ = zip(*points, strict=True)
            style = {"color": COLORS[method], "marker": "o", "label": method}
            if method == "RK4":
                style["label"] = "RK4 (fixed step)"
            axes[row, 0].loglog(np.array(seconds) * 1e3, errs, **style)
            axes[row, 1].loglog(evals, errs, **style)
        axes[row, 0].set_ylabel(f"{name}\nmax |y - y_tight|")
        axes[row, 0].set_xlabel("wall time of simulate() [ms]")
        axes[row, 1].set_xlabel("right-hand-side evaluations")
        for ax in axes[row]:
            ax.grid(True, which="major", alpha=0.3)
            ax.xaxis.set_minor_formatter(NullFormatter())  # no overlapping minor labels
    axes[0, 1].legend()
    fig.suptitle("Work-precision of the compiled engine (error against DOP853 at rtol 1e-13)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)


def table(results: dict, skipped: list) -> str:
    """Return the numbers as Markdown."""
    lines = [
        "# Work-precision numbers",
        "",
        "Output of `python benchmarks/work_precision.py`; figure: "
        "`docs/figures/work-precision.png`.",
        "",
        "| scenario | method | setting | simulate() | evaluations | max error |",
        "|---|---|---|---|---|---|",
    ]
    for name, data in results.items():
        for method, points in data.items():
            for seconds, evals, err, setting in points:
                text = ", ".join(f"{k} {v:g}" for k, v in setting.items())
                cells = [name, method, text, f"{seconds * 1e3:.2f} ms", str(evals), f"{err:.2e}"]
                lines.append("| " + " | ".join(cells) + " |")
    for name, method, setting, status in skipped:
        text = ", ".join(f"{k} {v:g}" for k, v in setting.items())
        lines.append(f"| {name} | {method} | {text} | {status} | - | - |")
    return "\n".join(lines) + "\n"


def main() -> int:
    """Measure, draw and write the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    here = Path(__file__).resolve().parent
    parser.add_argument(
        "--out", type=Path, default=here.parent / "docs/figures/work-precision.png"
    )
    args = parser.parse_args()
    results, skipped = {}, []
    for name in EXAMPLES:
        results[name], missing = measure(name)
        skipped += missing
    plot(results, args.out)
    text = table(results, skipped)
    (here / "work_precision.md").write_text(text, encoding="utf-8")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
