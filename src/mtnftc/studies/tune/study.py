"""Tuning: the best values of some scenario numbers for one metric, under constraints.

:func:`tune` reads a tune spec (``docs/tuning.md``): a base scenario, bounds on some
of its numbers (gains, funnel or fault parameters...), an objective (a metric of a
single run, minimised or maximised) and constraints (``funnel_kept``,
``min_funnel_margin >= 0.2``...). It searches the bounds with SciPy's
:func:`~scipy.optimize.differential_evolution` (``vectorized=True``, seeded), whose
every generation is one :func:`mtnftc.simulate_many` call over the whole population
(:mod:`mtnftc.studies.tune.evaluate`), and writes into the output folder:

* ``best.toml``: the best scenario, a scenario file ``mtnftc run`` takes;
* ``history.csv``: one row per candidate of every generation;
* ``convergence.png``: the best objective against the generation;
* ``summary.json``: what ran, the best values, objective and metrics;
* ``spec.toml``: the spec as given.

Constraints are SciPy's (a :class:`~scipy.optimize.NonlinearConstraint` on the
candidates' slacks), handled by Lampinen's rules: a feasible candidate always beats an
infeasible one, two infeasible ones compare by their violations. A run that does not
complete (it left the funnel, diverged, was invalid) is infeasible, whatever the spec's
constraints, since its metrics cover only part of the horizon.

Examples
--------
>>> import mtnftc
>>> res = mtnftc.tune("tune-example-1.toml", "runs/tune-1")  # doctest: +SKIP
>>> res.best_values, res.best_objective                       # doctest: +SKIP
"""

from __future__ import annotations

import inspect
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mtnftc.errors import ScenarioError
from mtnftc.output import check_again, check_empty_folder
from mtnftc.scenario.files import scenario_from_dict
from mtnftc.studies.progress import ProgressLine
from mtnftc.studies.tune.evaluate import Evaluator
from mtnftc.studies.tune.spec import (
    TunePlan,
    check_population,
    load_tune_spec,
    optimiser_count,
    tune_plan_from_dict,
)

__all__ = ["TunePlan", "TuneResult", "load_tune_spec", "tune"]

logger = logging.getLogger("mtnftc.tune")


@dataclass
class TuneResult:
    """What a tune did and found.

    Attributes
    ----------
    folder
        The output folder.
    status
        ``"complete"`` or ``"interrupted"`` (Ctrl-C: the generations run are written).
    message
        SciPy's message (why the search stopped).
    feasible
        Whether the best candidate satisfies every constraint.
    best_values
        Path -> value of the best candidate.
    best_objective
        Its objective (the metric itself, also when maximised).
    best_metrics
        Its metrics used by the objective and the constraints, and its run status.
    best_invalid
        Why the best values make no valid scenario (every candidate was invalid), in
        which case ``best.toml`` is the base scenario, unchanged; else ``""``.
    generations
        Generations after the first population; ``evaluations`` variants were run in
        ``batch_calls`` calls of :func:`mtnftc.simulate_many`.
    """

    folder: Path
    status: str
    message: str
    objective: str
    direction: str
    feasible: bool
    best_values: dict
    best_objective: float
    best_metrics: dict
    generations: int
    evaluations: int
    batch_calls: int
    elapsed: float
    seed: int
    base: dict | None = None
    files: list = field(default_factory=list)
    best_invalid: str = ""

    def summary(self) -> dict:
        """Return the result as plain data (``summary.json``, ``mtnftc tune --json``)."""
        return {
            "folder": str(self.folder),
            "status": self.status,
            "message": self.message,
            "objective": self.objective,
            "direction": self.direction,
            "feasible": self.feasible,
            "best": {
                "values": self.best_values,
                "objective": _plain(self.best_objective),
                "metrics": {k: _plain(v) for k, v in self.best_metrics.items()},
                "invalid": self.best_invalid or None,
            },
            "base": self.base,
            "generations": self.generations,
            "evaluations": self.evaluations,
            "batch_calls": self.batch_calls,
            "elapsed_s": round(self.elapsed, 3),
            "seed": self.seed,
            "files": [str(f) for f in self.files],
        }

    def to_pandas(self):
        """Return the history (``history.csv``) as a DataFrame; needs pandas."""
        import pandas as pd

        return pd.read_csv(self.folder / "history.csv")


def _plain(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None  # JSON has no NaN
    return value


def _plan(spec) -> TunePlan:
    if isinstance(spec, TunePlan):
        return spec
    if isinstance(spec, dict):
        return tune_plan_from_dict(spec, "<api>", Path.cwd())
    return load_tune_spec(spec)


class _Progress:
    """The tune's :class:`~mtnftc.studies.progress.ProgressLine`, updated after each generation.

    It says the best feasible objective so far, or, until a candidate is feasible, the
    least constraint violation.
    """

    def __init__(self, plan: TunePlan, live: bool | None):
        self.plan = plan
        self.line = ProgressLine("mtnftc.tune", "tune", live)

    def start(self) -> None:
        if self.line.shown():
            self.line.start()
            self.line.update(
                f"{self.plan.population} candidates a generation, "
                f"{self.plan.maxiter} generations after the first"
            )

    def __call__(self, ev: Evaluator) -> None:
        if not self.line.shown():
            return
        gen = ev.generation
        rows = [r for r in ev.rows if r["generation"] == gen]
        feasible = sum(r["feasible"] for r in rows)
        elapsed = self.line.elapsed
        best = ev.best_so_far()
        if math.isnan(best):
            found = f"no feasible candidate yet, least violation {ev.least_violation():.3g}"
        else:
            found = f"best {self.plan.objective} {best:.6g}"
        self.line.update(
            f"generation {gen}/{self.plan.maxiter} done: {found}, feasible "
            f"{feasible}/{len(rows)}, {ev.variants / elapsed if elapsed > 0 else 0.0:.0f} "
            "variants/s"
        )

    def close(self) -> None:
        self.line.close()


def _seed_keyword() -> str:
    from scipy.optimize import differential_evolution

    return "rng" if "rng" in inspect.signature(differential_evolution).parameters else "seed"


def _search(plan: TunePlan, ev: Evaluator):
    """Run differential evolution; return SciPy's result (None if interrupted first)."""
    from scipy.optimize import NonlinearConstraint, differential_evolution

    integer = [a.integer for a in plan.axes]
    x0 = None
    if plan.include_base:
        pairs = zip(plan.axes, plan.base_values(), strict=True)
        x0 = [math.log(v) if a.log else v for a, v in pairs]
    return differential_evolution(
        ev.objective,
        [a.search_bounds() for a in plan.axes],
        strategy="best1bin",
        maxiter=plan.maxiter,
        popsize=plan.popsize,
        tol=plan.tol,
        mutation=plan.mutation,
        recombination=plan.recombination,
        polish=False,  # see docs/tuning.md: a gradient polish does not suit these metrics
        init="latinhypercube",
        updating="deferred",
        vectorized=True,
        constraints=(NonlinearConstraint(ev.constraints, 0.0, np.inf),),
        callback=ev.generation_done,
        x0=x0,
        integrality=integer if any(integer) else None,
        **{_seed_keyword(): plan.seed},
    )


def tune(
    spec: str | Path | dict | TunePlan,
    out: str | Path,
    *,
    seed: int | None = None,
    maxiter: int | None = None,
    popsize: int | None = None,
    threads: int | None = None,
    progress: bool | None = None,
) -> TuneResult:
    """Search the spec's bounds for the best objective under its constraints; write ``out``.

    Parameters
    ----------
    spec
        A tune spec file, its parsed content (a dict; a relative scenario path is taken
        from the working folder), or a :class:`TunePlan`.
    out
        The output folder: new or empty.
    seed, maxiter, popsize
        Override the spec's values (within the spec's limits: ``docs/tuning.md``).
    threads
        Threads of the batch engine (default: every core).
    progress
        Draw a live line on stderr (default: when stderr is a terminal).

    Returns
    -------
    TuneResult

    Raises
    ------
    ScenarioError
        For a bad spec, or a ``seed``, ``maxiter``, ``popsize`` or ``threads`` outside
        the spec's limits (nothing is written).
    OutputFolderError
        If ``out`` is not new or empty (nothing is written), checked before the search
        and again before the folder is written: a file put there while the tune ran is
        refused, not replaced (the tune's results are then not written).
    """
    from dataclasses import replace

    from mtnftc.studies.tune.output import write_outputs

    if threads is not None and (
        isinstance(threads, bool) or not isinstance(threads, int) or threads < 1
    ):
        raise ScenarioError(f"must be a positive integer, got {threads!r}", key="threads")
    changes = {"seed": seed, "maxiter": maxiter, "popsize": popsize}
    changes = {k: optimiser_count(k, v) for k, v in changes.items() if v is not None}
    plan = replace(_plan(spec), **changes)
    try:
        check_population(plan)
    except ScenarioError as exc:
        raise exc.in_source(plan.source) from None
    out = Path(out)
    check_empty_folder(out)
    base = scenario_from_dict(plan.scenario, plan.source)
    tracker = _Progress(plan, progress)
    ev = Evaluator(plan, base, threads, report=tracker)
    tracker.start()
    start = time.monotonic()
    status, result = "complete", None
    try:
        result = _search(plan, ev)
    except KeyboardInterrupt:
        status = "interrupted"
    finally:
        ev.finish()
        tracker.close()
    elapsed = time.monotonic() - start
    res = _result(plan, ev, result, status, out, elapsed)
    again = check_again(lambda: check_empty_folder(out), "the tune")
    res.files = write_outputs(plan, ev, res, out, check=again)
    logger.info(
        "tune %s: best %s %.6g (%s) after %d generations",
        status,
        plan.objective,
        res.best_objective,
        "feasible" if res.feasible else "infeasible",
        res.generations,
    )
    return res


def _best(ev: Evaluator, result) -> dict | None:
    if result is not None:
        return ev.lookup(result.x)
    rows = [r for r in ev.rows if r["feasible"]] or ev.rows  # interrupted: the best recorded
    if not rows:
        return None
    pick = min(rows, key=lambda r: ev.sign * r["objective"] if r["feasible"] else math.inf)
    return {
        "values": {a.path: pick[a.path] for a in ev.plan.axes},
        "objective": pick["objective"],
        "feasible": pick["feasible"],
        "status": pick["status"],
        "metrics": {m: pick[m] for m in ev.metrics},
    }


def _result(plan, ev: Evaluator, result, status: str, out: Path, elapsed: float) -> TuneResult:
    best = _best(ev, result)
    base = None
    if plan.include_base and ev.rows:
        first = ev.rows[0]  # the base values replace candidate 0 of the first population
        base = {"objective": _plain(first["objective"]), "feasible": first["feasible"]}
        base["metrics"] = {m: _plain(first[m]) for m in ev.metrics}
    message = result.message if result is not None else "interrupted by the user"
    return TuneResult(
        folder=out,
        status=status,
        message=str(message),
        objective=plan.objective,
        direction=plan.direction,
        feasible=bool(best and best["feasible"]),
        best_values=dict(best["values"]) if best else {},
        best_objective=best["objective"] if best else math.nan,
        best_metrics={**best["metrics"], "status": best["status"]} if best else {},
        generations=max(ev.generation - 1, 0),
        evaluations=ev.variants,
        batch_calls=ev.calls,
        elapsed=elapsed,
        seed=plan.seed,
        base=base,
    )
