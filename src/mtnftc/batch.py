"""Many variants of one scenario structure in one compiled, parallel call.

:func:`simulate_many` takes either a list of scenarios of one structure (the same
plant, external-fault and reference expressions) or one scenario with arrays of
parameter values, runs every variant in the compiled engine's kernel with numba's
``prange`` over the machine's cores, and returns the metrics of each variant.

The metrics are computed inside the compiled code, on the same points as
:func:`mtnftc.metrics.compute_metrics` (the output grid plus both ends of every
segment, and the accepted steps for the funnel margin), with these differences:

* ``max_abs_input[j]`` is ``rho_j max |v0|`` and ``control_energy`` integrates
  ``v0^2 sum_j rho_j^2`` (both exact rewritings of ``u_j = rho_j v0``, equal up to
  rounding);
* ``max_abs_actuator_output`` and ``max_abs_tracking_error_after_fault`` are not
  computed (run :func:`mtnftc.simulate` on a variant for those and for the series).

A variant that cannot be built (its numbers fail validation) gets the status
``invalid`` and its message; one that fails numerically gets its status, like
:func:`mtnftc.simulate`. Neither stops the batch.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Mapping, Sequence

import numpy as np

from .engines._codegen_kernel import structure as _structure
from .engines._packing import N_COUNTERS, N_INFO, N_METRICS, STATUS_CODES, pack, resolve_method
from .engines.compiled import engine_label, load_kernel
from .errors import ScenarioError
from .scenario import Scenario

__all__ = ["BatchResult", "simulate_many"]

CHUNK = 256  # variants per compiled call: Ctrl-C is honoured between chunks
_PART = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)")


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

    def __getitem__(self, name: str) -> np.ndarray:
        return self.metrics[name]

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
    parts: list = []
    for piece in path.split("."):
        match = _PART.fullmatch(piece)
        if not match:
            raise ScenarioError("not a valid parameter path", key=path)
        parts.append(match.group(1))
        parts.extend(int(i) for i in re.findall(r"\[(\d+)\]", match.group(2)))
    return parts


def _set(obj, parts: list, value, path: str, where: str = ""):
    """Return a copy of ``obj`` (found at ``where``) with the field at ``parts`` replaced.

    The copy is validated anew; its errors name the full key path.
    """
    head, rest = parts[0], parts[1:]
    if isinstance(head, int):
        if not isinstance(obj, tuple) or head >= len(obj):
            raise ScenarioError("index out of range", key=path)
        items = list(obj)
        here = f"{where}[{head}]"
        items[head] = _set(obj[head], rest, value, path, here) if rest else value
        return tuple(items)
    if not dataclasses.is_dataclass(obj) or head not in {f.name for f in dataclasses.fields(obj)}:
        raise ScenarioError("no such parameter", key=path)
    here = f"{where}.{head}" if where else head
    inner = _set(getattr(obj, head), rest, value, path, here) if rest else value
    try:
        return dataclasses.replace(obj, **{head: inner})
    except ScenarioError as exc:
        raise (exc.at(where) if where else exc) from None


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


def _variants(scenarios, params: Mapping | None) -> tuple[list, dict]:
    """Return the variants (a Scenario or the ScenarioError that stopped it) and the params."""
    if isinstance(scenarios, Scenario):
        base = scenarios
        if not params:
            return [base], {}
        arrays = {k: np.asarray(v) for k, v in params.items()}
        sizes = {a.shape[0] if a.ndim else 1 for a in arrays.values()}
        if len(sizes) != 1 or any(a.ndim != 1 for a in arrays.values()):
            raise ScenarioError("parameter arrays must be 1-D and of one length", key="params")
        paths = {k: _split_path(k) for k in arrays}
        for key, parts in paths.items():
            _lookup(base, parts, key)  # a wrong path is an error of the call, not a variant
        out = []
        for i in range(sizes.pop()):
            sc = base
            try:
                for key, parts in paths.items():
                    sc = _set(sc, parts, arrays[key][i].item(), key)
            except ScenarioError as exc:
                sc = exc
            out.append(sc)
        return out, arrays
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


def _stack(packs: list) -> tuple:
    count = len(packs)
    max_seg = max(p.segs.shape[0] for p in packs)
    segss = np.zeros((count, max_seg, 8))
    for i, p in enumerate(packs):
        segss[i, : p.segs.shape[0]] = p.segs
    return (
        np.stack([p.y0 for p in packs]),
        np.stack([p.fpar for p in packs]),
        np.stack([p.ipar for p in packs]),
        segss,
        np.array([p.segs.shape[0] for p in packs], dtype=np.int64),
        np.stack([p.opt for p in packs]),
    )


def _run(kernel, arrays: tuple, threads: int | None) -> tuple:
    import numba

    count = arrays[0].shape[0]
    counters = np.zeros((count, N_COUNTERS), np.int64)
    counters[:, 0] = -1  # not run
    infos, acc = np.zeros((count, N_INFO)), np.zeros((count, N_METRICS))
    old = numba.get_num_threads()
    numba.set_num_threads(min(threads or old, numba.config.NUMBA_NUM_THREADS))
    try:
        for lo in range(0, count, CHUNK):
            sl = slice(lo, lo + CHUNK)
            kernel.module.run_many(*(a[sl] for a in arrays), counters[sl], infos[sl], acc[sl])
    except KeyboardInterrupt:
        pass  # the variants not run keep status code -1: "interrupted"
    finally:
        numba.set_num_threads(old)
    return counters, infos, acc


def _metrics(variants: list, valid: list, counters, infos, acc, p: int) -> dict:
    count = len(variants)
    m = {
        "status": np.full(count, "invalid", dtype=object),
        "message": np.full(count, "", dtype=object),
        **{
            k: np.full(count, np.nan)
            for k in (
                "t_end",
                "event_time",
                "min_funnel_margin",
                "rms_tracking_error",
                "max_abs_tracking_error",
                "control_energy",
                "max_abs_state",
                "max_betahat",
            )
        },
        "max_abs_input": np.full((count, p), np.nan),
        "funnel_kept": np.zeros(count, dtype=bool),
        **{k: np.zeros(count, dtype=np.int64) for k in ("n_steps", "n_rejected", "n_rhs")},
    }
    for i, sc in enumerate(variants):
        if isinstance(sc, ScenarioError):
            m["message"][i] = str(sc)
    for row, i in enumerate(valid):
        _fill(m, i, variants[i], counters[row], infos[row], acc[row])
    return m


def _fill(m: dict, i: int, sc: Scenario, counters, info, acc) -> None:
    code = int(counters[0])
    if code < 0:
        m["status"][i], m["message"][i] = "interrupted", "interrupted by the user"
        return
    status, template = STATUS_CODES[code]
    o = sc.simulation
    m["status"][i] = status
    m["message"][i] = template.format(t=info[1], bound=o.divergence_bound, max_steps=o.max_steps)
    m["t_end"][i], m["event_time"][i] = info[0], info[1]
    m["n_steps"][i], m["n_rejected"][i], m["n_rhs"][i] = counters[1], counters[2], counters[3]
    finite = acc[1] == 0.0 and np.isfinite(acc[0])
    margin = acc[0] if finite else np.nan
    m["min_funnel_margin"][i] = margin
    m["funnel_kept"][i] = bool(status != "funnel_violated" and finite and margin > 0)
    if acc[2] > 0:
        m["rms_tracking_error"][i] = np.sqrt(acc[3] / acc[2])
        m["max_abs_tracking_error"][i] = acc[4]
    m["max_abs_input"][i] = np.asarray(sc.actuators.rho) * acc[5]
    m["control_energy"][i] = acc[6]
    m["max_abs_state"][i], m["max_betahat"][i] = acc[9], acc[10]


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
        :class:`~mtnftc.scenario.SimulationOptions` overrides for every variant.

    Returns
    -------
    BatchResult

    Raises
    ------
    ScenarioError
        For mixed structures, bad parameter paths or arrays, or a method the compiled
        engine does not have. Bad *values* only mark their variant ``invalid``.
    CompiledEngineUnavailable
        If the kernel cannot be built here.
    """
    variants, arrays = _variants(scenarios, params)
    if options:
        variants = [_with_options(v, options) for v in variants]
    if threads is not None and (not isinstance(threads, int) or threads < 1):
        raise ScenarioError(f"must be a positive integer, got {threads!r}", key="threads")
    valid = [i for i, v in enumerate(variants) if isinstance(v, Scenario)]
    if not valid:
        return BatchResult(_metrics(variants, [], None, None, None, 0), arrays, "compiled")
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
    kind, step = resolve_method(first, method, dt)
    kernel = load_kernel(first)
    packed = [pack(variants[i], kind, step) for i in valid]
    counters, infos, acc = _run(kernel, _stack(packed), threads)
    m = _metrics(variants, valid, counters, infos, acc, first.p)
    return BatchResult(m, arrays, engine_label(kind, step))
