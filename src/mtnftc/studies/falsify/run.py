"""The entry point :func:`falsify`: run each optimiser at the budget, keep the worst case.

Each optimiser (:mod:`.search`) proposes generations that an :class:`~.evaluate.Evaluator`
runs, one batch call each; the rows of every simulation and the worst case make the
:class:`FalsifyResult`, which :mod:`.output` writes. A Ctrl-C stops the search; what
finished is kept and written.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mtnftc._base.files import json_plain
from mtnftc.errors import ScenarioError
from mtnftc.studies.progress import ProgressLine

from .evaluate import Evaluator
from .search import optimiser_seeds, prepare, run_optimiser
from .spec import FalsifyPlan, falsify_plan_from_dict, load_falsify_spec

__all__ = ["FalsifyResult", "falsify", "run_search"]

logger = logging.getLogger("mtnftc.falsify")


def _missing(package: str) -> ScenarioError:
    return ScenarioError(
        f'optimiser needs the {package} package: pip install "mtnftc[falsify]"',
        key="optimisers",
    )


@dataclass
class FalsifyResult:
    """What a falsification did and found.

    Attributes
    ----------
    status
        ``"complete"`` or ``"interrupted"`` (Ctrl-C: what ran is kept and written).
    falsified
        Whether a run broke the specification (a robustness below 0).
    worst_robustness, worst_values, worst_optimiser, worst_status
        The worst case found (the lowest robustness of all optimisers).
    optimisers
        Per optimiser: ``falsified``, ``best_robustness``, ``simulations``,
        ``simulations_to_falsify`` (the first run below 0, None if none),
        ``seconds``, ``simulations_per_second``.
    rows
        One dict per simulation (``robustness.csv``; a searched schedule as a dict of
        ``times`` and ``modes``).
    sim_seconds, elapsed
        Time inside the simulations, and in all.
    """

    plan: FalsifyPlan
    status: str
    falsified: bool
    worst_robustness: float
    worst_values: dict
    worst_optimiser: str
    worst_status: str
    worst_message: str
    optimisers: dict
    rows: list
    sim_seconds: float
    elapsed: float
    batch_calls: int
    worst_point: np.ndarray | None = None
    folder: Path | None = None
    reproduced_robustness: float = math.nan
    files: list = field(default_factory=list)

    @property
    def overhead(self) -> float:
        """The share of the wall time spent outside the simulations (the search's own)."""
        return 1.0 - self.sim_seconds / self.elapsed if self.elapsed > 0 else 0.0

    def summary(self) -> dict:
        """Return the result as plain data (``summary.json``, ``mtnftc falsify --json``)."""
        return json_plain(
            {
                "status": self.status,
                "specification": self.plan.specification,
                "falsified": self.falsified,
                "worst": {
                    "robustness": self.worst_robustness,
                    "optimiser": self.worst_optimiser or None,
                    "status": self.worst_status or None,
                    "message": self.worst_message or None,
                    "values": self.worst_values,
                    "reproduced_robustness": self.reproduced_robustness,
                },
                "optimisers": self.optimisers,
                "budget": self.plan.budget,
                "population": self.plan.population,
                "seed": self.plan.seed,
                "batch_calls": self.batch_calls,
                "simulation_s": round(self.sim_seconds, 3),
                "elapsed_s": round(self.elapsed, 3),
                "search_overhead": round(self.overhead, 4),
                "folder": str(self.folder) if self.folder is not None else None,
                "files": [str(f) for f in self.files],
            }
        )

    def to_pandas(self):
        """Return one row per simulation as a DataFrame; needs pandas."""
        import pandas as pd

        return pd.DataFrame(self.rows)


def _plan(spec) -> FalsifyPlan:
    if isinstance(spec, FalsifyPlan):
        return spec
    if isinstance(spec, dict):
        return falsify_plan_from_dict(spec, "<api>", Path.cwd())
    return load_falsify_spec(spec)


def _check_packages(plan: FalsifyPlan) -> None:
    if "cma" in plan.optimisers:
        try:
            import cma  # noqa: F401
        except ImportError:
            raise _missing("cma").in_source(plan.source) from None


class _Progress:
    """The search's :class:`~mtnftc.studies.progress.ProgressLine`, updated per generation."""

    def __init__(self, live: bool | None):
        self.line = ProgressLine("mtnftc.falsify", "falsify", live).start()

    def __call__(self, ev: Evaluator) -> None:
        if not self.line.shown():
            return  # the line costs ~0.1 ms a generation, a few % of a plateau's
        best = ev.best_so_far()
        self.line.update(
            f"{ev.optimiser}: {ev.count}/{ev.plan.budget} simulations, best robustness "
            f"{best:.6g}" + (f", falsified at {ev.first_falsified}" if ev.first_falsified else "")
        )

    def close(self) -> None:
        self.line.close()


def _search(plan: FalsifyPlan, ev: Evaluator, progress: _Progress) -> tuple[str, dict]:
    seeds = optimiser_seeds(plan.seed, plan.optimisers)
    per: dict = {}
    status = "complete"

    def evaluate(points: np.ndarray) -> np.ndarray:
        try:
            return ev.evaluate(points)
        finally:
            progress(ev)

    for name in plan.optimisers:
        ev.start(name)
        start = time.perf_counter()
        try:
            run_optimiser(name, evaluate, plan.dim, plan.population, seeds[name], ev.remaining)
        except KeyboardInterrupt:
            status = "interrupted"
        seconds = time.perf_counter() - start
        best = ev.best_so_far()
        per[name] = {
            "falsified": ev.first_falsified is not None,
            "best_robustness": best if math.isfinite(best) else None,
            "simulations": ev.count,
            "simulations_to_falsify": ev.first_falsified,
            "generations": ev.generation,
            "seed": seeds[name],
            "seconds": round(seconds, 3),
            "simulations_per_second": round(ev.count / seconds, 2) if seconds > 0 else None,
        }
        if status == "interrupted":
            break
    return status, per


def run_search(
    plan: FalsifyPlan, *, threads: int | None = None, progress: bool | None = False
) -> FalsifyResult:
    """Run the search of ``plan`` and return its result, writing nothing."""
    _check_packages(plan)
    prepare(plan.optimisers, plan.dim, plan.population)  # not the search's time
    ev = Evaluator(plan, threads)
    tracker = _Progress(progress)
    start = time.perf_counter()
    try:
        status, per = _search(plan, ev, tracker)
    finally:
        tracker.close()
    elapsed = time.perf_counter() - start
    worst = ev.worst()
    row = ev.rows[worst] if worst is not None else {}
    values = {p.path: row[p.path] for p in plan.params} if row else {}
    if row and plan.switching is not None:
        values["switching"] = dict(row["switching"])
    return FalsifyResult(
        plan=plan,
        status=status,
        falsified=any(v["falsified"] for v in per.values()),
        worst_robustness=row.get("robustness", math.nan),
        worst_values=values,
        worst_optimiser=row.get("optimiser", ""),
        worst_status=row.get("status", ""),
        worst_message=row.get("message", ""),
        optimisers=per,
        rows=ev.rows,
        sim_seconds=ev.sim_seconds,
        elapsed=elapsed,
        batch_calls=ev.calls,
        worst_point=ev.points[worst] if worst is not None else None,
    )


def falsify(
    spec: str | Path | dict | FalsifyPlan,
    out: str | Path | None = None,
    *,
    seed: int | None = None,
    budget: int | None = None,
    threads: int | None = None,
    progress: bool | None = None,
) -> FalsifyResult:
    """Search what the spec lets the adversary choose for the run closest to breaking it.

    Parameters
    ----------
    spec
        A falsification spec file (``docs/falsification.md``), its parsed content (a
        dict; a relative scenario path is taken from the working folder), or a
        :class:`FalsifyPlan`.
    out
        The output folder (new or empty), or None to write nothing.
    seed, budget
        Override the spec's values.
    threads
        Threads of the batch engine (default: every core).
    progress
        Draw a live line on stderr (default: when stderr is a terminal).

    Returns
    -------
    FalsifyResult

    Raises
    ------
    ScenarioError
        For a bad spec or override (nothing is written).
    OutputFolderError
        If ``out`` is not new or empty (checked before the search and again before
        anything is written).

    Examples
    --------
    >>> import mtnftc
    >>> res = mtnftc.falsify("falsify-faults.toml", "runs/falsify")  # doctest: +SKIP
    >>> res.falsified, res.worst_robustness                          # doctest: +SKIP
    """
    from dataclasses import replace

    from mtnftc.output import check_empty_folder
    from mtnftc.studies.sweep.spec import _int

    from .output import write_outputs
    from .spec import MAX_BUDGET

    plan = _plan(spec)
    try:
        if seed is not None:
            plan = replace(plan, seed=_int(seed, "seed", 0, 2**32 - 1))
        if budget is not None:
            plan = replace(plan, budget=_int(budget, "budget", 1, MAX_BUDGET))
        if threads is not None and (
            isinstance(threads, bool) or not isinstance(threads, int) or threads < 1
        ):
            raise ScenarioError(f"must be a positive integer, got {threads!r}", key="threads")
    except ScenarioError as exc:
        raise exc.in_source(plan.source) from None
    if out is not None:
        out = Path(out)
        check_empty_folder(out)
    result = run_search(plan, threads=threads, progress=progress)
    if out is not None:
        write_outputs(result, out)
    logger.info(
        "falsify %s: %s, worst robustness %.6g",
        result.status,
        "falsified" if result.falsified else "not falsified",
        result.worst_robustness,
    )
    return result
