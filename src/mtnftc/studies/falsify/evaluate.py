"""Running a generation of candidates: one batch call, one robustness per candidate.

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
"""

from __future__ import annotations

import math
import time

import numpy as np

from mtnftc.errors import ScenarioError
from mtnftc.scenario.core import Scenario
from mtnftc.scenario.files import scenario_from_dict
from mtnftc.simulation.batch import _Variants, simulate_many
from mtnftc.simulation.simulate import simulate
from mtnftc.studies.sweep.spec import apply_values
from mtnftc.system.switching import ScheduledSwitching

from .robustness import FUNNEL, StlMonitor, funnel_robustness
from .spec import FalsifyPlan

__all__ = ["Evaluator"]


class Evaluator:
    """Run generations of candidates, one batch call each; keep every row and the best.

    ``rows`` holds one dict per simulation, of every optimiser, in the order run.
    ``sim_seconds`` is the time spent inside the batch (or simulation) calls.
    """

    def __init__(self, plan: FalsifyPlan, threads: int | None = None):
        self.plan = plan
        self.threads = threads
        self.monitor = (
            None if plan.specification == FUNNEL else StlMonitor(plan.specification, self._base())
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
        self._best = math.inf  # the current optimiser's lowest robustness so far
        self._labels = [q.path for q in plan.params]
        self._numbers = [j for j, q in enumerate(plan.params) if q.kind == "number"]
        self._expression = [j for j, q in enumerate(plan.params) if q.in_expression]

    def start(self, name: str) -> None:
        """Start counting for optimiser ``name``."""
        self.optimiser, self.count, self.generation, self.first_falsified = name, 0, 0, None
        self._best = math.inf

    def remaining(self) -> int:
        """Return how many simulations the current optimiser may still run (0: stop)."""
        if self.plan.stop_when_falsified and self.first_falsified is not None:
            return 0
        return max(self.plan.budget - self.count, 0)

    def _base(self) -> Scenario:
        """Return the scenario of the spec (built when the spec was checked)."""
        plan = self.plan
        return (
            plan.built
            if plan.built is not None
            else scenario_from_dict(plan.scenario, plan.source)
        )

    def _group(self, key: tuple, u: np.ndarray) -> Scenario | ScenarioError:
        if key not in self._groups:
            if len(self._groups) > 64:
                self._groups.clear()
            try:
                items = self.plan.expression_items(u)
                self._groups[key] = (
                    scenario_from_dict(
                        apply_values(self.plan.scenario, items, self.plan.source), self.plan.source
                    )
                    if items
                    else self._base()
                )
            except ScenarioError as exc:
                self._groups[key] = exc
        return self._groups[key]

    def _params(self, points: np.ndarray, columns: list) -> dict:
        plan = self.plan
        params = {self._labels[j]: columns[j] for j in self._numbers}
        if plan.switching is not None:
            tables = [plan.switching.table(u[len(plan.params) :], plan.t_final) for u in points]
            self._tables.update({u.tobytes(): t for u, t in zip(points, tables, strict=True)})
            params["switching"] = [
                ScheduledSwitching(tuple(t["times"]), tuple(t["modes"])) for t in tables
            ]
        return params

    def _run_group(self, base: Scenario, points: np.ndarray, columns: list) -> list[tuple]:
        """Return ``(robustness, status, stop time, min margin, message)`` of each point.

        ``columns`` holds each parameter's values at the points.

        The time spent here counts as the simulations' (:attr:`sim_seconds`): the variants'
        building and validation (the schedules' too), and the batch call.
        """
        start = time.perf_counter()
        try:
            params = self._params(points, columns)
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
        variants = _Variants(base, params, {}).build(0, count) if params else [base] * count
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
        columns = [p.value(points[:, j]) for j, p in enumerate(self.plan.params)]
        if self._expression:
            keys = [tuple(u[self._expression].tolist()) for u in points]
            groups = {key: [i for i, k in enumerate(keys) if k == key] for key in keys}
        else:  # one structure: one group of every point
            groups = {(): list(range(len(points)))}
        results: list = [None] * len(points)
        try:
            for key, rows in groups.items():
                base = self._group(key, points[rows[0]])
                if isinstance(base, ScenarioError):
                    for i in rows:
                        results[i] = (math.nan, "invalid", math.nan, math.nan, str(base))
                    continue
                part = [c[rows] for c in columns] if len(groups) > 1 else columns
                try:
                    for i, r in zip(rows, self._run_group(base, points[rows], part), strict=True):
                        results[i] = r
                except _Partial as partial:
                    for i, r in zip(rows, partial.rows, strict=False):
                        results[i] = r
                    raise KeyboardInterrupt from None
        finally:
            self._record(points, results, columns)
        return np.array([r[0] for r in results], dtype=float)

    def _record(self, points: np.ndarray, results: list, values: list) -> None:
        best = self._best
        labels = self._labels
        columns = [v.tolist() for v in values]
        for i, (u, r) in enumerate(zip(points, results, strict=True)):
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
            for label, column in zip(labels, columns, strict=True):
                row[label] = column[i]
            if self.plan.switching is not None:
                table = self._tables.pop(u.tobytes(), None) or self.plan.switching.table(
                    u[len(labels) :], self.plan.t_final
                )
                row["switching"] = {"times": table["times"], "modes": table["modes"]}
            self.rows.append(row)
            self.points.append(np.array(u))
        self._tables.clear()
        self._best = best
        self.generation += 1

    def best_so_far(self) -> float:
        """Return the current optimiser's lowest robustness so far (inf if none)."""
        return self._best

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
