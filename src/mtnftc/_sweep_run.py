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

import numpy as np

from ._sweep_spec import SweepPlan, apply_values, sample_groups
from ._sweep_variants import variants
from .batch import simulate_many
from .errors import ScenarioError
from .scenario import Scenario
from .scenario_file import scenario_from_dict
from .switching import RandomSwitching

__all__ = ["Interrupted", "columns", "run_chunk"]

_GROUPS: OrderedDict = OrderedDict()  # (digest, group key) -> Scenario | ScenarioError
_LOCK = threading.Lock()  # one batch call at a time per process (it uses every thread)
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
    p, faults, external = _shape(plan)
    cols = [("variant", "int64"), ("point", "int64"), ("repeat", "int64"), ("seed", "int64")]
    cols += [(a.path, _axis_type(a)) for a in plan.axes]
    cols += [("status", "string"), ("message", "string"), ("engine", "string")]
    cols += [(name, "float64") for name in _FLOATS] + [("funnel_kept", "bool")]
    for name in ("max_abs_input", "max_abs_actuator_output"):
        cols += [(f"{name}_{j}", "float64") for j in range(1, p + 1)]
    cols += [(name, "float64") for name in _AFTER]
    cols += [(f"max_abs_tracking_error_after_fault_{i}", "float64") for i in range(1, faults + 1)]
    if external:
        cols.append(("max_abs_tracking_error_after_external_fault", "float64"))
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


def _batch(base: Scenario, params: dict, count: int, threads: int | None):
    """Run one group's variants; return (metrics dict, seconds per variant)."""
    start = time.perf_counter()
    with _LOCK:
        try:
            result = _many(base, params, count, threads)
        except ScenarioError:  # values that change the structure or method: one at a time
            parts = [
                _single(base, {k: v[i : i + 1] for k, v in params.items()}, threads)
                for i in range(count)
            ]
            result = _concatenate(parts)
    return result, (time.perf_counter() - start) / count


def _many(base: Scenario, params: dict, count: int, threads: int | None) -> dict:
    if params:
        batch = simulate_many(base, params, threads=threads)
    else:  # nothing numeric varies (repetitions of one scenario)
        batch = simulate_many([base] * count, threads=threads)
    metrics = dict(batch.metrics)
    metrics["engine"] = np.full(len(batch), batch.engine, dtype=object)
    return metrics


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


def _single(base: Scenario, params: dict, threads: int | None) -> dict:
    try:
        return _many(base, params, 1, threads)
    except ScenarioError as exc:
        return {"status": np.array(["invalid"], object), "message": np.array([str(exc)], object)}


def _fault_times(base: Scenario, params: dict, i: int) -> tuple[list[float], float | None]:
    times = [
        float(params.get(f"actuators.faults[{k}].time", [f.time] * (i + 1))[i])
        for k, f in enumerate(base.actuators.faults)
    ]
    ext = base.plant.external_fault
    ext_time = (
        None
        if ext is None
        else float(params.get("plant.external_fault.time", [ext.time] * (i + 1))[i])
    )
    return times, ext_time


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
    windows = m.get("max_abs_tracking_error_after_fault")
    for i, row in enumerate(rows.tolist()):
        peaks = windows[i] if windows is not None else {}
        times, ext_time = _fault_times(base, params, i)
        for k, tf in enumerate(times, start=1):
            out[f"max_abs_tracking_error_after_fault_{k}"][row] = peaks.get(f"{tf:g}", math.nan)
        if ext_time is not None:
            out["max_abs_tracking_error_after_external_fault"][row] = peaks.get(
                f"{ext_time:g}", math.nan
            )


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


def run_chunk(plan: SweepPlan, index: int, threads: int | None = None) -> dict:
    """Run chunk ``index`` of ``plan``; return its columns (name -> array), in :func:`columns`.

    Raises
    ------
    Interrupted
        If Ctrl-C stopped the batch engine: the chunk has no rows to keep.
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
    for key, members in groups.items():
        rows = np.asarray(members)
        items = [(p, val) for p, val in json.loads(key)]
        base = _group_scenario(plan, items)
        if isinstance(base, ScenarioError):
            out["status"][rows], out["message"][rows] = "invalid", str(base)
            continue
        params = _params(plan, v, rows, base)
        metrics, sec = _batch(base, params, rows.size, threads)
        if np.any(metrics["status"] == "interrupted"):
            raise Interrupted(f"chunk {index}")
        _fill(out, rows, metrics, base, params, sec)
    return out
