"""Running one chunk of a sweep through :func:`mtnftc.simulate_many`: one table of rows.

A chunk's variants are split into *groups* (one combination of the values of the
axes applied to the scenario dict, see :attr:`SweepPlan.group_paths`); each group's
scenario is built once per process and its variants run in one batch call, with the
numeric axes as parameter arrays. The same function runs in this process or on a
Dask worker: everything it needs is in the plan.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from mtnftc.errors import ScenarioError
from mtnftc.scenario.core import Scenario
from mtnftc.scenario.files import scenario_from_dict
from mtnftc.simulation.batch import PreparedBatch, prepare_many, run_prepared
from mtnftc.simulation.metrics import AFTER_EXTERNAL_FAULT, AFTER_FAULT, after_fault_columns
from mtnftc.studies.sweep.series import chunk_series
from mtnftc.studies.sweep.spec import SweepPlan, apply_values, sample_groups
from mtnftc.studies.sweep.variants import variants
from mtnftc.system.switching import RandomSwitching

__all__ = [
    "Interrupted",
    "PreparedChunk",
    "actuators",
    "columns",
    "finish_chunk",
    "prepare_chunk",
    "run_chunk",
    "series_chunk",
]

_GROUPS: OrderedDict = OrderedDict()  # (digest, group key) -> Scenario | ScenarioError
_LOCK = threading.Lock()  # guards the caches
_RUN_LOCK = threading.Lock()  # one batch run at a time per process (it uses every thread)
_COLUMNS: OrderedDict = OrderedDict()  # plan digest -> its columns
_FLOATS = (
    "t_end",
    "t_final",
    "event_time",
    "min_funnel_margin",
    "settle_time",
    "rms_tracking_error",
    "max_abs_tracking_error",
)
_AFTER = ("control_energy", "max_abs_state", "max_betahat")
_COUNTS = ("n_steps", "n_rejected", "n_rhs")
_STATUS = ("status", "message")


class Interrupted(KeyboardInterrupt):
    """Ctrl-C during a chunk: the chunk is not kept."""


def _shape(plan: SweepPlan) -> tuple[int, int, bool]:
    """Return the most actuators and faults of any group, and whether one has an external fault."""
    p = faults = 0
    external = False
    for _, data in sample_groups(plan.scenario, plan.axes, plan.group_paths):
        p = max(p, len(data.get("actuators", {}).get("rho", [])))
        faults = max(faults, len(data.get("actuators", {}).get("faults", [])))
        external = external or "external_fault" in data.get("plant", {})
    return p, faults, external


def _axis_type(axis) -> str:
    if axis.numeric:
        return "int64" if axis.integral else "float64"
    values = axis.finite_values() or []
    if values and all(isinstance(v, str) for v in values):
        return "string"
    if values and all(isinstance(v, bool) for v in values):
        return "bool"
    return "json"  # tables, lists or mixed: their JSON text


def columns(plan: SweepPlan) -> list[tuple[str, str]]:
    """Return the result table's columns and their types (``float64``, ``string``...)."""
    with _LOCK:
        if plan.digest in _COLUMNS:
            return list(_COLUMNS[plan.digest])
    cols = _columns(plan)
    with _LOCK:
        _COLUMNS[plan.digest] = cols
        while len(_COLUMNS) > 8:
            _COLUMNS.popitem(last=False)
    return list(cols)


def _columns(plan: SweepPlan) -> list[tuple[str, str]]:
    p, faults, external = _shape(plan)
    cols = [("variant", "int64"), ("point", "int64"), ("repeat", "int64"), ("seed", "int64")]
    cols += [(a.path, _axis_type(a)) for a in plan.axes]
    cols += [("status", "string"), ("message", "string"), ("engine", "string")]
    cols += [(name, "float64") for name in _FLOATS] + [("funnel_kept", "bool")]
    for name in ("max_abs_input", "max_abs_actuator_output"):
        cols += [(f"{name}_{j}", "float64") for j in range(1, p + 1)]
    cols += [(name, "float64") for name in _AFTER]
    cols += [(f"{AFTER_FAULT}_{i}", "float64") for i in range(1, faults + 1)]
    if external:
        cols.append((AFTER_EXTERNAL_FAULT, "float64"))
    cols += [(name, "int64") for name in _COUNTS] + [("compute_time", "float64")]
    return cols


def _group_scenario(plan: SweepPlan, items: list) -> Scenario | ScenarioError:
    key = (plan.digest, json.dumps(items, sort_keys=True, default=repr))
    with _LOCK:
        if key in _GROUPS:
            return _GROUPS[key]
    try:
        data = apply_values(plan.scenario, items, "") if items else plan.scenario
        out: Scenario | ScenarioError = scenario_from_dict(data, "")
    except ScenarioError as exc:
        out = exc
    with _LOCK:
        _GROUPS[key] = out
        while len(_GROUPS) > 64:
            _GROUPS.popitem(last=False)
    return out


def _prepare(base: Scenario, params: dict, count: int) -> PreparedBatch:
    if params:
        return prepare_many(base, params)
    return prepare_many([base] * count)  # nothing numeric varies (repetitions of one scenario)


def _prepare_group(base: Scenario, params: dict, count: int) -> list:
    """Build and pack one group's variants: one batch, or (structure changes) one each."""
    try:
        return [_prepare(base, params, count)]
    except ScenarioError:  # values that change the structure or method: one at a time
        jobs: list = []
        for i in range(count):
            try:
                jobs.append(_prepare(base, {k: v[i : i + 1] for k, v in params.items()}, 1))
            except ScenarioError as exc:
                jobs.append(exc)
        return jobs


def _run_group(jobs: list, threads: int | None) -> dict:
    """Run a group's prepared batches (one at a time per process); return its metrics."""
    parts = []
    for job in jobs:
        if isinstance(job, ScenarioError):
            parts.append(
                {"status": np.array(["invalid"], object), "message": np.array([str(job)], object)}
            )
            continue
        with _RUN_LOCK:
            batch = run_prepared(job, threads)
        metrics = dict(batch.metrics)
        metrics["engine"] = np.full(len(batch), batch.engine, dtype=object)
        parts.append(metrics)
    return parts[0] if len(parts) == 1 else _concatenate(parts)


def _concatenate(parts: list[dict]) -> dict:
    """Join one-variant metrics, filling the metrics of invalid variants (status only)."""
    full = next((p for p in parts if len(p) > len(_STATUS)), parts[0])
    out = {}
    for key, template in full.items():
        pieces = []
        for part in parts:
            if key in part:
                pieces.append(part[key])
                continue
            fill = {"f": np.nan, "b": False, "i": 0}.get(template.dtype.kind, None)
            pieces.append(np.full((1, *template.shape[1:]), fill, dtype=template.dtype))
        out[key] = np.concatenate(pieces)
    return out


def _fill(out: dict, rows: np.ndarray, m: dict, base: Scenario, params: dict, sec: float):
    """Write one group's metrics (``m``) into the chunk's columns at ``rows``."""
    for name in ("status", "message"):
        out[name][rows] = m[name]
    for name in ("engine", *_FLOATS, *_AFTER, "funnel_kept", *_COUNTS):
        if name in m:
            out[name][rows] = m[name]
    out["compute_time"][rows] = sec
    for name in ("max_abs_input", "max_abs_actuator_output"):
        if name in m:
            for j in range(m[name].shape[1]):
                out[f"{name}_{j + 1}"][rows] = m[name][:, j]
    t_final = params.get("simulation.t_final", [base.simulation.t_final] * rows.size)
    out["t_final"][rows] = t_final
    if AFTER_FAULT in m:  # (not when every variant of the group is invalid)
        flat = after_fault_columns(m[AFTER_FAULT], m["fault_time"], m.get("external_fault_time"))
        for name, values in flat.items():
            out[name][rows] = values


def _empty(cols: list[tuple[str, str]], n: int) -> dict:
    fills = {"float64": math.nan, "int64": 0, "bool": False}
    return {
        name: np.full(n, fills[kind], dtype={"float64": float, "int64": np.int64}.get(kind, bool))
        if kind in fills
        else np.full(n, "", dtype=object)
        for name, kind in cols
    }


def _params(plan: SweepPlan, v: dict, rows: np.ndarray, base: Scenario) -> dict:
    numeric = [a for a in plan.axes if a.path not in plan.group_paths]
    params = {
        a.path: np.asarray(
            [v["values"][a.path][r] for r in rows.tolist()],
            dtype=np.int64 if a.integral else float,
        )
        for a in numeric
    }
    if plan.seed_switching and isinstance(base.switching, RandomSwitching):
        params["switching.seed"] = v["seed"][rows]
    return params


@dataclass
class PreparedChunk:
    """A chunk's columns with its identifiers and swept values filled, its groups packed.

    ``groups`` holds ``(rows, base, params, jobs, seconds)`` per group that can run, where
    ``jobs`` are :class:`~mtnftc.simulation.batch.PreparedBatch` objects (or the ScenarioError of a
    variant) and ``seconds`` the time taken to build them.
    """

    index: int
    out: dict
    groups: list = field(default_factory=list)


def prepare_chunk(plan: SweepPlan, index: int) -> PreparedChunk:
    """Build and pack the variants of chunk ``index`` without running them.

    Python and NumPy only, so one thread may prepare the next chunk while the compiled
    driver (which releases the GIL) runs this one: :func:`finish_chunk` runs it.
    """
    lo, hi = plan.bounds(index)
    cols = columns(plan)
    v = variants(plan, lo, hi)
    out = _empty(cols, hi - lo)
    for name in ("variant", "point", "repeat", "seed"):
        out[name][:] = v[name]
    for axis, kind in zip(plan.axes, [k for n, k in cols[4 : 4 + len(plan.axes)]], strict=True):
        values = v["values"][axis.path]
        out[axis.path] = np.asarray(
            [json.dumps(x) for x in values] if kind == "json" else values,
            dtype={"int64": np.int64, "float64": float, "bool": bool}.get(kind, object),
        )
    groups: dict[str, list[int]] = {}
    for i in range(hi - lo):
        items = [(p, v["values"][p][i]) for p in plan.group_paths]
        groups.setdefault(json.dumps(items, sort_keys=True, default=repr), []).append(i)
    chunk = PreparedChunk(index, out)
    for key, members in groups.items():
        rows = np.asarray(members)
        items = [(p, val) for p, val in json.loads(key)]
        base = _group_scenario(plan, items)
        if isinstance(base, ScenarioError):
            out["status"][rows], out["message"][rows] = "invalid", str(base)
            continue
        start = time.perf_counter()
        params = _params(plan, v, rows, base)
        jobs = _prepare_group(base, params, rows.size)
        chunk.groups.append((rows, base, params, jobs, time.perf_counter() - start))
    return chunk


def finish_chunk(chunk: PreparedChunk, threads: int | None = None) -> dict:
    """Run a :func:`prepare_chunk` chunk; return its columns (name -> array), in :func:`columns`.

    Raises
    ------
    Interrupted
        If Ctrl-C stopped the batch engine: the chunk has no rows to keep.
    """
    out = chunk.out
    for rows, base, params, jobs, seconds in chunk.groups:
        start = time.perf_counter()
        metrics = _run_group(jobs, threads)
        if np.any(metrics["status"] == "interrupted"):
            raise Interrupted(f"chunk {chunk.index}")
        seconds += time.perf_counter() - start
        _fill(out, rows, metrics, base, params, seconds / rows.size)
    return out


def run_chunk(plan: SweepPlan, index: int, threads: int | None = None) -> dict:
    """Run chunk ``index`` of ``plan``; return its columns (name -> array), in :func:`columns`.

    The same as :func:`finish_chunk` of :func:`prepare_chunk`.

    Raises
    ------
    Interrupted
        If Ctrl-C stopped the batch engine: the chunk has no rows to keep.
    """
    return finish_chunk(prepare_chunk(plan, index), threads)


def actuators(plan: SweepPlan) -> int:
    """Return the most actuators of any variant of ``plan`` (its per-actuator columns)."""
    return sum(1 for name, _ in columns(plan) if name.startswith("max_abs_input_"))


def series_chunk(plan: SweepPlan, chunk: PreparedChunk, points: int) -> dict:
    """Return the time series rows of a prepared chunk's variants (``--save-series``)."""
    scenarios: list = [None] * chunk.out["variant"].size
    for rows, _, _, jobs, _ in chunk.groups:
        built = (
            jobs[0].variants
            if len(jobs) == 1 and isinstance(jobs[0], PreparedBatch)
            else [job.variants[0] if isinstance(job, PreparedBatch) else job for job in jobs]
        )
        for row, scenario in zip(rows.tolist(), built, strict=True):
            scenarios[row] = scenario
    return chunk_series(scenarios, chunk.out["variant"], points, actuators(plan))
