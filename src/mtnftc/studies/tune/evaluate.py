"""Evaluating a tune's candidates: one :func:`mtnftc.simulate_many` call per generation.

SciPy's :func:`~scipy.optimize.differential_evolution` with ``vectorized=True`` and a
:class:`~scipy.optimize.NonlinearConstraint` first asks for the constraints of a whole
population (an ``(N, S)`` array: N axes, S candidates), then for the objective of the
feasible ones. :class:`Evaluator` runs the candidates it has not seen in one batch call
when the constraints are asked for, keeps each candidate's numbers by its coordinates,
and answers the objective from them: one batch call per generation. It also answers
SciPy's one-candidate calls (the constraint's shape at the start, the result's check
at the end) from the same store, or with a one-variant batch call.

The constraints the optimiser sees are *slacks*, ``>= 0`` where a constraint holds:
first the run's own (0 if it completed and its objective is a finite number, else -1),
then one per spec constraint (:meth:`~mtnftc.studies.tune.spec.Constraint.slack`). A
candidate's *violation* is the sum of its slacks' shortfalls below 0 (0 when feasible):
the convergence figure and the progress line show the least one while none is feasible.
"""

from __future__ import annotations

import math

import numpy as np

from mtnftc.scenario.core import Scenario
from mtnftc.simulation.batch import BatchResult, simulate_many
from mtnftc.simulation.metrics import AFTER_EXTERNAL_FAULT, AFTER_FAULT, after_fault_columns
from mtnftc.studies.tune.spec import BOOLEAN_METRICS, PER_ACTUATOR, TunePlan

__all__ = ["Evaluator", "Interrupted", "metric_values"]


class Interrupted(KeyboardInterrupt):
    """Ctrl-C while the batch engine ran a generation."""


def metric_values(batch: BatchResult, name: str, base: Scenario, params: dict) -> np.ndarray:
    """Return metric ``name`` (a :func:`~mtnftc.studies.tune.spec.metric_names` name) per variant.

    The bare name of a per-actuator metric is its largest entry; ``..._after_fault_k``
    is the peak ``|gamma|`` in the window after fault ``k``'s time (NaN where the batch
    has none, as in a sweep's table).
    """
    if name == "funnel_kept":
        return batch["funnel_kept"].astype(float)
    if name in PER_ACTUATOR:
        return np.max(batch[name].astype(float), axis=1)
    for stem in PER_ACTUATOR:
        if name.startswith(stem + "_"):
            return batch[stem][:, int(name[len(stem) + 1 :]) - 1].astype(float)
    if name.startswith(AFTER_FAULT + "_") or name == AFTER_EXTERNAL_FAULT:
        m = batch.metrics  # flattened as a sweep's table is
        flat = after_fault_columns(m[AFTER_FAULT], m["fault_time"], m.get("external_fault_time"))
        return flat[name]
    return batch[name].astype(float)


class Evaluator:
    """The objective and constraints of a tune, over the batch engine (see the module).

    Attributes
    ----------
    rows
        The history: one dict per candidate of each generation (generation 0 is the
        first population), with its values, objective, feasibility, status and the
        metrics the objective and constraints use.
    calls, variants
        Batch calls made and variants they ran.
    """

    def __init__(self, plan: TunePlan, base: Scenario, threads: int | None = None, report=None):
        self.plan, self.base, self.threads, self.report = plan, base, threads, report
        names = [plan.objective] + [c.metric for c in plan.constraints]
        self.metrics = list(dict.fromkeys(names))
        self.sign = 1.0 if plan.direction == "minimize" else -1.0
        self.store: dict[bytes, dict] = {}
        self.rows: list[dict] = []
        self._anchors = {}
        if plan.include_base:
            for j, (a, v) in enumerate(zip(plan.axes, plan.base_values(), strict=True)):
                self._anchors[j] = (math.log(v) if a.log else float(v), v)
        self.generation = 0
        self._pending: list[np.ndarray] = []  # this generation's population calls
        self.calls = self.variants = 0

    @property
    def n_constraints(self) -> int:
        """Slacks per candidate: the run's own, then one per spec constraint."""
        return 1 + len(self.plan.constraints)

    def values(self, coords: np.ndarray) -> dict:
        """Return path -> scenario values for candidates ``coords`` (shape ``(S, N)``).

        With ``include_base``, a coordinate within 1e-12 of the search span of the base
        value's is the base value itself: SciPy's scaling to [0, 1] and back, and a log
        axis's ``exp(log(v))``, may change its last bits.
        """
        out = {}
        for j, a in enumerate(self.plan.axes):
            values = a.value(coords[:, j])
            if j in self._anchors:
                at, value = self._anchors[j]
                low, high = a.search_bounds()
                values = np.where(np.abs(coords[:, j] - at) <= 1e-12 * (high - low), value, values)
            out[a.path] = values
        return out

    def _run(self, coords: np.ndarray) -> None:
        """Run the candidates not in the store (one batch call) and store them."""
        pending = [k for k in dict.fromkeys(c.tobytes() for c in coords) if k not in self.store]
        if not pending:
            return
        todo = np.array([np.frombuffer(k, dtype=float) for k in pending])
        params = self.values(todo)
        batch = simulate_many(self.base, params, threads=self.threads)
        self.calls += 1
        self.variants += len(batch)
        status = batch["status"]
        if np.any(status == "interrupted"):
            raise Interrupted("while the batch engine ran a generation")
        used = {m: metric_values(batch, m, self.base, params) for m in self.metrics}
        objective = used[self.plan.objective]
        ran = (status == "completed") & np.isfinite(objective)
        slacks = [np.where(ran, 0.0, -1.0)]
        slacks += [c.slack(used[c.metric]) for c in self.plan.constraints]
        slack = np.stack(slacks, axis=1)
        for i, c in enumerate(todo):
            self.store[c.tobytes()] = {
                "values": {p: v[i].item() for p, v in params.items()},
                "objective": float(objective[i]),
                "feasible": bool(np.all(slack[i] >= 0)),
                "violation": float(np.sum(np.maximum(-slack[i], 0.0))),
                "status": str(status[i]),
                "slack": slack[i],
                "metrics": {
                    m: bool(v[i]) if m in BOOLEAN_METRICS else float(v[i]) for m, v in used.items()
                },
            }

    def lookup(self, coords: np.ndarray) -> dict:
        """Return the stored evaluation of one candidate (running it if it is new)."""
        coords = np.asarray(coords, dtype=float)
        self._run(coords[None, :])
        return self.store[coords.tobytes()]

    def _record(self, coords: np.ndarray) -> None:
        for j, c in enumerate(coords):
            e = self.store[c.tobytes()]
            row = {"generation": self.generation, "candidate": j, **e["values"]}
            row.update(objective=e["objective"], feasible=e["feasible"], status=e["status"])
            row["violation"] = e["violation"]
            row.update(e["metrics"])
            self.rows.append(row)
        if self.report is not None:
            self.report(self)
        self.generation += 1

    def constraints(self, x: np.ndarray) -> np.ndarray:
        """SciPy's constraint function: ``(N, S) -> (M, S)`` slacks, or ``(N,) -> (M,)``."""
        x = np.asarray(x, dtype=float)
        if x.ndim == 1:
            return self.lookup(x)["slack"]
        coords = np.ascontiguousarray(x.T)
        self._run(coords)
        self._pending.append(coords)
        return np.stack([self.store[c.tobytes()]["slack"] for c in coords], axis=1)

    def generation_done(self, *_) -> None:
        """SciPy's callback, after each generation: record its candidates in the history.

        A generation's last population call is its trial population; SciPy evaluates
        the current population again first while none of it is feasible (all its
        energies are infinite), which is not recorded. The first population is the
        first call of all.
        """
        pending, self._pending = self._pending, []
        if self.generation == 0 and pending:
            self._record(pending.pop(0))
        if pending:
            self._record(pending[-1])

    def finish(self) -> None:
        """Record the first population if no generation followed it (``maxiter = 0``, Ctrl-C)."""
        if self.generation == 0 and self._pending:
            self._record(self._pending[0])
        self._pending.clear()

    def objective(self, x: np.ndarray) -> np.ndarray:
        """SciPy's objective: ``(N, S) -> (S,)``, the metric (negated to maximise)."""
        coords = np.ascontiguousarray(np.asarray(x, dtype=float).T)
        self._run(coords)
        return np.array([self.sign * self.store[c.tobytes()]["objective"] for c in coords])

    def least_violation(self) -> float:
        """Return the least constraint violation recorded so far (NaN if none recorded).

        A candidate's violation is the sum of its slacks' shortfalls below 0: 1 for a run
        that did not complete, plus how far each constraint it breaks is from its bound
        (0 for a feasible candidate).
        """
        return min((r["violation"] for r in self.rows), default=float("nan"))

    def best_so_far(self) -> float:
        """Return the best feasible objective recorded so far (NaN if none)."""
        values = [r["objective"] for r in self.rows if r["feasible"]]
        if not values:
            return float("nan")
        return min(values) if self.sign > 0 else max(values)
