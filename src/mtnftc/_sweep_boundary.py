"""Boundary search: where along one axis the funnel is first lost, for each value of the others.

A variant *holds* when its run completes with the error inside the funnel throughout; a
run that leaves the funnel, diverges or fails before the end does not.

The searched axis gives the bracket (a ``range`` or ``values``: from its first to its
last value; ``uniform``/``loguniform``: its ends). The other axes must be numeric grids
(``values``, ``range``), run in the product of their values. For each combination the
two ends are run; where one keeps the funnel and the other loses it, the bracket is
halved ``steps`` times, every combination's midpoint run in one batch call per step.
The result brackets the first value (from the kept end) where the funnel is lost, and
assumes one crossing inside the bracket (checked only at its ends).
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from .batch import simulate_many
from .errors import ScenarioError
from .scenario_file import scenario_from_dict

__all__ = ["find_boundary"]


def _bracket(axis) -> tuple[float, float]:
    if axis.kind == "range":
        return float(axis.args[0]), float(axis.args[1])
    if axis.kind in ("uniform", "loguniform"):
        return float(axis.args[0]), float(axis.args[1])
    if axis.kind == "values" and axis.numeric and len(axis.args) >= 2:
        return float(axis.args[0]), float(axis.args[-1])
    raise ScenarioError(
        "the boundary axis needs a bracket: a range, two or more numbers, uniform or loguniform",
        key=axis.path,
    )


def _kept(base, params: dict) -> np.ndarray:
    """Return whether each variant holds: it completes with its error in the funnel.

    A run that diverges or fails before the end counts as lost: its ``funnel_kept``
    says only that the error stayed in the funnel while the run lasted.
    """
    batch = simulate_many(base, params)
    if batch.interrupted:  # a Ctrl-C: a variant not run is no answer, and ends the search
        raise KeyboardInterrupt
    metrics = batch.metrics
    completed = np.asarray(metrics["status"]) == "completed"
    return completed & np.asarray(metrics["funnel_kept"], bool)


def find_boundary(plan, path: str, steps: int = 12):
    """Return a DataFrame: per combination of the other axes, the bracket of the boundary.

    Columns: the other axes' paths, ``kept_at_start``, ``kept_at_stop``, ``lower``,
    ``upper`` (the boundary lies in ``[lower, upper]``, NaN where both ends agree),
    ``boundary`` (the midpoint) and ``found``.

    Raises
    ------
    ScenarioError
        If ``path`` is not an axis of the plan, or an axis is not a numeric grid.
    """
    import pandas as pd

    by_path = {a.path: a for a in plan.axes}
    if path not in by_path:
        raise ScenarioError(f"not an axis of this sweep ({', '.join(by_path)})", key=path)
    start, stop = _bracket(by_path[path])
    others = [a for a in plan.axes if a.path != path]
    for a in [*others, by_path[path]]:
        if a.path in plan.group_paths or (a is not by_path[path] and a.random):
            raise ScenarioError("a boundary search needs numeric grid axes", key=a.path)
    base = scenario_from_dict(plan.scenario)
    combos = list(itertools.product(*(a.grid() for a in others)))
    n = len(combos)
    fixed = {a.path: np.asarray([c[j] for c in combos], float) for j, a in enumerate(others)}
    both = {k: np.r_[v, v] for k, v in fixed.items()}
    ends = _kept(base, {**both, path: np.r_[np.full(n, start), np.full(n, stop)]})
    k0, k1 = ends[:n], ends[n:]
    lo, hi = np.full(n, start), np.full(n, stop)
    active = k0 != k1
    for _ in range(steps if active.any() else 0):
        idx = np.flatnonzero(active)
        mid = (lo[idx] + hi[idx]) / 2
        kept = _kept(base, {**{k: v[idx] for k, v in fixed.items()}, path: mid})
        same_as_start = kept == k0[idx]
        lo[idx[same_as_start]] = mid[same_as_start]
        hi[idx[~same_as_start]] = mid[~same_as_start]
    out = {a.path: fixed[a.path] for a in others}
    out |= {"kept_at_start": k0, "kept_at_stop": k1}
    out["lower"] = np.where(active, lo, math.nan)
    out["upper"] = np.where(active, hi, math.nan)
    out["boundary"] = (out["lower"] + out["upper"]) / 2
    out["found"] = active
    return pd.DataFrame(out)
