"""A falsification's output folder: the worst case, the robustness curves, a summary.

::

    DIR/worst.toml        the worst case found, a scenario file (``mtnftc run DIR/worst.toml``):
                          the base scenario's file as its user wrote it, with only the
                          searched keys (and the spec's ``set`` keys) changed; a searched
                          switching schedule is its ``[switching]`` table
    DIR/worst-resolved.toml  the same scenario resolved: every key, defaults included
    DIR/worst/            its run folder (as ``mtnftc run`` writes it) and report.html
    DIR/robustness.csv    one row per simulation: optimiser, robustness, best so far, values
    DIR/robustness.png    the best robustness against the simulations, per optimiser
    DIR/summary.json      falsified or not, the best robustness, simulations to falsify...
    DIR/spec.toml         the spec as given

The top files are written as a whole (staged beside the folder, then renamed into
place); the worst case's run folder and page are written into it afterwards.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

from mtnftc.errors import ScenarioError
from mtnftc.output import (
    _staged_folder,
    check_again,
    check_empty_folder,
    csv_cell,
    figure_bytes,
    write_run,
)
from mtnftc.scenario.files import edited_file_text, scenario_from_dict, scenario_to_toml
from mtnftc.simulation.simulate import simulate
from mtnftc.studies.report import write_report

from .robustness import FUNNEL, StlMonitor, funnel_robustness

__all__ = ["robustness_csv", "robustness_figure", "write_outputs"]

_COLOURS = {"cma": "#1f77b4", "de": "#ff7f0e", "random": "#7f7f7f", "sobol": "#2ca02c"}


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, dict):  # a schedule: JSON, made here rather than per run searched
        return json.dumps(value)
    return csv_cell(value)


def robustness_csv(result) -> str:
    """Return ``robustness.csv``: one row per simulation, in the order run."""
    names = ["optimiser", "simulation", "generation", "robustness", "best_so_far"]
    names += ["status", "stop_time", "min_funnel_margin"]
    names += [p.path for p in result.plan.params]
    if result.plan.switching is not None:
        names.append("switching")
    names.append("message")
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(names)
    for row in result.rows:
        writer.writerow([_cell(row.get(n)) for n in names])
    return buffer.getvalue()


def robustness_figure(result):
    """Return the figure: each run's robustness (dots), the best so far (line), per optimiser."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.0, 4.2), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    for name in result.plan.optimisers:
        rows = [r for r in result.rows if r["optimiser"] == name]
        if not rows:
            continue
        colour = _COLOURS.get(name)
        sims = [r["simulation"] for r in rows]
        ax.plot(sims, [r["robustness"] for r in rows], ".", color=colour, alpha=0.25, ms=3)
        best = [r["best_so_far"] if math.isfinite(r["best_so_far"]) else math.nan for r in rows]
        ax.step(sims, best, where="post", color=colour, label=name)
    ax.axhline(0.0, color="k", lw=0.8, ls="--")
    ax.set_xlabel("simulations")
    spec = result.plan.specification
    ax.set_ylabel("robustness" + (" (min funnel margin)" if spec == FUNNEL else ""))
    ax.set_title(f"falsifying: {spec}" if len(spec) < 70 else "falsifying the STL formula")
    if ax.get_legend_handles_labels()[0]:
        ax.legend()
    return fig


def _header(result) -> list[str]:
    plan = result.plan
    verdict = "FALSIFIED" if result.falsified else "not falsified"
    lines = [
        f"The worst case found by mtnftc falsify ({plan.source}): {verdict}.",
        f"Specification: {plan.specification}; robustness {result.worst_robustness!r} "
        f"({result.worst_status}), found by {result.worst_optimiser}.",
        f"Seed {plan.seed}, budget {plan.budget} simulations per optimiser.",
    ]
    for path, value in result.worst_values.items():
        lines.append(f"  {path} = {json.dumps(value)}")
    return lines


def worst_data(result) -> dict:
    """Return the worst case's scenario dict: the candidate's, named ``NAME-worst``."""
    data = result.plan.candidate_dict(result.worst_point)
    data["name"] = f"{data.get('name', 'scenario')}-worst"
    return data


def worst_scenario(result):
    """Return the worst case's scenario (built from the scenario dict it was run from)."""
    return scenario_from_dict(worst_data(result), "<falsify>")


def worst_file_text(result, header: list[str]) -> str:
    """Return ``worst.toml``: the base scenario's own file with the searched keys changed.

    The spec's ``set`` keys, the name and the searched keys change (a schedule as the
    ``switching`` table), the rest stays as the user wrote it
    (:func:`mtnftc.scenario.files.edited_file_text`; the resolved scenario where the file
    cannot be kept, such as a base given as a dict).
    """
    plan = result.plan
    keys = [item.split("=", 1)[0].strip() for item in plan.base_set]
    keys += ["name", *(path for path, _ in plan.items(result.worst_point))]
    body = edited_file_text(plan.base_text, worst_data(result), keys, "<falsify>")
    return "".join(f"# {line}\n" for line in header) + body


def reproduce(result, sc) -> tuple:
    """Run the worst case with :func:`mtnftc.simulate`; return ``(result, robustness)``."""
    res = simulate(sc)
    spec = result.plan.specification
    if spec == FUNNEL:
        margin = float(res.metrics["min_funnel_margin"])
        rob = funnel_robustness(res.status, margin, res.stop_time, sc.simulation.t_final)
    else:
        rob = StlMonitor(spec, sc).robustness(res)
    return res, rob


def write_outputs(result, out: Path) -> list[Path]:
    """Write the falsification's folder (module documentation); return the files written."""
    result.folder = out
    worst = None
    if result.worst_point is not None:
        try:
            sc = worst_scenario(result)
        except ScenarioError:  # not reached: the worst case ran, so its scenario is valid
            sc = None
        if sc is not None:
            worst, result.reproduced_robustness = reproduce(result, sc)
    names = ["spec.toml", "robustness.csv", "robustness.png", "summary.json"]
    if worst is not None:
        names[:0] = ["worst.toml", "worst-resolved.toml"]
    result.files = [out / n for n in names]
    if worst is not None:
        result.files += [out / "worst", out / "worst" / "report.html"]
    with _staged_folder(
        out, check_again(lambda: check_empty_folder(out), "the falsification")
    ) as write:
        if worst is not None:
            header = _header(result)
            own = [
                *header,
                "The base scenario's file with the searched keys changed; every key, "
                "defaults included: worst-resolved.toml.",
            ]
            write("worst.toml", worst_file_text(result, own).encode("utf-8"))
            text = "".join(f"# {line}\n" for line in header) + scenario_to_toml(worst.scenario)
            write("worst-resolved.toml", text.encode("utf-8"))
        spec = result.plan.text or "# started from Python; summary.json holds the plan\n"
        write("spec.toml", spec.encode("utf-8"))
        write("robustness.csv", robustness_csv(result).encode("utf-8"))
        write("robustness.png", figure_bytes(robustness_figure(result)))
        summary = {**result.summary(), "plan": result.plan.describe()}
        write("summary.json", (json.dumps(summary, indent=2) + "\n").encode("utf-8"))
    if worst is not None:
        command = ["mtnftc", "run", str(out / "worst.toml")]
        write_run(worst, out / "worst", command=command)
        write_report(out / "worst")
    return result.files
