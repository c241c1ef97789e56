"""Many variants of one scenario structure in compiled calls, in parallel over the cores.

:func:`simulate_many` takes either a list of scenarios of one structure (the same
plant, external-fault and reference expressions) or one scenario with arrays of
parameter values, runs every variant in the compiled engine's driver on the machine's
cores (each call shared out a piece at a time between the calling thread and runner
threads, :func:`_call`), and returns the metrics of each variant.

The metrics are computed inside the compiled driver with the one rule set of every
path (:mod:`mtnftc.simulation.engines.kernel.metrics`), on the same points as a single run (the
output grid plus both ends of every segment, and the accepted steps for the funnel
margin), under the same names; run :func:`mtnftc.simulate` on a variant for its series.

A variant that cannot be built (its numbers fail validation) gets the status
``invalid`` and its message; one that fails numerically gets its status, like
:func:`mtnftc.simulate`. Neither stops the batch.

A Ctrl-C does: the variants run in compiled calls of up to :data:`CHUNK` variants each,
and those of the calls finished before the Ctrl-C keep their metrics; the others, the
call it arrived in included (Python sees it only once that call has returned), get the
status ``interrupted`` (or ``invalid``, as without the Ctrl-C), and
:attr:`BatchResult.interrupted` is true. A Ctrl-C is never lost, however few variants
the batch has; one before the first call raises ``KeyboardInterrupt``.

:func:`simulate_many` runs each call while a helper thread builds, checks and packs the
next call's variants and makes the metrics of the call before (:func:`_pipeline`): the
driver releases the GIL, so the Python work shares the cores with the compiled calls
instead of running before them.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import gc
import operator
import os
import sys
import threading
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from concurrent.futures import wait as futures_wait

import numpy as np

from mtnftc._base.keypath import parse_key_path
from mtnftc.errors import ScenarioError
from mtnftc.scenario.core import Scenario, replace_parts
from mtnftc.simulation.engines._kernels import driver
from mtnftc.simulation.engines._kernels import structure as _structure
from mtnftc.simulation.engines._layout import Counter, Info, Ipar, Status, message_for, metric_size
from mtnftc.simulation.engines._packing import method_arrays, pack, resolve_method
from mtnftc.simulation.engines.compiled import engine_label, interrupt_of, load_compiled
from mtnftc.simulation.metrics import metrics_dict
from mtnftc.simulation.simulate import option_changes

__all__ = ["BatchResult", "PreparedBatch", "prepare_many", "run_prepared", "simulate_many"]

CHUNK = 256  # most variants per compiled call: Ctrl-C is honoured between calls (see _run)
FIRST_CHUNK = 16  # simulate_many's first call's (see _slices)


@dataclasses.dataclass
class BatchResult:
    """Per-variant metrics of a :func:`simulate_many` run.

    Attributes
    ----------
    metrics
        Name -> array with one entry per variant (``max_abs_input`` has one column
        per actuator). ``status`` and ``message`` are string arrays;
        ``max_abs_tracking_error_after_fault`` holds each variant's dict, by fault time,
        as in ``metrics.json``; ``fault_time`` the variants' actuator fault times, one
        column per ``[[actuators.faults]]``, and ``external_fault_time`` (if a variant
        has an external fault) the external fault's: NaN where a variant has no such
        fault, or was not built. :meth:`to_pandas` and :meth:`to_xarray` flatten the
        dicts into one column per fault (the sweep table's).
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
        """Return one row per variant, flat columns (``max_abs_input_1``, ...); needs pandas.

        The parameters (by path), then the metrics; per-actuator metrics and the fault
        times one column each (``fault_time_1``, ...); the peak errors after the faults
        one column per fault, by its index (``max_abs_tracking_error_after_fault_1``,
        ..., ``max_abs_tracking_error_after_external_fault``), as in a sweep's table
        (:func:`~mtnftc.simulation.metrics.after_fault_columns`).
        """
        from mtnftc.simulation._frames import batch_to_pandas

        return batch_to_pandas(self)

    def _repr_html_(self) -> str:
        from mtnftc.simulation.interactive import batch_html

        return batch_html(self)

    def to_xarray(self):
        """Return the metrics as an :class:`xarray.Dataset` over ``variant``; needs xarray.

        The metric columns of :meth:`to_pandas` are its variables; the parameter arrays
        (named by their paths) and the fault times (``fault_time_1``, ...,
        ``external_fault_time``) its coordinates on ``variant``; the engine an attribute.
        """
        from mtnftc.simulation._frames import batch_to_xarray

        return batch_to_xarray(self)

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
    values = {path: value for _, value, path in changes}
    return _planned(obj, _tree([(parts, path) for parts, _, path in changes]), where)(values)


def _tree(paths: list) -> dict:
    """Return ``(parts, path)`` pairs as a tree: head -> subtree, or the path at a leaf.

    Dicts keep the order of the changes, so an error names the first path under a head.
    """
    tree: dict = {}
    for parts, path in paths:
        node = tree
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = path
    return tree


def _first(node) -> str:
    """Return the first path under a tree ``node``."""
    while isinstance(node, dict):
        node = next(iter(node.values()))
    return node


def _planned(obj, tree: dict, where: str):
    """Return ``values ->`` a copy of ``obj`` (at ``where``), ``values[path]`` at each leaf.

    ``tree`` is :func:`_tree`'s, walked once: a batch's variants change the same fields
    of one scenario, so the paths are checked and the objects on the way found once,
    and each variant then only makes its copies. A dataclass is copied as
    :func:`dataclasses.replace` copies it (its constructor, with the other fields as
    they are), a scenario by :func:`~mtnftc.scenario.core.replace_parts`. Errors name
    the full key path.
    """
    if isinstance(obj, tuple):
        steps = []
        for head, sub in tree.items():
            if not isinstance(head, int) or head >= len(obj):
                raise ScenarioError("index out of range", key=_first(sub))
            steps.append((head, _step(obj[head], sub, f"{where}[{head}]")))

        def copy_tuple(values: dict) -> tuple:
            items = list(obj)
            for head, step in steps:
                items[head] = step(values)
            return tuple(items)

        return copy_tuple
    names = _field_names(type(obj))
    steps = []
    for head, sub in tree.items():
        if isinstance(head, int) or head not in names:
            raise ScenarioError("no such parameter", key=_first(sub))
        steps.append((head, _step(getattr(obj, head), sub, f"{where}.{head}" if where else head)))
    build = _builder(obj, [head for head, _ in steps])

    def copy(values: dict):
        updates = {head: step(values) for head, step in steps}
        try:
            return build(updates)
        except ScenarioError as exc:
            raise (exc.at(where) if where else exc) from None

    return copy


def _step(obj, sub, here: str):
    """Return ``values ->`` ``obj`` (at ``here``) after the changes below it, or its value."""
    return operator.itemgetter(sub) if isinstance(sub, str) else _planned(obj, sub, here)


def _builder(obj, heads: list):
    """Return ``updates ->`` the copy of ``obj`` with them (fields by name)."""
    if isinstance(obj, Scenario):  # its checks of the parts that did not change passed
        return lambda updates: replace_parts(obj, **updates)
    fields = [f for f in dataclasses.fields(obj) if f.init]
    if not set(heads) <= {f.name for f in fields}:  # replace's error for the others
        return lambda updates: dataclasses.replace(obj, **updates)
    cls, kept = type(obj), {f.name: getattr(obj, f.name) for f in fields}
    return lambda updates: cls(**{**kept, **updates})


@functools.cache
def _field_names(cls: type) -> frozenset:
    """Return the field names of a dataclass (none for any other class)."""
    return (
        frozenset(f.name for f in dataclasses.fields(cls))
        if dataclasses.is_dataclass(cls)
        else frozenset()
    )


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
        elif part in _field_names(type(obj)):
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
    if type(value) is type(current) and type(value) in (float, int):
        return value  # a number for a number of its kind (no bool): nothing to refuse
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


class _Variants:
    """The variants of a batch, built (and given the options) on demand, a range at a time.

    Made, it has checked the call: the parameter paths and arrays, or that a list holds
    scenarios of one structure. A variant is a Scenario or the ScenarioError that
    stopped it.
    """

    def __init__(self, scenarios, params: Mapping | None, options: dict):
        self.options, self.arrays = options, {}
        if not isinstance(scenarios, Scenario):
            self.given = _scenario_list(scenarios, params)
            self.count = len(self.given)
            return
        self.given, self.base = None, scenarios
        if not params:
            self.given, self.count = [scenarios], 1
            return
        arrays = self.arrays = {k: _values(v, k) for k, v in params.items()}
        sizes = {len(a) for a in arrays.values()}
        if len(sizes) != 1:
            raise ScenarioError("parameter arrays must be 1-D and of one length", key="params")
        self.count = sizes.pop()
        self.paths = {k: _split_path(k) for k in arrays}
        # a wrong path is an error of the call, not a variant
        self.current = {key: _lookup(scenarios, parts, key) for key, parts in self.paths.items()}
        # Paths inside one another are applied one after the other, in the order given.
        self.nested = _nested(self.paths)
        self.tree = _tree([(parts, key) for key, parts in self.paths.items()])  # one shape
        self.copy = None if self.nested else _planned(scenarios, self.tree, "")

    def build(self, lo: int, hi: int) -> list:
        """Return variants ``lo`` to ``hi - 1``."""
        if self.given is not None:
            out = self.given[lo:hi]
        else:
            out = [self._variant(i) for i in range(lo, hi)]
        return [_with_options(v, self.options) for v in out] if self.options else out

    def _variant(self, i: int) -> Scenario | ScenarioError:
        sc, arrays, paths = self.base, self.arrays, self.paths
        try:
            values = {}
            for key, parts in paths.items():
                now = _lookup(sc, parts, key) if self.nested else self.current[key]
                value = values[key] = _checked(arrays[key][i], now, key)
                if self.nested:
                    sc = _set(sc, [(parts, value, key)])
            return sc if self.nested else self.copy(values)
        except ScenarioError as exc:
            return exc
        except (TypeError, ValueError, OverflowError) as exc:  # a value of no use there
            return ScenarioError(f"cannot take {value!r} ({exc})", key=key)


def _scenario_list(scenarios, params: Mapping | None) -> list:
    """Return a list of scenarios of one structure (the batch's variants as given)."""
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
    return scs


def _with_options(variant, options: dict):
    if isinstance(variant, ScenarioError):
        return variant
    try:
        return variant.with_options(**options)
    except ScenarioError as exc:
        return exc


def _pad(arrays: list, fill: float = 0.0) -> np.ndarray:
    """Stack arrays of one dimensionality, padding the first axis to the longest."""
    shape, dtype = arrays[0].shape, arrays[0].dtype
    if all(a.shape == shape and a.dtype == dtype for a in arrays):
        return np.stack(arrays)  # nothing to pad (the common case: one C loop)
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


def _records(arrays: tuple, p: int) -> tuple:
    """Return zeroed counters (every variant ``NOT_RUN``), infos and metrics for ``arrays``."""
    count = arrays[0].shape[0]
    counters = np.zeros((count, len(Counter)), np.int64)
    counters[:, Counter.STATUS] = Status.NOT_RUN
    infos = np.zeros((count, len(Info)))
    n = int(arrays[3][0, Ipar.N])  # one structure: one n
    return counters, infos, np.zeros((count, metric_size(p, arrays[-1].shape[1], n)))


def _thread_count(threads: int | None) -> int:
    """Return the threads a batch's calls run on: ``threads``, default numba's, at most numba's."""
    import numba

    return min(threads or numba.get_num_threads(), numba.config.NUMBA_NUM_THREADS)


@functools.cache
def _concurrent_calls() -> bool:
    """Whether numba's threading layer takes parallel calls from several threads at once.

    OpenMP's and TBB's do. numba's own ``workqueue`` layer, which numba uses where
    neither is installed (no ``libgomp``, no ``tbb``), ends the process when a second
    thread launches a parallel call while one runs; there a call is not shared out in
    pieces (:func:`_call`) but split by numba over the threads, as one call.
    """
    import numba

    numba.get_num_threads()  # starts the threading layer, which threading_layer() names
    try:
        return numba.threading_layer() in ("omp", "tbb")
    except ValueError:  # no layer started: none to share with
        return False


def _sharing(threads: int) -> tuple[int, int]:
    """Return the calling thread's numba thread count and how many threads share a call.

    ``(1, threads)``: the call's pieces shared by this thread and ``threads - 1`` runners
    (:func:`_call`); ``(threads, 1)`` where the threading layer cannot take calls from
    several threads (:func:`_concurrent_calls`): one piece, numba's split.
    """
    if threads > 1 and not _concurrent_calls():
        return threads, 1
    return 1, threads


@contextlib.contextmanager
def _numba_threads(threads: int):
    """Run this thread's parallel calls on ``threads`` threads (numba's count is per thread).

    Set once per batch, before the helper has work: numba reads and sets the count
    through calls that let go of the GIL, and this thread then waited for the helper
    to give it back, Python's switch interval (5 ms) before every call.
    """
    import numba

    old = numba.get_num_threads()
    numba.set_num_threads(threads)
    try:
        yield
    finally:
        numba.set_num_threads(old)


class _Pieces:
    """The rows of one call, handed out a piece at a time to the threads that run them.

    numba's OpenMP loop gives each thread one contiguous share of the rows before it
    starts (a chunk size of 1 changes the chunks, not that), so a thread slowed by the
    helper beside it, or given the longer variants, left the other core idle at the end
    of every call. Here each thread takes the next piece as it finishes one: a quarter
    of the rows left per thread at first, down to one variant, so the threads end
    within about one variant of each other and take few pieces (each a compiled call,
    and the GIL to make it). One thread takes every row at once.
    """

    def __init__(self, rows: range, threads: int):
        self.next, self.stop, self.threads = rows.start, rows.stop, threads
        self.lock, self.halted = threading.Lock(), False

    def take(self) -> slice | None:
        """Return the next piece's rows (None: none left, or the call was stopped)."""
        with self.lock:
            if self.halted or self.next >= self.stop:
                return None
            lo, left = self.next, self.stop - self.next
            size = left if self.threads == 1 else max(1, left // (2 * self.threads))
            self.next = lo + size
            return slice(lo, self.next)

    def halt(self) -> None:
        """Let no thread take a piece any more (the pieces taken are run to their end)."""
        with self.lock:
            self.halted = True


def _call(arrays: tuple, tab, address: int, records: tuple, rows: slice, threads: int) -> None:
    """Run the variants ``rows`` of ``arrays`` on ``threads`` threads, into ``records``.

    This thread (its numba thread count 1: :func:`_numba_threads`) and ``threads - 1``
    runners (:func:`_runners`) take the rows a piece at a time (:class:`_Pieces`), each
    piece one compiled call on one core. Returns once every piece taken has run.

    Raises
    ------
    KeyboardInterrupt
        For a Ctrl-C (this thread's, or one a runner's call raised), also one seen while
        numba called back into Python; the runners have stopped by then.
    """
    pieces = _Pieces(range(*rows.indices(arrays[0].shape[0])), threads)
    work = (arrays, tab, address, records, pieces)
    with _handing_over():
        helpers = [_runners().submit(_run_pieces, *work) for _ in range(threads - 1)]
        try:
            _run_pieces(*work)
        finally:
            pieces.halt()
            _join(helpers)


def _run_pieces(arrays: tuple, tab, address: int, records: tuple, pieces: _Pieces) -> None:
    """Run pieces of ``pieces`` one after the other on this thread until none is left."""
    while (rows := pieces.take()) is not None:
        _piece(arrays, tab, address, records, rows)


def _piece(arrays: tuple, tab, address: int, records: tuple, rows: slice) -> None:
    """Run the variants ``rows`` of ``arrays`` in one compiled call, into ``records``."""
    try:
        driver().module.run_many(
            *(a[rows] for a in arrays), *method_arrays(tab), address, *(r[rows] for r in records)
        )
    except SystemError as exc:  # a Ctrl-C seen while numba called back into Python
        if interrupt_of(exc) is None:
            raise
        raise KeyboardInterrupt from None


def _join(futures: list) -> None:
    """Wait for the runners' ``futures``, through a Ctrl-C (raised after); raise their error.

    A runner not started yet (the runners busy with another thread's batch) is not
    waited for: no piece is left for it.
    """
    started = [future for future in futures if not future.cancel()]
    interrupted = False
    while True:
        try:
            for future in started:
                future.exception()
            break
        except KeyboardInterrupt:
            interrupted = True
    if interrupted:
        raise KeyboardInterrupt
    for future in started:
        future.result()


@functools.cache
def _runners() -> ThreadPoolExecutor:
    """Return the threads that run a call's pieces beside the calling one (made once).

    Each runs its compiled calls on one thread (set once, as it starts). Shared by the
    batches of every thread: a runner that starts after the other threads took every
    piece finds none left and ends at once.
    """
    import numba

    return ThreadPoolExecutor(
        max(1, numba.config.NUMBA_NUM_THREADS - 1),
        thread_name_prefix="mtnftc-run",
        initializer=numba.set_num_threads,
        initargs=(1,),
    )


def _run(arrays: tuple, tab, address: int, threads: int | None, p: int) -> tuple:
    records = _records(arrays, p)
    counters = records[0]
    current = slice(0, 0)
    own, sharing = _sharing(_thread_count(threads))
    try:
        with _numba_threads(own):
            for lo in range(0, counters.shape[0], CHUNK):
                current = slice(lo, lo + CHUNK)
                _call(arrays, tab, address, records, current, sharing)
    except KeyboardInterrupt:
        # Python sees a Ctrl-C only once the compiled call it arrived in has returned, so
        # that sub-batch is dropped too: its variants, like those not run, keep
        # Status.NOT_RUN ("interrupted"), and a Ctrl-C in the last (or only) sub-batch
        # still marks the batch interrupted instead of being lost.
        counters[current] = 0
        counters[current, Counter.STATUS] = Status.NOT_RUN
    return records


def _rows(variants: list, valid: list, records: tuple | None, label: str) -> list:
    """Return the metrics of the variants ``valid`` (run or not: ``records`` None)."""
    if records is None:
        return [_interrupted() for _ in valid]
    counters, infos, acc = records
    return [
        _row(variants[i], counters[row], infos[row], acc[row], label)
        for row, i in enumerate(valid)
    ]


def _metrics(variants: list, rows: list, p: int) -> dict:
    """Return the columns of a batch: ``rows[i]`` holds valid variant ``i``'s metrics.

    A variant that is a ScenarioError is ``invalid``; one without metrics (not built or
    not run: the batch was interrupted) ``interrupted``.
    """
    count, after = len(variants), "max_abs_tracking_error_after_fault"
    full: list = []  # each variant's metrics: a column is then made in one call
    for sc, row in zip(variants, rows, strict=True):
        if isinstance(sc, ScenarioError):
            full.append({"status": "invalid", "message": str(sc), after: {}})
        else:
            full.append(_interrupted() if row is None else row)
    m: dict = {}
    for name, fill in _COLUMNS.items():
        per_actuator = name in _PER_ACTUATOR
        default = [fill] * p if per_actuator else fill
        column = np.array([r.get(name, default) for r in full], dtype=_dtype(fill))
        m[name] = column.reshape((count, p) if per_actuator else (count,))
    m[after] = np.empty(count, dtype=object)
    for i, r in enumerate(full):
        m[after][i] = r[after]
    m.update(_fault_times(variants))
    inner = [r[INNER] for r in full if INNER in r]
    if inner:  # the PPC's inner funnels (NaN for the variants of other controllers)
        m[INNER] = np.full((count, len(inner[0])), np.nan)
        for i, r in enumerate(full):
            if INNER in r:
                m[INNER][i] = r[INNER]
    return m


def _fault_times(variants: list) -> dict:
    """Return each variant's fault times: ``fault_time`` (one column per actuator fault).

    Then ``external_fault_time`` if a variant has an external fault. NaN for a fault a
    variant has not, and for a variant not built (``invalid``).
    """
    built = [sc for sc in variants if isinstance(sc, Scenario)]
    faults = max((len(sc.actuators.faults) for sc in built), default=0)
    times = np.full((len(variants), faults), np.nan)
    external = None
    if any(sc.plant.external_fault is not None for sc in built):
        external = np.full(len(variants), np.nan)
    for i, sc in enumerate(variants):
        if isinstance(sc, Scenario):
            times[i, : len(sc.actuators.faults)] = [f.time for f in sc.actuators.faults]
            if external is not None and sc.plant.external_fault is not None:
                external[i] = sc.plant.external_fault.time
    out = {"fault_time": times}
    if external is not None:
        out["external_fault_time"] = external
    return out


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


def _interrupted() -> dict:
    """Return the metrics of a variant not run."""
    return {
        "status": "interrupted",
        "message": "interrupted by the user",
        "max_abs_tracking_error_after_fault": {},
    }


def _row(sc: Scenario, counters, info, acc, label: str) -> dict:
    code = int(counters[Counter.STATUS])
    if code == Status.NOT_RUN:
        return _interrupted()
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
    options = option_changes(options, method, dt)
    with _collecting(False):
        source = _Variants(scenarios, params, options)
        _check_threads(threads)
        # numba's default: this thread's count, read before it is set
        own, sharing = _sharing(_thread_count(threads))
        with _numba_threads(own):
            return _pipeline(source, sharing)


def _check_threads(threads) -> None:
    if threads is not None and (
        isinstance(threads, bool) or not isinstance(threads, int) or threads < 1
    ):
        raise ScenarioError(f"must be a positive integer, got {threads!r}", key="threads")


def _slices(count: int, chunk: int) -> list[slice]:
    """Return the variants of each compiled call of a batch of ``count``, in order.

    The calls grow from :data:`FIRST_CHUNK` variants, doubling, to ``chunk``, and near
    the end each takes half of the rest (down to ``FIRST_CHUNK``): the cores wait while
    the first call is prepared and while the last one's metrics are made, and between
    those each call runs while the next is prepared.
    """
    first = min(chunk, FIRST_CHUNK)
    out, lo, size = [], 0, first
    while lo < count:
        rest = count - lo
        take = min(size, rest, max(first, -(-rest // 2)))
        out.append(slice(lo, lo + take))
        lo, size = lo + take, min(chunk, 2 * size)
    return out


@dataclasses.dataclass
class _Packer:
    """The checks across a batch's variants, then its packing: a range of variants at a time.

    Every variant is checked against the first valid one: its structure (and number of
    actuators), then whether it is sampled, then its method (after the first's), then
    the structure's model is loaded and the variants are packed. A check that fails is
    kept, not raised: the batch raises the first failure in that order of the checks
    and then of the variants, the one checking every variant at once would raise, and
    packs nothing once it has one (:meth:`pack` returns None).
    """

    first: Scenario | None = None
    index: int = -1  # the first's
    shape: tuple = ()
    method: tuple | None = None
    loaded: object = None
    label: str = ""
    failure: tuple | None = None  # (check, variant, exception)
    shared: dict = dataclasses.field(default_factory=dict)  # the arrays of shared parts

    def check(self, variants: list, indices: range) -> list[int]:
        """Check the variants ``variants[i]`` for ``i`` in ``indices``; return the valid ones."""
        valid = [i for i in indices if isinstance(variants[i], Scenario)]
        if not valid:
            return valid
        if self.first is None:
            self.index, self.first = valid[0], variants[valid[0]]
            self.shape = (_structure(self.first), self.first.p)  # p sets the metrics' columns
        first, k = self.first, self.index
        for i in self._open(0, valid):
            if (_structure(variants[i]), variants[i].p) != self.shape:  # an expression changed
                self._fail(0, i, ScenarioError(
                    f"variant {i} has another structure (expressions or number of actuators) "
                    f"than variant {k}: a batch runs one structure, parameter arrays may "
                    "change numbers only",
                    key="params",
                ))  # fmt: skip
                break
        for i in self._open(1, valid):  # the held command lengthens a sampled run's state
            sampled = variants[i].implementation.sampled
            if sampled != first.implementation.sampled:
                self._fail(1, i, ScenarioError(
                    f"variant {i} is {'' if sampled else 'not '}sampled and variant {k} "
                    f"is{'' if first.implementation.sampled else ' not'}: a batch runs sampled "
                    "or continuous-time controllers, not both",
                    key="params",
                ))  # fmt: skip
                break
        if self.method is None and self._open(2, [k]):
            try:
                self.method = resolve_method(first)
            except Exception as exc:
                self._fail(2, k, exc)
        for i in self._open(3, valid) if self.method is not None else ():
            try:
                same = resolve_method(variants[i]) == self.method
            except Exception as exc:
                self._fail(3, i, exc)
                break
            if not same:
                self._fail(3, i, ScenarioError(
                    f"variant {i} integrates with another method or step than variant {k}: "
                    "a batch runs one method",
                    key="params",
                ))  # fmt: skip
                break
        return valid

    def _open(self, check: int, indices: list) -> list:
        """Return ``indices`` if check ``check`` may still give the batch's failure."""
        return indices if self.failure is None or check < self.failure[0] else []

    def _fail(self, check: int, index: int, exc: Exception) -> None:
        if self.failure is None or (check, index) < self.failure[:2]:
            self.failure = (check, index, exc)

    def pack(self, variants: list, valid: list) -> tuple | None:
        """Return the driver's arrays of the checked variants ``valid`` (None: nothing to run)."""
        if not valid or not self._open(4, valid):
            return None
        try:
            if self.loaded is None:
                self.loaded = load_compiled(self.first)
                self.label = engine_label(*self.method)
        except Exception as exc:
            self._fail(4, self.index, exc)
            return None
        tab, step = self.method
        packs = []
        for i in valid:
            try:
                packs.append(pack(variants[i], tab, step, self.loaded.model, shared=self.shared))
            except Exception as exc:
                self._fail(5, i, exc)
                return None
        return _stack(packs)

    def raise_failure(self) -> None:
        if self.failure is not None:
            raise self.failure[2]


@dataclasses.dataclass
class _Chunk:
    """One compiled call's variants: the valid ones, their arrays, then their records."""

    rows: slice
    valid: list
    arrays: tuple | None
    records: tuple | None = None


def _pipeline(source: _Variants, threads: int) -> BatchResult:
    """Run a batch on ``threads`` threads, each compiled call while a helper prepares the next.

    The compiled driver releases the GIL: while this thread (its numba thread count 1,
    :func:`_call`) and the runners run one call's variants on the cores, the helper
    builds, checks and packs the next call's and makes the metrics of the call before,
    in Python. A Ctrl-C before the first call raises; after it, the calls finished keep
    their metrics, the call it arrived in and those after are ``interrupted`` (the
    variants not built yet are then built, and checked, for their status). A check that
    fails raises once every variant is checked.

    Between two calls this thread gives the helper its work (the metrics of the call
    before, the call after next) last, right before the call, and the helper makes a
    call's records too: a helper woken earlier took the GIL from this thread, and the
    cores waited Python's switch interval (5 ms) for it back.
    """
    count, variants = source.count, [None] * source.count
    packer = _Packer()
    slices = _slices(count, CHUNK)

    def prepare(rows: slice, packing: bool = True) -> _Chunk:
        variants[rows] = source.build(rows.start, rows.stop)
        valid = packer.check(variants, range(rows.start, rows.stop))
        arrays = packer.pack(variants, valid) if packing else None
        records = None if arrays is None else _records(arrays, packer.first.p)
        return _Chunk(rows, valid, arrays, records)

    def metrics(chunk: _Chunk) -> list:
        return _rows(variants, chunk.valid, chunk.records, packer.label)

    ran: list[list] = []  # the calls finished: [chunk, its metrics (a future, or None)]
    given: list = []  # every future of the helper's
    helper = _helper()

    def give(work, *args):
        given.append(helper.submit(work, *args))
        return given[-1]

    started = False
    try:
        following = give(prepare, slices[0])
        for k in range(len(slices)):
            chunk = following.result()
            if ran and ran[-1][1] is None:  # the metrics of the call before
                ran[-1][1] = give(metrics, ran[-1][0])
            if k + 1 < len(slices):
                following = give(prepare, slices[k + 1])
            if chunk.records is not None:
                started, tab, address = True, packer.method[0], packer.loaded.address
                _call(chunk.arrays, tab, address, chunk.records, slice(None), threads)
                ran.append([chunk, None])
    except KeyboardInterrupt:
        _settle(given)
        if not started:
            raise
        for rows in slices:  # the variants not built: each one's status (and the checks)
            if variants[rows.stop - 1] is None:
                prepare(rows, packing=False)
    finally:
        _settle(given)
    packer.raise_failure()
    rows = _kept_rows(ran, count, metrics)
    return BatchResult(_metrics(variants, rows, packer.first.p if packer.first else 0),
                       source.arrays, packer.label or "compiled")  # fmt: skip


def _kept_rows(ran: list, count: int, metrics) -> list:
    """Return each variant's metrics from the calls ``ran`` (None: not run).

    ``metrics`` makes those of a call the helper has not made.
    """
    rows: list = [None] * count
    for chunk, made in ran:
        done = made is not None and made.done() and not made.cancelled()
        for i, row in zip(chunk.valid, made.result() if done else metrics(chunk), strict=True):
            rows[i] = row
    return rows


_HELPERS = threading.local()


def _helper() -> ThreadPoolExecutor:
    """Return this thread's helper for :func:`_pipeline` (made by its first batch, then kept).

    A thread started per batch cost a search of many small batches (a falsification's)
    a thread start each; the helper ends with the thread that made it (its executor is
    then collected, and the idle worker told to stop).
    """
    pool = getattr(_HELPERS, "pool", None)
    if pool is None:
        pool = _HELPERS.pool = ThreadPoolExecutor(1, thread_name_prefix="mtnftc-batch")
    return pool


def _forget_threads() -> None:
    """Forget the runners and helpers in a forked child: their threads stayed in the parent.

    A child's copy of an executor still counts the parent's threads as its own, so work
    given to it would never run (a batch in the child would wait for its helper for
    ever). numba's ``workqueue`` and TBB layers can run in a child forked after a
    batch; GNU OpenMP ends such a child itself.
    """
    global _HELPERS
    _HELPERS = threading.local()
    _runners.cache_clear()


os.register_at_fork(after_in_child=_forget_threads)


def _settle(futures: list) -> None:
    """Cancel the futures not started and wait for those running (their errors are theirs)."""
    for future in futures:
        future.cancel()
    futures_wait(futures)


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
    with _collecting(False):
        return _prepare(scenarios, params, threads, option_changes(options, method, dt))


class _HeldSetting:
    """A process-wide setting that blocks change, set back once the last block has ended.

    Blocks may overlap (batches in several threads): whichever way they interleave, the
    setting is what it was before the first once the last has ended.
    """

    _lock = threading.Lock()  # one for every setting: blocks are opened rarely

    def __init__(self, read, write):
        self._read, self._write = read, write
        self._open, self._before = 0, None

    @contextlib.contextmanager
    def held(self, value):
        """Hold the setting at ``value`` in the block."""
        with self._lock:
            if self._open == 0:
                self._before = self._read()
            self._open += 1
            self._write(value)
        try:
            yield
        finally:
            with self._lock:
                self._open -= 1
                if self._open == 0:
                    self._write(self._before)


_COLLECTOR = _HeldSetting(gc.isenabled, lambda on: (gc.enable if on else gc.disable)())
_SWITCH = _HeldSetting(sys.getswitchinterval, sys.setswitchinterval)


def _collecting(on: bool):
    """Switch Python's cyclic garbage collector on or off in the block (then as it was).

    A batch builds some fifty objects per variant, all of them kept (the variants and
    their arrays), and the collector's passes over them found nothing and cost a tenth
    of the preparation; any garbage is collected after the block.
    """
    return _COLLECTOR.held(on)


SWITCH_INTERVAL = 0.0005
"""Python's switch interval (s) while a batch's compiled calls run (:func:`_handing_over`)."""


def _handing_over():
    """Let a thread wait at most :data:`SWITCH_INTERVAL` for the GIL in the block.

    A thread back from a compiled piece needs the GIL to start the next, and Python
    makes the thread holding it (a helper preparing variants) let go only after the
    switch interval, 5 ms by default, a core idle meanwhile. The interval is the
    process's (:class:`_HeldSetting`); a shorter one already set is kept.
    """
    return _SWITCH.held(min(sys.getswitchinterval(), SWITCH_INTERVAL))


def _prepare(scenarios, params, threads, options: dict) -> PreparedBatch:
    source = _Variants(scenarios, params, options)
    _check_threads(threads)
    variants = source.build(0, source.count)
    packer = _Packer()
    valid = packer.check(variants, range(len(variants)))
    if not valid:
        return PreparedBatch(variants, valid, source.arrays)
    packed = packer.pack(variants, valid)
    packer.raise_failure()
    tab, address = packer.method[0], packer.loaded.address
    return PreparedBatch(
        variants, valid, source.arrays, packed, tab, address, packer.first.p, packer.label
    )


def run_prepared(prepared: PreparedBatch, threads: int | None = None) -> BatchResult:
    """Run a :func:`prepare_many` batch in the compiled driver; return its metrics."""
    b = prepared
    rows: list = [None] * len(b.variants)
    if not b.valid:
        return BatchResult(_metrics(b.variants, rows, 0), b.arrays, "compiled")
    records = _run(b.packed, b.tab, b.address, threads, b.p)
    for i, row in zip(b.valid, _rows(b.variants, b.valid, records, b.label), strict=True):
        rows[i] = row
    return BatchResult(_metrics(b.variants, rows, b.p), b.arrays, b.label)
