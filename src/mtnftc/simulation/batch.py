"""Many variants of one scenario structure in one compiled, parallel call.

:func:`simulate_many` takes either a list of scenarios of one structure (the same
plant, external-fault and reference expressions) or one scenario with arrays of
parameter values, runs every variant in the compiled engine's kernel with numba's
``prange`` over the machine's cores, and returns the metrics of each variant.

The metrics are computed inside the compiled driver with the one rule set of every
path (:mod:`mtnftc.simulation.engines.kernel.metrics`), on the same points as a single run (the
output grid plus both ends of every segment, and the accepted steps for the funnel
margin), under the same names; run :func:`mtnftc.simulate` on a variant for its series.

A variant that cannot be built (its numbers fail validation) gets the status
``invalid`` and its message; one that fails numerically gets its status, like
:func:`mtnftc.simulate`. Neither stops the batch.

A Ctrl-C does: the variants run in compiled calls of :data:`CHUNK` variants each, and
those of the calls finished before the Ctrl-C keep their metrics; the others, the call
it arrived in included (Python sees it only once that call has returned), get the
status ``interrupted``, and :attr:`BatchResult.interrupted` is true. A Ctrl-C is never
lost, however few variants the batch has.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

import numpy as np

from mtnftc._base.keypath import parse_key_path
from mtnftc.errors import ScenarioError
from mtnftc.scenario.core import Scenario
from mtnftc.simulation.engines._kernels import driver
from mtnftc.simulation.engines._kernels import structure as _structure
from mtnftc.simulation.engines._layout import Counter, Info, Ipar, Status, message_for, metric_size
from mtnftc.simulation.engines._packing import method_arrays, pack, resolve_method
from mtnftc.simulation.engines.compiled import engine_label, interrupt_of, load_compiled
from mtnftc.simulation.metrics import metrics_dict
from mtnftc.simulation.simulate import option_changes

__all__ = ["BatchResult", "PreparedBatch", "prepare_many", "run_prepared", "simulate_many"]

CHUNK = 256  # variants per compiled call: Ctrl-C is honoured between chunks (see _run)


@dataclasses.dataclass
class BatchResult:
    """Per-variant metrics of a :func:`simulate_many` run.

    Attributes
    ----------
    metrics
        Name -> array with one entry per variant (``max_abs_input`` has one column
        per actuator). ``status`` and ``message`` are string arrays.
    params
        The parameter arrays the variants were made from (empty for a list).
    engine
        The engine and integrator.
    """

    metrics: dict
    params: dict
    engine: str

    def __len__(self) -> int:
        return len(self.metrics["status"])

    @property
    def interrupted(self) -> bool:
        """Whether a Ctrl-C stopped the batch: some variants have the status ``interrupted``."""
        return bool(np.any(np.asarray(self.metrics["status"]) == "interrupted"))

    def __getitem__(self, name: str) -> np.ndarray:
        return self.metrics[name]

    def to_pandas(self):
        """Return one row per variant, flat columns (``max_abs_input_1``, ...); needs pandas."""
        from mtnftc.simulation._frames import batch_to_pandas

        return batch_to_pandas(self)

    def records(self) -> list[dict]:
        """Return one plain dict per variant (parameters and metrics)."""
        out = []
        for i in range(len(self)):
            row = {k: _plain(v[i]) for k, v in self.params.items()}
            row.update({k: _plain(v[i]) for k, v in self.metrics.items()})
            out.append(row)
        return out


def _plain(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value.item() if isinstance(value, np.generic) else value


def _split_path(path: str) -> list:
    return list(parse_key_path(path, what="parameter path"))


def _set(obj, changes: list, where: str = ""):
    """Return a copy of ``obj`` (found at ``where``) with each change made.

    ``changes`` holds ``(parts, value, path)``: the field at ``parts`` (relative to
    ``obj``) becomes ``value``. The changes under one field are made together, so each
    object on the way is copied and validated once, however many of its fields change
    (a scenario's cross-checks run once per variant, not once per parameter). Errors
    name the full key path.
    """
    by_head: dict = {}
    for parts, value, path in changes:
        by_head.setdefault(parts[0], []).append((parts[1:], value, path))
    if isinstance(obj, tuple):
        items = list(obj)
        for head, subs in by_head.items():
            if not isinstance(head, int) or head >= len(obj):
                raise ScenarioError("index out of range", key=subs[0][2])
            items[head] = _changed(obj[head], subs, f"{where}[{head}]")
        return tuple(items)
    names = {f.name for f in dataclasses.fields(obj)} if dataclasses.is_dataclass(obj) else ()
    updates = {}
    for head, subs in by_head.items():
        if isinstance(head, int) or head not in names:
            raise ScenarioError("no such parameter", key=subs[0][2])
        updates[head] = _changed(getattr(obj, head), subs, f"{where}.{head}" if where else head)
    try:
        return dataclasses.replace(obj, **updates)
    except ScenarioError as exc:
        raise (exc.at(where) if where else exc) from None


def _changed(obj, subs: list, here: str):
    """Return ``obj`` (at ``here``) after the changes below it, or the value replacing it."""
    if len(subs) == 1 and not subs[0][0]:
        return subs[0][1]
    return _set(obj, subs, here)


def _nested(paths: dict) -> bool:
    """Return whether a parameter path lies inside (or is) another (``a.b`` and ``a.b.c``)."""
    split = list(paths.values())
    return any(
        i != j and q[: len(p)] == p for i, p in enumerate(split) for j, q in enumerate(split)
    )


def _lookup(obj, parts: list, path: str):
    """Return the field at ``parts``; raise ScenarioError if there is none."""
    for part in parts:
        if isinstance(part, int):
            if not isinstance(obj, tuple) or part >= len(obj):
                raise ScenarioError("index out of range", key=path)
            obj = obj[part]
        elif dataclasses.is_dataclass(obj) and part in {f.name for f in dataclasses.fields(obj)}:
            obj = getattr(obj, part)
        else:
            raise ScenarioError("no such parameter", key=path)
    return obj


def _values(values, key: str) -> list:
    """Return one variant's values as plain Python scalars (a 1-D sequence of them)."""
    items = values.tolist() if isinstance(values, np.ndarray) else values
    if isinstance(items, (str, bytes)) or not isinstance(items, Sequence):
        raise ScenarioError("parameter arrays must be 1-D and of one length", key=key)
    items = [x.item() if isinstance(x, np.generic) else x for x in items]
    if any(isinstance(x, (list, tuple, dict, np.ndarray)) for x in items):
        raise ScenarioError("parameter arrays must be 1-D and of one length", key=key)
    return items


def _checked(value, current, key: str):
    """Refuse a value that is not of the field's kind (a bool for a number, None...)."""
    if isinstance(current, bool) or not isinstance(value, bool):
        if value is None:
            raise ScenarioError("expected a value, got None", key=key)
        # An integer past 2^53 cannot be a float exactly; an integer field (a seed) takes it.
        is_int_field = isinstance(current, int) and not isinstance(current, bool)
        if isinstance(value, int) and abs(value) > 2**53 and not is_int_field:
            raise ScenarioError(f"{value} is too large to be exact as a float", key=key)
        if isinstance(current, (int, float)) and not isinstance(value, (int, float)):
            raise ScenarioError(f"expected a number, got {type(value).__name__}", key=key)
        return value
    raise ScenarioError(f"expected a number, got {value}", key=key)


def _variants_of(base: Scenario, params: Mapping | None) -> tuple[list, dict]:
    """Return the variants of one scenario with parameter arrays (see :func:`_variants`)."""
    if not params:
        return [base], {}
    arrays = {k: _values(v, k) for k, v in params.items()}
    sizes = {len(a) for a in arrays.values()}
    if len(sizes) != 1:
        raise ScenarioError("parameter arrays must be 1-D and of one length", key="params")
    paths = {k: _split_path(k) for k in arrays}
    for key, parts in paths.items():
        _lookup(base, parts, key)  # a wrong path is an error of the call, not a variant
    # Paths inside one another are applied one after the other, in the order given.
    nested = _nested(paths)
    out = []
    for i in range(sizes.pop()):
        sc = base
        try:
            changes = []
            for key, parts in paths.items():
                value = _checked(arrays[key][i], _lookup(sc, parts, key), key)
                changes.append((parts, value, key))
                if nested:
                    sc, changes = _set(sc, changes), []
            sc = _set(sc, changes) if changes else sc
        except ScenarioError as exc:
            sc = exc
        except (TypeError, ValueError, OverflowError) as exc:  # a value of no use there
            sc = ScenarioError(f"cannot take {value!r} ({exc})", key=key)
        out.append(sc)
    return out, arrays


def _variants(scenarios, params: Mapping | None) -> tuple[list, dict]:
    """Return the variants (a Scenario or the ScenarioError that stopped it) and the params."""
    if isinstance(scenarios, Scenario):
        return _variants_of(scenarios, params)
    if params:
        raise ScenarioError("give parameter arrays with one scenario, not a list", key="params")
    scs = list(scenarios)
    if not scs or not all(isinstance(s, Scenario) for s in scs):
        raise ScenarioError(
            "expected a Scenario or a non-empty list of Scenarios", key="scenarios"
        )
    first = _structure(scs[0])
    for i, sc in enumerate(scs):
        if _structure(sc) != first:
            raise ScenarioError(
                f"scenario {i} ({sc.name!r}) has another structure (plant, external fault or "
                f"reference expressions) than scenario 0 ({scs[0].name!r}): one batch compiles "
                "one structure",
                key="scenarios",
            )
    return scs, {}


def _with_options(variant, options: dict):
    if isinstance(variant, ScenarioError):
        return variant
    try:
        return variant.with_options(**options)
    except ScenarioError as exc:
        return exc


def _pad(arrays: list, fill: float = 0.0) -> np.ndarray:
    """Stack arrays of one dimensionality, padding the first axis to the longest."""
    size = max(a.shape[0] for a in arrays)
    out = np.full((len(arrays), size, *arrays[0].shape[1:]), fill, dtype=arrays[0].dtype)
    for i, a in enumerate(arrays):
        out[i, : a.shape[0]] = a
    return out


def _stack(packs: list) -> tuple:
    """Return the driver's per-variant arrays, one row per variant."""
    return (
        _pad([p.y0 for p in packs]),  # the controllers' states differ in number
        _pad([p.fpar for p in packs]),  # a grid network's centres make fpar longer
        np.stack([p.gains for p in packs]),
        _pad([p.ipar for p in packs]),  # the state-dependent switching's regions
        _pad([p.segs for p in packs]),
        np.array([p.nseg for p in packs], dtype=np.int64),
        _pad([p.act for p in packs]),
        _pad([p.mpar for p in packs]),
        _pad([p.opt for p in packs]),  # its tail: one update gain per controller state
        _pad([p.windows for p in packs], np.inf),  # padding never matches a point
    )


def _run(arrays: tuple, tab, address: int, threads: int | None, p: int) -> tuple:
    import numba

    count = arrays[0].shape[0]
    counters = np.zeros((count, len(Counter)), np.int64)
    counters[:, Counter.STATUS] = Status.NOT_RUN
    infos = np.zeros((count, len(Info)))
    n = int(arrays[3][0, Ipar.N])  # one structure: one n
    metrics = np.zeros((count, metric_size(p, arrays[-1].shape[1], n)))
    run_many = driver().module.run_many
    old = numba.get_num_threads()
    numba.set_num_threads(min(threads or old, numba.config.NUMBA_NUM_THREADS))
    current = slice(0, 0)
    try:
        for lo in range(0, count, CHUNK):
            current = slice(lo, lo + CHUNK)
            try:
                run_many(
                    *(a[current] for a in arrays),
                    *method_arrays(tab),
                    address,
                    counters[current],
                    infos[current],
                    metrics[current],
                )
            except SystemError as exc:  # a Ctrl-C seen while numba called back into Python
                if interrupt_of(exc) is None:
                    raise
                raise KeyboardInterrupt from None
    except KeyboardInterrupt:
        # Python sees a Ctrl-C only once the compiled call it arrived in has returned, so
        # that sub-batch is dropped too: its variants, like those not run, keep
        # Status.NOT_RUN ("interrupted"), and a Ctrl-C in the last (or only) sub-batch
        # still marks the batch interrupted instead of being lost.
        counters[current] = 0
        counters[current, Counter.STATUS] = Status.NOT_RUN
    finally:
        numba.set_num_threads(old)
    return counters, infos, metrics


def _metrics(variants: list, valid: list, counters, infos, acc, p: int, label: str) -> dict:
    rows: list[dict | None] = [None] * len(variants)
    for row, i in enumerate(valid):
        rows[i] = _row(variants[i], counters[row], infos[row], acc[row], label)
    m: dict = {}
    for name, fill in _COLUMNS.items():
        shape = (len(variants), p) if name in _PER_ACTUATOR else (len(variants),)
        m[name] = np.full(shape, fill, dtype=_dtype(fill))
    m["max_abs_tracking_error_after_fault"] = np.empty(len(variants), dtype=object)
    inner = [r[INNER] for r in rows if r is not None and INNER in r]
    if inner:  # the PPC's inner funnels (NaN for the variants of other controllers)
        m[INNER] = np.full((len(variants), len(inner[0])), np.nan)
    for i, sc in enumerate(variants):
        if isinstance(sc, ScenarioError):
            m["status"][i], m["message"][i] = "invalid", str(sc)
            m["max_abs_tracking_error_after_fault"][i] = {}
            continue
        for name, value in rows[i].items():
            m[name][i] = value
    return m


def _dtype(fill):
    if isinstance(fill, str):
        return object
    return bool if isinstance(fill, bool) else (np.int64 if isinstance(fill, int) else float)


_PER_ACTUATOR = ("max_abs_input", "max_abs_actuator_output")
INNER = "min_inner_funnel_margin"  # the PPC's, one per step 2..n (a column only with a PPC)
_COLUMNS = {
    "status": "invalid",
    "message": "",
    "t_end": np.nan,
    "event_time": np.nan,
    "funnel_kept": False,
    "min_funnel_margin": np.nan,
    "settle_time": np.nan,
    "rms_tracking_error": np.nan,
    "max_abs_tracking_error": np.nan,
    "max_abs_input": np.nan,
    "max_abs_actuator_output": np.nan,
    "control_energy": np.nan,
    "max_abs_state": np.nan,
    "max_betahat": np.nan,
    "n_steps": 0,
    "n_rejected": 0,
    "n_rhs": 0,
}


def _row(sc: Scenario, counters, info, acc, label: str) -> dict:
    code = int(counters[Counter.STATUS])
    if code == Status.NOT_RUN:
        return {
            "status": "interrupted",
            "message": "interrupted by the user",
            "max_abs_tracking_error_after_fault": {},
        }
    o = sc.simulation
    status, message = message_for(
        code,
        t=info[Info.EVENT],
        bound=o.divergence_bound,
        max_steps=o.max_steps,
        switches=getattr(sc.switching, "max_switches", 0),
        inner=int(info[Info.INNER_STEP]),
    )
    named = metrics_dict(
        acc,
        sc,
        status=status,
        message=message,
        engine=label,
        t_end=float(info[Info.T_END]),
        counts=(counters[Counter.STEPS], counters[Counter.REJECTED], counters[Counter.RHS]),
    )
    out = {k: named[k] for k in _COLUMNS if k in named}
    out["event_time"] = float(info[Info.EVENT])
    out["max_abs_tracking_error_after_fault"] = named["max_abs_tracking_error_after_fault"]
    if INNER in named:
        out[INNER] = named[INNER]
    return out


def simulate_many(
    scenarios: Scenario | Sequence[Scenario],
    params: Mapping[str, Sequence] | None = None,
    *,
    threads: int | None = None,
    method: str | None = None,
    dt: float | None = None,
    **options,
) -> BatchResult:
    """Run many variants of one scenario structure in one compiled, parallel call.

    Parameters
    ----------
    scenarios
        A list of scenarios of one structure, or one scenario to vary with ``params``.
    params
        With one scenario: parameter path -> 1-D array of values, one per variant, for
        any number of the scenario's fields (``"switching.seed"``,
        ``"actuators.faults[0].time"``, ``"actuators.faults[1].value"``,
        ``"controller.mu[0]"``, ``"plant.x0[0]"``, ``"funnel.a"``, ...).
    threads
        Threads to run on (default: numba's, the machine's cores).
    method, dt
        The compiled integrator, as in :func:`mtnftc.simulate`.
    **options
        :class:`~mtnftc.scenario.core.SimulationOptions` overrides for every variant.

    Returns
    -------
    BatchResult
        After a Ctrl-C, ``interrupted`` is true and the variants not kept have the
        status ``interrupted`` (see the module documentation).

    Raises
    ------
    ScenarioError
        For mixed structures, bad parameter paths or arrays, or a method the compiled
        engine does not have. Bad *values* only mark their variant ``invalid``.
    CompiledEngineUnavailable
        If the kernel cannot be built here.
    """
    return run_prepared(
        prepare_many(scenarios, params, threads=threads, method=method, dt=dt, **options),
        threads,
    )


@dataclasses.dataclass
class PreparedBatch:
    """A batch built and packed for the driver, not run yet (see :func:`prepare_many`)."""

    variants: list
    valid: list
    arrays: dict
    packed: tuple | None = None
    tab: object = None
    address: int = 0
    p: int = 0
    label: str = ""


def prepare_many(
    scenarios: Scenario | Sequence[Scenario],
    params: Mapping[str, Sequence] | None = None,
    *,
    threads: int | None = None,
    method: str | None = None,
    dt: float | None = None,
    **options,
) -> PreparedBatch:
    """Build, check and pack the variants of :func:`simulate_many` without running them.

    Pure Python and NumPy (no numba parallel region), so one thread may prepare the next
    batch while another runs this one; :func:`run_prepared` runs it. Takes and raises as
    :func:`simulate_many`.
    """
    variants, arrays = _variants(scenarios, params)
    options = option_changes(options, method, dt)
    if options:
        variants = [_with_options(v, options) for v in variants]
    if threads is not None and (
        isinstance(threads, bool) or not isinstance(threads, int) or threads < 1
    ):
        raise ScenarioError(f"must be a positive integer, got {threads!r}", key="threads")
    valid = [i for i, v in enumerate(variants) if isinstance(v, Scenario)]
    if not valid:
        return PreparedBatch(variants, valid, arrays)
    first = variants[valid[0]]
    shape = (_structure(first), first.p)  # p sets the metrics' columns
    for i in valid:
        if (_structure(variants[i]), variants[i].p) != shape:  # e.g. an expression changed
            raise ScenarioError(
                f"variant {i} has another structure (expressions or number of actuators) "
                f"than variant {valid[0]}: a batch runs one structure, parameter arrays may "
                "change numbers only",
                key="params",
            )
    for i in valid:  # the held command lengthens a sampled run's state
        if variants[i].implementation.sampled != first.implementation.sampled:
            raise ScenarioError(
                f"variant {i} is {'' if variants[i].implementation.sampled else 'not '}sampled "
                f"and variant {valid[0]} is{'' if first.implementation.sampled else ' not'}: a "
                "batch runs sampled or continuous-time controllers, not both",
                key="params",
            )
    tab, step = resolve_method(first)
    for i in valid:
        if resolve_method(variants[i]) != (tab, step):
            raise ScenarioError(
                f"variant {i} integrates with another method or step than variant {valid[0]}: "
                "a batch runs one method",
                key="params",
            )
    loaded = load_compiled(first)
    packed = _stack([pack(variants[i], tab, step, loaded.model) for i in valid])
    label = engine_label(tab, step)
    return PreparedBatch(variants, valid, arrays, packed, tab, loaded.address, first.p, label)


def run_prepared(prepared: PreparedBatch, threads: int | None = None) -> BatchResult:
    """Run a :func:`prepare_many` batch in the compiled driver; return its metrics."""
    b = prepared
    if not b.valid:
        return BatchResult(_metrics(b.variants, [], None, None, None, 0, ""), b.arrays, "compiled")
    counters, infos, acc = _run(b.packed, b.tab, b.address, threads, b.p)
    m = _metrics(b.variants, b.valid, counters, infos, acc, b.p, b.label)
    return BatchResult(m, b.arrays, b.label)
