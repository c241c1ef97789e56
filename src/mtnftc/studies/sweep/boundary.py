"""Boundary search: where along one axis the funnel is first lost, for each value of the others.

A variant *holds* when its run completes with the error inside the funnel throughout; a
run that leaves the funnel, diverges or fails before the end does not. A variant whose
value makes no valid scenario (status ``invalid``) neither holds nor loses: a bracket
that meets one is reported as ``invalid``, never as a funnel boundary (that would be
the value's validity limit).

The searched axis gives the bracket (a ``range`` or ``values``: from its first to its
last value; ``uniform``/``loguniform``: its ends). The other axes must be numeric grids
(``values``, ``range``), run in the product of their values. For each combination the
two ends are run; where one keeps the funnel and the other loses it, the bracket is
halved ``steps`` times, every combination's midpoint run in one batch call per step.
The result brackets the first value (from the kept end) where the funnel is lost, and
assumes one crossing inside the bracket (checked only at its ends).
"""

from __future__ import annotations

import csv
import itertools
import math
from pathlib import Path

import numpy as np

from mtnftc.errors import ScenarioError, one_line
from mtnftc.scenario.files import scenario_from_dict
from mtnftc.simulation.batch import simulate_many

__all__ = ["COLUMNS", "STATUSES", "check_boundary_file", "find_boundary"]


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


KEPT, LOST, INVALID = 1, 0, -1
STATUSES = ("found", "none", "invalid")
COLUMNS = ("kept_at_start", "kept_at_stop", "lower", "upper", "boundary", "found")
"""The columns every boundary table has (after the other axes' paths); then ``status``
and ``message``. A ``boundary.csv`` whose header holds these is one a search wrote."""


def _outcome(base, params: dict) -> tuple[np.ndarray, np.ndarray]:
    """Return each variant's outcome (:data:`KEPT`, :data:`LOST`, :data:`INVALID`) and message.

    A variant is kept when its run completes with its error in the funnel. A run that
    diverges or fails before the end is lost: its ``funnel_kept`` says only that the
    error stayed in the funnel while the run lasted. An invalid variant (the value makes
    no valid scenario) is neither: the funnel was never tried there.
    """
    batch = simulate_many(base, params)
    if batch.interrupted:  # a Ctrl-C: a variant not run is no answer, and ends the search
        raise KeyboardInterrupt
    metrics = batch.metrics
    status = np.asarray(metrics["status"])
    kept = (status == "completed") & np.asarray(metrics["funnel_kept"], bool)
    out = np.where(kept, KEPT, LOST)
    out[status == "invalid"] = INVALID
    return out, np.asarray(metrics["message"], dtype=object)


def find_boundary(plan, path: str, steps: int = 12):
    """Return a DataFrame: per combination of the other axes, the bracket of the boundary.

    Columns: the other axes' paths, ``kept_at_start``, ``kept_at_stop``, ``lower``,
    ``upper`` (the boundary lies in ``[lower, upper]``), ``boundary`` (the midpoint),
    ``found``, ``status`` and ``message``. ``status`` is ``found`` (one end kept, the
    other lost: bisected), ``none`` (both ends agree: NaN bounds) or ``invalid`` (an
    end, or a value met while bisecting, makes no valid scenario: that is where the
    value becomes invalid, not a funnel boundary; ``lower``/``upper`` then bracket the
    crossing as far as it was followed, ``boundary`` is NaN and ``message`` says why).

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
    ends, why = _outcome(base, {**both, path: np.r_[np.full(n, start), np.full(n, stop)]})
    k0, k1 = ends[:n], ends[n:]
    message = np.where(k0 == INVALID, why[:n], np.where(k1 == INVALID, why[n:], ""))
    invalid = (k0 == INVALID) | (k1 == INVALID)
    lo, hi = np.full(n, start), np.full(n, stop)
    active = (k0 != k1) & ~invalid
    for _ in range(steps):
        idx = np.flatnonzero(active)
        if not idx.size:
            break
        mid = (lo[idx] + hi[idx]) / 2
        kept, why = _outcome(base, {**{k: v[idx] for k, v in fixed.items()}, path: mid})
        bad = kept == INVALID
        invalid[idx[bad]], active[idx[bad]] = True, False
        message[idx[bad]] = why[bad]
        same_as_start = (kept == k0[idx]) & ~bad
        lo[idx[same_as_start]] = mid[same_as_start]
        hi[idx[~same_as_start & ~bad]] = mid[~same_as_start & ~bad]
    found = (k0 != k1) & ~invalid
    bisected = found | (invalid & (k0 != k1) & (k0 != INVALID) & (k1 != INVALID))
    out = {a.path: fixed[a.path] for a in others}
    out |= {"kept_at_start": k0 == KEPT, "kept_at_stop": k1 == KEPT}
    out["lower"] = np.where(bisected, lo, math.nan)
    out["upper"] = np.where(bisected, hi, math.nan)
    out["boundary"] = np.where(found, (lo + hi) / 2, math.nan)
    out["found"] = found
    out["status"] = np.where(found, "found", np.where(invalid, "invalid", "none"))
    out["message"] = message
    return pd.DataFrame(out)


def check_boundary_file(folder: Path) -> None:
    """Refuse a folder a boundary table cannot be written into, before the search runs.

    ``folder`` may be new, or a folder (a sweep's, or one a search wrote before) whose
    ``boundary.csv`` is missing or one a search wrote (its header holds
    :data:`COLUMNS`): another file of that name is not replaced.

    Raises
    ------
    OutputFolderError
        One line naming the file or folder and the reason.
    """
    from mtnftc.output import OutputFolderError, check_output_file

    if folder.exists() and not folder.is_dir():
        raise OutputFolderError(f"{one_line(folder)}: exists and is not a folder")
    target = folder / "boundary.csv"
    check_output_file(target)  # a folder, FIFO or device there is never replaced
    if not target.exists() and not target.is_symlink():
        return
    header = ""
    if target.is_file():
        try:
            with target.open(encoding="utf-8", errors="replace") as fh:
                header = fh.readline(100_000)
        except OSError:
            header = ""
    names = next(csv.reader([header]), []) if header else []
    if not set(COLUMNS) <= set(names):
        raise OutputFolderError(
            f"{one_line(target)}: exists and was not written by a boundary search "
            "(it is not replaced): move it, or give another --out"
        )
