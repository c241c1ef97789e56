"""The compiled engine: the closed loop and its integrator in numba machine code.

Two pieces of compiled code run a scenario (:mod:`mtnftc.simulation.engines._kernels`):

* the *driver*, the same for every scenario: control law, adaptive laws, Runge-Kutta
  stage loop for any tableau (:mod:`mtnftc.simulation.engines._tableau`: ``RK45`` and ``DOP853``
  step for step as SciPy's, fixed-step ``RK4``, or any of them with a fixed ``dt``),
  segment restarts, checks, the funnel event, recording and the run metrics. It is
  compiled for the generic CPU when the package is built, carried by it and copied
  into the cache on first use (:mod:`mtnftc.simulation.engines._portable`);
* the *model* of the scenario's structure (plant, external-fault and reference
  expressions with their numbers lifted out), a small function compiled in about a
  second on first use and called by the driver through its address.

Like the reference engine, a run restarts at every segment boundary (switching
instant, actuator-fault time, external-fault time) and stops at the funnel edge as
an event located by Brent's method on the step's interpolant. It hands back the same
:class:`~mtnftc.simulation.engines._trajectory.Trajectory`, with the metrics already computed.
A run cannot be interrupted while inside compiled code; a Ctrl-C that arrives
meanwhile is raised as ``KeyboardInterrupt`` once the call returns (numba hands it
back wrapped in ``SystemError``: :func:`interrupt_of` unwraps it), never taken for a
failure of the engine (which would fall back to the reference engine and run again).
"""

from __future__ import annotations

import functools
import itertools
import threading
import time
import weakref
from dataclasses import dataclass

import numpy as np

from mtnftc.errors import SimulationError
from mtnftc.simulation.engines._kernels import LoadedModel, driver, load_model
from mtnftc.simulation.engines._layout import (
    BUFFER_STEPS,
    Counter,
    Info,
    Ipar,
    Opt,
    Seg,
    Status,
    message_for,
    metric_size,
)
from mtnftc.simulation.engines._packing import (
    Packed,
    method_arrays,
    pack,
    resolve_method,
    segment_rows,
)
from mtnftc.simulation.engines._tableau import METHODS, Tableau
from mtnftc.simulation.engines._tableau import tableau as resolve_tableau
from mtnftc.simulation.engines._trajectory import Piece, Trajectory
from mtnftc.simulation.engines.closed_loop import ClosedLoop
from mtnftc.system.switching import StateSwitching

__all__ = [
    "CompiledEngineUnavailable",
    "engine_label",
    "integrate_compiled",
    "interrupt_of",
    "load_compiled",
    "precompile",
]


class CompiledEngineUnavailable(SimulationError):
    """The compiled engine cannot run this scenario here (numba missing, codegen failed)."""


def interrupt_of(exc: BaseException) -> KeyboardInterrupt | None:
    """Return the Ctrl-C behind ``exc`` (its cause or context, at any depth), or None.

    A Ctrl-C that Python sees while a compiled function calls back into it (numba
    unpickles the driver's constants at the call) comes out of the call as a chain of
    ``SystemError`` ("returned a result with an exception set") ending in it.
    """
    seen: set[int] = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return exc
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return None


def load_compiled(scenario) -> LoadedModel:
    """Load the driver and ``scenario``'s model (or raise CompiledEngineUnavailable)."""
    try:
        driver()
        return load_model(scenario)
    except ImportError as exc:
        raise CompiledEngineUnavailable(f"numba is not available ({exc})") from exc
    except (SyntaxError, TypeError, ValueError, NotImplementedError) as exc:
        raise CompiledEngineUnavailable(f"could not generate the model: {exc}") from exc


def precompile(scenario) -> dict:
    """Compile (or load from the cache) what running ``scenario`` compiled needs.

    The driver comes with the package (compiled when it was built; else once, about
    2 minutes, in a process of its own), a scenario
    structure's model in about a second; both are cached on disk, so a later run, in
    this process or another, starts at once. Progress goes to the ``mtnftc`` logger.

    Returns
    -------
    dict
        ``compiled`` (whether anything had to be compiled), ``seconds`` (wall time of
        this call) and ``model`` (the model's cache entry name).

    Raises
    ------
    CompiledEngineUnavailable
        If numba is missing or the model cannot be generated.
    """
    from mtnftc.simulation.engines._kernels import is_compiled

    start = time.perf_counter()
    try:
        due = not is_compiled(scenario)
    except ImportError as exc:
        raise CompiledEngineUnavailable(f"numba is not available ({exc})") from exc
    loaded = load_compiled(scenario)
    return {"compiled": due, "seconds": time.perf_counter() - start, "model": loaded.name}


def engine_label(tab: Tableau, dt: float) -> str:
    """Return the engine name recorded in results."""
    if dt == 0.0:
        return f"compiled ({tab.name})"
    return f"compiled ({tab.name}, fixed dt = {dt:g})"


@functools.cache
def _built_in_arrays(name: str) -> tuple:
    return method_arrays(resolve_tableau(name))


def _method_arrays(tab: Tableau) -> tuple:
    """Return the tableau as the driver's arrays (a built-in method's made once)."""
    if tab.name in METHODS and resolve_tableau(tab.name) is tab:
        return _built_in_arrays(tab.name)
    return method_arrays(tab)


def run_packed(packed: Packed, tab: Tableau, address: int) -> tuple:
    """Run the driver once; return ``(record, metrics)``."""
    counters = np.zeros(len(Counter), np.int64)
    info = np.zeros(len(Info))
    n = int(packed.ipar[Ipar.N])
    metrics = np.zeros(metric_size(packed.act.shape[1], packed.windows.size, n))
    p = packed
    steps = BUFFER_STEPS
    dt = float(p.opt[Opt.DT])
    if dt > 0.0:  # fixed steps: their number is known, no run is repeated for a full buffer
        lengths = p.segs[:, Seg.END] - p.segs[:, Seg.START]
        steps = int(np.sum(np.maximum(1, np.ceil(lengths / dt - 1e-9)))) + 2
    try:
        rec = driver().module.run_one(
            p.y0,
            p.fpar,
            p.gains,
            p.ipar,
            p.segs,
            p.nseg,
            p.act,
            p.mpar,
            p.opt,
            p.windows,
            *_method_arrays(tab),
            address,
            counters,
            info,
            metrics,
            steps,
        )
    except Exception as exc:  # numba typing errors and the like: a bug, said plainly
        interrupt = interrupt_of(exc)
        if interrupt is not None:  # a Ctrl-C during the call: not a failure of the engine
            raise interrupt.with_traceback(None) from None
        raise CompiledEngineUnavailable(f"the compiled driver failed: {exc}") from exc
    return rec, metrics


def _trajectory(loop: ClosedLoop, segments: list, rec: tuple, label: str) -> Trajectory:
    step_buf, step_seg, out_buf, out_seg, counters, info = rec
    traj = Trajectory(engine=label)
    traj.n_steps = int(counters[Counter.STEPS])
    traj.n_rejected, traj.n_rhs = int(counters[Counter.REJECTED]), int(counters[Counter.RHS])
    n_out, n_stored = int(counters[Counter.OUT]), int(counters[Counter.STORED])
    steps = step_buf[:n_stored]
    traj.step_t = steps[:, 0]
    traj.step_y = steps[:, 1:]
    traj.step_segment = step_seg[:n_stored]
    points, owner = out_buf[:n_out], out_seg[:n_out]
    # Runs of equal segment index, as slices (fancy indexing per piece costs more). With a
    # time-driven signal the rows come in order: their runs' ends are a binary search away.
    if isinstance(loop.scenario.switching, StateSwitching):
        bounds = [0, *(np.flatnonzero(np.diff(owner)) + 1).tolist(), n_out] if n_out else []
    else:
        bounds = np.searchsorted(owner, np.arange(len(segments) + 1)).tolist()
    for lo, hi in itertools.pairwise(bounds):
        if hi > lo:
            block = points[lo:hi]
            traj.pieces.append(Piece(segments[int(owner[lo])], block[:, 0], block[:, 1:].T))
    traj.t_end = float(info[Info.T_END])
    code = int(counters[Counter.STATUS])
    if code != Status.COMPLETED:
        opts, t = loop.scenario.simulation, float(info[Info.EVENT])
        bad = int(info[Info.BAD_SIGNAL])
        # the state that went non-finite, or at a segment's start its derivative
        signal = "" if bad < 0 else loop.state_names[bad]
        if signal and code == Status.NONFINITE_START:
            signal = f"d{signal}/dt"
        switches = getattr(loop.scenario.switching, "max_switches", 0)
        inner = int(info[Info.INNER_STEP])
        status, message = message_for(
            code,
            t=t,
            bound=opts.divergence_bound,
            max_steps=opts.max_steps,
            signal=signal,
            switches=switches,
            inner=inner,
        )
        event = {"time": t, "signal": signal} if signal else {"time": t}
        if inner:
            event["inner_funnel"] = inner
        traj.stop(status, message, **event)
    return traj


@dataclass(frozen=True)
class _Prepared:
    """What running a scenario needs besides the run: method, model, segments, arrays."""

    tab: Tableau
    step: float
    address: int
    rows: list
    packed: Packed
    label: str


# Prepared scenarios by identity (a Scenario is frozen: its segments and arrays cannot
# change), dropped with the scenario; a warm run of the same Scenario reuses them.
_PREPARED: dict[int, tuple] = {}
_PREPARED_KEPT = 64
_PREPARED_LOCK = threading.Lock()


def _prepare(loop: ClosedLoop) -> _Prepared:
    """Return the method, model, segments and packed arrays of ``loop``'s scenario."""
    sc = loop.scenario
    key = id(sc)
    entry = _PREPARED.get(key)
    if entry is not None and entry[0]() is sc:
        return entry[1]
    tab, step = resolve_method(sc)
    loaded = load_compiled(sc)
    segments = loop.segments()
    packed = pack(sc, tab, step, loaded.model, segments, loop)
    rows = segment_rows(loop, segments)
    prep = _Prepared(tab, step, loaded.address, rows, packed, engine_label(tab, step))
    with _PREPARED_LOCK:
        if len(_PREPARED) >= _PREPARED_KEPT:
            _PREPARED.pop(next(iter(_PREPARED)))
        _PREPARED[key] = (weakref.ref(sc, lambda _, key=key: _PREPARED.pop(key, None)), prep)
    return prep


def integrate_compiled(loop: ClosedLoop) -> Trajectory:
    """Integrate the closed loop with the compiled engine.

    The method is ``simulation.method`` (``RK45``, ``DOP853`` or ``RK4``), with fixed
    steps if ``simulation.dt`` is set.

    Parameters
    ----------
    loop
        The numerical closed loop.

    Returns
    -------
    Trajectory
        With ``metrics`` (the driver's metrics array). Never raises on a numerical
        failure: the status says how the run ended.

    Raises
    ------
    ScenarioError
        For a method the compiled engine does not have.
    CompiledEngineUnavailable
        If the compiled code cannot be built or run here.
    """
    prep = _prepare(loop)
    rec, metrics = run_packed(prep.packed, prep.tab, prep.address)
    traj = _trajectory(loop, prep.rows, rec, prep.label)
    traj.metrics = metrics
    return traj
