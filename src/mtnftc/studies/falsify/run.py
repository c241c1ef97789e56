"""The entry point :func:`falsify`: run each optimiser at the budget, keep the worst case.

The candidates of a generation run in one :func:`mtnftc.simulate_many` call (the
scenario's numbers as parameter arrays, the searched switching signals as schedules),
from which the funnel specification's robustness is read (its metrics hold the min
funnel margin on the output points and every accepted integrator step). Two kinds of
candidate need more than that:

* a number inside an expression (``E``'s scale, a number of ``y_d``) makes another
  structure, which a batch cannot mix: the generation runs as one batch call per
  structure (per candidate);
* an STL specification needs the series: each candidate runs with
  :func:`mtnftc.simulate` (the compiled engine), one after the other.

A Ctrl-C stops the search; what finished is kept and written.
"""

from __future__ import annotations

import json
import logging
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ...batch import _variants, simulate_many
from ...errors import ScenarioError
from ...scenario import Scenario
from ...scenario_file import scenario_from_dict
from ...simulate import simulate
from ...switching import ScheduledSwitching
from .robustness import FUNNEL, StlMonitor, funnel_robustness
from .search import optimiser_seeds, run_optimiser
from .spec import FalsifyPlan, falsify_plan_from_dict, load_falsify_spec

__all__ = ["Evaluator", "FalsifyResult", "falsify"]

logger = logging.getLogger("mtnftc.falsify")


def _missing(package: str) -> ScenarioError:
    return ScenarioError(
        f'optimiser needs the {package} package: pip install "mtnftc[falsify]"',
        key="optimisers",
    )


class Evaluator:
    """Run generations of candidates, one batch call each; keep every row and the best.

    ``rows`` holds one dict per simulation, of every optimiser, in the order run.
    ``sim_seconds`` is the time spent inside the batch (or simulation) calls.
    """

    def __init__(self, plan: FalsifyPlan, threads: int | None = None):
        self.plan = plan
        self.threads = threads
        self.monitor = (
            None
            if plan.specification == FUNNEL
            else StlMonitor(plan.specification, scenario_from_dict(plan.scenario, plan.source))
        )
        self.rows: list[dict] = []
        self.points: list[np.ndarray] = []  # each row's unit coordinates
        self.sim_seconds = 0.0
        self.calls = 0
        self._groups: dict = {}
        self._tables: dict = {}  # the generation's schedules, by unit coordinates
        self.optimiser = ""
        self.count = 0
        self.generation = 0
        self.first_falsified: int | None = None

    def start(self, name: str) -> None:
        """Start counting for optimiser ``name``."""
        self.optimiser, self.count, self.generation, self.first_falsified = name, 0, 0, None

    def remaining(self) -> int:
        """Return how many simulations the current optimiser may still run (0: stop)."""
        if self.plan.stop_when_falsified and self.first_falsified is not None:
            return 0
        return max(self.plan.budget - self.count, 0)

    def _group(self, key: tuple, u: np.ndarray) -> Scenario | ScenarioError:
        if key not in self._groups:
            if len(self._groups) > 64:
                self._groups.clear()
            try:
                data = self.plan.scenario
                items = self.plan.expression_items(u)
                if items:
                    from ..._sweep_spec import apply_values

                    data = apply_values(data, items, self.plan.source)
                self._groups[key] = scenario_from_dict(data, self.plan.source)
            except ScenarioError as exc:
                self._groups[key] = exc
        return self._groups[key]

    def _params(self, points: np.ndarray) -> dict:
        plan = self.plan
        params = {
            p.path: p.value(points[:, j]) for j, p in enumerate(plan.params) if p.kind == "number"
        }
        if plan.switching is not None:
            tables = [plan.switching.table(u[len(plan.params) :], plan.t_final) for u in points]
            self._tables.update({u.tobytes(): t for u, t in zip(points, tables, strict=True)})
            params["switching"] = [
                ScheduledSwitching(tuple(t["times"]), tuple(t["modes"])) for t in tables
            ]
        return params

    def _run_group(self, base: Scenario, points: np.ndarray) -> list[tuple]:
        """Return ``(robustness, status, stop time, min margin, message)`` of each point.

        The time spent here counts as the simulations' (:attr:`sim_seconds`): the variants'
        building and validation (the schedules' too), and the batch call.
        """
        start = time.perf_counter()
        try:
            params = self._params(points)
            if self.monitor is None:
                batch = (
                    simulate_many(base, params or None, threads=self.threads)
                    if params
                    else (simulate_many([base] * len(points), threads=self.threads))
                )
                out = self._batch_rows(batch, base)
                if batch.interrupted:
                    raise _Partial(out)
                return out
            return self._simulate_rows(base, params, len(points))
        finally:
            self.sim_seconds += time.perf_counter() - start
            self.calls += 1

    def _batch_rows(self, batch, base: Scenario) -> list[tuple]:
        m = batch.metrics
        t_final = base.simulation.t_final
        out = []
        for i in range(len(batch)):
            status = str(m["status"][i])
            stop = float(m["event_time"][i])
            if not math.isfinite(stop):
                stop = float(m["t_end"][i])
            margin = float(m["min_funnel_margin"][i])
            rob = funnel_robustness(status, margin, stop, t_final)
            out.append((rob, status, stop, margin, str(m["message"][i])))
        return out

    def _simulate_rows(self, base: Scenario, params: dict, count: int) -> list[tuple]:
        variants, _ = _variants(base, params) if params else ([base] * count, {})
        out: list[tuple] = []
        try:
            for sc in variants:
                if isinstance(sc, ScenarioError):
                    out.append((math.nan, "invalid", math.nan, math.nan, str(sc)))
                    continue
                res = simulate(sc, engine="compiled")
                try:
                    rob = self.monitor.robustness(res)
                except ValueError as exc:
                    out.append((math.nan, res.status, res.stop_time, math.nan, str(exc)))
                    continue
                margin = float(res.metrics["min_funnel_margin"])
                out.append((rob, res.status, res.stop_time, margin, res.message))
        except KeyboardInterrupt:
            raise _Partial(out) from None
        return out

    def evaluate(self, points: np.ndarray) -> np.ndarray:
        """Run one generation (``(k, d)`` unit coordinates); return each robustness."""
        points = np.atleast_2d(np.asarray(points, dtype=float))
        expression = [j for j, p in enumerate(self.plan.params) if p.in_expression]
        keys = [tuple(u[expression].tolist()) for u in points]
        results: list = [None] * len(points)
        try:
            for key in dict.fromkeys(keys):
                rows = [i for i, k in enumerate(keys) if k == key]
                base = self._group(key, points[rows[0]])
                if isinstance(base, ScenarioError):
                    for i in rows:
                        results[i] = (math.nan, "invalid", math.nan, math.nan, str(base))
                    continue
                try:
                    for i, r in zip(rows, self._run_group(base, points[rows]), strict=True):
                        results[i] = r
                except _Partial as partial:
                    for i, r in zip(rows, partial.rows, strict=False):
                        results[i] = r
                    raise KeyboardInterrupt from None
        finally:
            self._record(points, results)
        return np.array([r[0] for r in results], dtype=float)

    def _record(self, points: np.ndarray, results: list) -> None:
        best = self.best_so_far()
        labels = [p.path for p in self.plan.params]
        for u, r in zip(points, results, strict=True):
            if r is None or r[1] == "interrupted":
                continue
            self.count += 1
            rob = r[0]
            if math.isfinite(rob) and not rob >= best:
                best = rob
            if self.first_falsified is None and math.isfinite(rob) and rob < 0:
                self.first_falsified = self.count
            row = {
                "optimiser": self.optimiser,
                "simulation": self.count,
                "generation": self.generation,
                "robustness": rob,
                "best_so_far": best,
                "status": r[1],
                "stop_time": r[2],
                "min_funnel_margin": r[3],
                "message": r[4],
            }
            for j, label in enumerate(labels):
                row[label] = float(self.plan.params[j].value(u[j]))
            if self.plan.switching is not None:
                table = self._tables.pop(u.tobytes(), None) or self.plan.switching.table(
                    u[len(labels) :], self.plan.t_final
                )
                row["switching"] = json.dumps({"times": table["times"], "modes": table["modes"]})
            self.rows.append(row)
            self.points.append(np.array(u))
        self._tables.clear()
        self.generation += 1

    def best_so_far(self) -> float:
        """Return the current optimiser's lowest robustness so far (inf if none)."""
        values = [r["robustness"] for r in self.rows if r["optimiser"] == self.optimiser]
        finite = [v for v in values if math.isfinite(v)]
        return min(finite) if finite else math.inf

    def worst(self) -> int | None:
        """Return the index (in :attr:`rows`) of the lowest robustness of all, None if none."""
        finite = [
            (r["robustness"], i) for i, r in enumerate(self.rows) if math.isfinite(r["robustness"])
        ]
        return min(finite)[1] if finite else None


class _Partial(Exception):
    """A Ctrl-C inside a group: the rows finished before it."""

    def __init__(self, rows: list):
        super().__init__("interrupted")
        self.rows = rows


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
        One dict per simulation (``robustness.csv``).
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
        return _plain(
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


def _plain(value):
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, float | np.floating):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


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
    """One ``mtnftc.falsify`` record per generation (a live line on a terminal)."""

    def __init__(self, live: bool | None):
        self.live = sys.stderr.isatty() if live is None else live

    def __call__(self, ev: Evaluator) -> None:
        best = ev.best_so_far()
        line = (
            f"{ev.optimiser}: {ev.count}/{ev.plan.budget} simulations, best robustness "
            f"{best:.6g}" + (f", falsified at {ev.first_falsified}" if ev.first_falsified else "")
        )
        if self.live:
            sys.stderr.write("\r\x1b[2K" + line)
            sys.stderr.flush()
        logger.info("falsify: %s", line)

    def close(self) -> None:
        if self.live:
            sys.stderr.write("\n")
            sys.stderr.flush()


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
        values["switching"] = json.loads(row["switching"])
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

    from ..._sweep_spec import _int
    from .output import check_folder, write_outputs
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
        check_folder(out)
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
