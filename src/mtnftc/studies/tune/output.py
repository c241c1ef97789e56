"""A tune's output folder: the best scenario, the history, the convergence figure, a summary.

::

    DIR/best.toml         the best scenario (a scenario file: ``mtnftc run DIR/best.toml``):
                          the base scenario's file as its user wrote it, with only the
                          tuned keys (and the spec's ``set`` keys) changed
    DIR/best-resolved.toml  the same scenario resolved: every key, defaults included
    DIR/history.csv       one row per candidate of every generation
    DIR/convergence.png   the objective and the constraint violation against the generation
    DIR/summary.json      what ran and what it found (``mtnftc tune --json`` prints it)
    DIR/spec.toml         the spec as given

The folder is written as a whole (staged beside it, then renamed into place), so it
holds every file or none; it is checked again (new or empty) just before the rename,
so that a file put there while the tune ran is refused instead of replaced.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

from mtnftc.errors import ScenarioError
from mtnftc.output import _staged_folder, csv_cell, figure_bytes
from mtnftc.scenario.files import edited_file_text, scenario_from_dict, scenario_to_toml
from mtnftc.studies.sweep.spec import apply_values
from mtnftc.studies.tune.evaluate import Evaluator
from mtnftc.studies.tune.spec import TunePlan

__all__ = [
    "best_data",
    "best_file_text",
    "best_scenario_text",
    "convergence_figure",
    "history_csv",
    "write_outputs",
]

FEASIBLE_COLOUR = "#2ca02c"
INFEASIBLE_COLOUR = "#d62728"


def best_data(plan: TunePlan, values: dict) -> dict:
    """Return the base scenario's dict with ``values`` set and the name ``NAME-tuned``."""
    data = apply_values(plan.scenario, list(values.items()), "<tune>")
    data["name"] = f"{data.get('name', 'scenario')}-tuned"
    return data


def best_scenario_text(plan: TunePlan, values: dict, header: list[str]) -> str:
    """Return the base scenario with ``values`` set, resolved, as scenario-file text with a header.

    Every key is written, defaults included (``best-resolved.toml``).
    """
    body = scenario_to_toml(scenario_from_dict(best_data(plan, values), "<tune>"))
    return _comments(header) + body


def best_file_text(plan: TunePlan, data: dict, paths: list[str], header: list[str]) -> str:
    """Return the base scenario's own file with the keys at ``paths`` set as in ``data``.

    The spec's ``set`` keys and ``paths`` change, the rest stays as the user wrote it
    (:func:`mtnftc.scenario.files.edited_file_text`; the resolved scenario where the file
    cannot be kept, such as a base given as a dict).
    """
    keys = [item.split("=", 1)[0].strip() for item in plan.base_set]
    return _comments(header) + edited_file_text(plan.base_text, data, [*keys, *paths], "<tune>")


def _comments(lines: list[str]) -> str:
    return "".join(f"# {line}\n" for line in lines)


def history_csv(ev: Evaluator) -> str:
    """Return the history as CSV text: generation, candidate, values, objective, feasible..."""
    names = ["generation", "candidate", *(a.path for a in ev.plan.axes)]
    names += ["objective", "feasible", "status", *ev.metrics]
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(names)
    for row in ev.rows:
        writer.writerow([csv_cell(row[n]) for n in names])
    return buffer.getvalue()


def convergence_figure(ev: Evaluator):
    """Return the convergence figure: the objective, the constraint violation, the feasible share.

    Top, every candidate's objective (feasible ones green dots, infeasible ones red
    crosses) and the best feasible objective up to each generation; the axis spans the
    feasible values (infeasible ones off it are drawn on its edge), or, while none is
    feasible, every value, on a log (or symmetric log) scale where they span decades.
    Middle, the constraint violation of the infeasible candidates and the least so far,
    on a log scale: what the search improves until a candidate is feasible. Below, the
    share of feasible candidates per generation.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.0, 6.4), layout="constrained")
    FigureCanvasAgg(fig)
    top, middle, bottom = fig.subplots(3, 1, sharex=True, height_ratios=(3, 2, 1))
    gen = np.array([r["generation"] for r in ev.rows], dtype=int)
    obj = np.array([r["objective"] for r in ev.rows], dtype=float)
    ok = np.array([r["feasible"] for r in ev.rows], dtype=bool)
    generations = np.arange(gen.max() + 1) if gen.size else np.arange(0)
    _objective_panel(top, ev, gen, obj, ok, generations)
    violation = np.array([r.get("violation", np.nan) for r in ev.rows], dtype=float)
    _violation_panel(middle, gen, violation, ok, generations)
    share = [ok[gen == g].mean() if np.any(gen == g) else np.nan for g in generations]
    bottom.plot(generations, share, color=FEASIBLE_COLOUR, marker=".")
    bottom.set_ylim(-0.05, 1.05)
    bottom.set_ylabel("feasible share")
    bottom.set_xlabel("generation")
    bottom.xaxis.get_major_locator().set_params(integer=True)
    return fig


def _objective_panel(ax, ev: Evaluator, gen, obj, ok, generations) -> None:
    finite = np.isfinite(obj)
    lo, hi, scale = _limits(obj[ok & finite] if np.any(ok & finite) else obj[finite])
    shown = np.clip(obj, lo, hi)  # infeasible far-off values (a diverging run) on the edge
    ax.scatter(
        gen[ok & finite], shown[ok & finite], s=8, c=FEASIBLE_COLOUR, alpha=0.5,
        label="feasible candidate" if np.any(ok & finite) else None,
    )  # fmt: skip
    clipped = " (clipped to the axes)" if np.any(ok & finite) else ""
    ax.scatter(
        gen[~ok & finite], shown[~ok & finite], s=12, c=INFEASIBLE_COLOUR, marker="x",
        alpha=0.5, label=f"infeasible candidate{clipped}",
    )  # fmt: skip
    best = []
    for g in generations:
        values = obj[(gen <= g) & ok]
        best.append((values.min() if ev.sign > 0 else values.max()) if values.size else np.nan)
    if np.any(ok):
        ax.step(
            generations, best, where="post", color="black", lw=1.5, label="best feasible so far"
        )
    else:
        ax.text(
            0.5, 0.95, "no feasible candidate", transform=ax.transAxes, ha="center", va="top",
            color=INFEASIBLE_COLOUR,
        )  # fmt: skip
    if scale == "symlog":
        ax.set_yscale("symlog", linthresh=max(np.min(np.abs(obj[finite & (obj != 0)])), 1e-12))
    elif scale == "log":
        ax.set_yscale("log")
    if np.isfinite(lo):
        ax.set_ylim(lo, hi)
    what = "minimised" if ev.sign > 0 else "maximised"
    ax.set_ylabel(ev.plan.objective)
    ax.set_title(f"{ev.plan.objective} ({what}): {len(ev.rows)} candidates")
    ax.legend(loc="best", fontsize="small")


def _violation_panel(ax, gen, violation, ok, generations) -> None:
    """Draw the infeasible candidates' violations and the least so far (log scale)."""
    bad = ~ok & np.isfinite(violation) & (violation > 0)
    ax.scatter(gen[bad], violation[bad], s=12, c=INFEASIBLE_COLOUR, marker="x", alpha=0.5)
    least = []
    for g in generations:
        values = violation[(gen <= g) & np.isfinite(violation)]
        least.append(values.min() if values.size else np.nan)
    positive = np.array(least, dtype=float)
    positive[positive <= 0] = np.nan  # feasible from there on: off the log axis
    if np.any(np.isfinite(positive)):  # until a candidate is feasible
        ax.step(generations, positive, where="post", color="black", lw=1.5, label="least so far")
        ax.legend(loc="best", fontsize="small")
    if np.any(bad):
        ax.set_yscale("log")
    else:
        ax.text(0.5, 0.5, "every candidate feasible", transform=ax.transAxes, ha="center")
    ax.set_ylabel("constraint violation")


def _limits(values: np.ndarray) -> tuple[float, float, str]:
    """Return the objective axis's limits (the values' span, padded) and its scale."""
    if not values.size:
        return -np.inf, np.inf, "linear"
    lo, hi = float(values.min()), float(values.max())
    if lo > 0 and hi / lo > 20:
        return lo / 1.5, hi * 1.5, "log"
    small = np.min(np.abs(values[values != 0])) if np.any(values != 0) else 1.0
    if hi - lo > 1e4 * small:  # decades across 0: a linear axis would show one dot
        return lo - 0.5 * abs(lo), hi + 0.5 * abs(hi), "symlog"
    pad = 0.1 * (hi - lo) or 0.1 * abs(hi) or 1.0
    return lo - pad, hi + pad, "linear"


def _header(plan: TunePlan, res) -> list[str]:
    state = "feasible" if res.feasible else "INFEASIBLE: no candidate met every constraint"
    lines = [
        f"Tuned by mtnftc tune ({plan.source}): {plan.objective} {plan.direction}d "
        f"= {res.best_objective!r} ({state}).",
        f"Constraints: {', '.join(c.text for c in plan.constraints) or 'none'}; "
        f"seed {plan.seed}, {res.generations} generations, {res.evaluations} runs.",
    ]
    lines += [f"  {path} = {value!r}" for path, value in res.best_values.items()]
    return lines


def _best_texts(plan: TunePlan, res) -> tuple[str, str]:
    """Return ``best.toml`` and ``best-resolved.toml``: the best scenario, or the base one.

    ``best.toml`` is the base scenario's file with the tuned keys changed
    (:func:`best_file_text`), ``best-resolved.toml`` every key of it, defaults included.
    The best candidate is invalid only when no candidate ran at all (an invalid run is
    worse than any that ran): both are then the base scenario, unchanged, their header
    saying so; ``res.best_invalid`` holds the reason.
    """
    try:
        data = best_data(plan, res.best_values)
        resolved = scenario_to_toml(scenario_from_dict(data, "<tune>"))
        paths = ["name", *res.best_values]
    except ScenarioError as exc:
        res.best_invalid = exc.reason if exc.key is None else f"{exc.key}: {exc.reason}"
        data, paths = plan.scenario, []
        resolved = scenario_to_toml(scenario_from_dict(data, "<tune>"))
    header = _header(plan, res)
    if res.best_invalid:
        header[1:1] = [
            f"The best values found make no valid scenario ({res.best_invalid}):",
            "this file is the BASE scenario, unchanged; the values below are not set in it.",
        ]
    own = [
        *header,
        "The base scenario's file with the tuned keys changed; every key, "
        "defaults included: best-resolved.toml.",
    ]
    return best_file_text(plan, data, paths, own), _comments(header) + resolved


def write_outputs(plan: TunePlan, ev: Evaluator, res, out: Path, check=None) -> list[Path]:
    """Write the tune's folder (see the module docstring); return the files written.

    ``check`` (the tune's check of ``out``) runs again just before the folder is moved
    into place: a file that appeared in ``out`` while the tune ran is refused, not lost.
    """
    names = ["spec.toml", "history.csv", "convergence.png", "summary.json"]
    if res.best_values:
        names[:0] = ["best.toml", "best-resolved.toml"]
    files = [out / n for n in names]
    res.files = files
    best = _best_texts(plan, res) if res.best_values else None
    with _staged_folder(out, check) as write:
        if best is not None:
            write("best.toml", best[0].encode("utf-8"))
            write("best-resolved.toml", best[1].encode("utf-8"))
        spec = plan.text or "# this tune was started from Python; summary.json holds its plan\n"
        write("spec.toml", spec.encode("utf-8"))
        write("history.csv", history_csv(ev).encode("utf-8"))
        write("convergence.png", figure_bytes(convergence_figure(ev)))
        summary = {**res.summary(), "plan": plan.describe()}
        write("summary.json", (json.dumps(summary, indent=2) + "\n").encode("utf-8"))
    return files
