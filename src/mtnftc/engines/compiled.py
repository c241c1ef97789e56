"""The compiled engine: the whole closed loop and its integrator in numba machine code.

The plant, faults, funnel, MTN layer and controller of a scenario become one
compiled right-hand side (:mod:`mtnftc.engines._codegen_kernel` generates it from
the scenario's SymPy expressions and caches it on disk by a hash of the structure);
the integrator is compiled with it (:mod:`mtnftc.engines._kernel`):

``DOPRI5`` (default)
    Dormand-Prince 5(4) with SciPy RK45's error norm, initial step, step-size
    controller and 4th-order dense output, so ``rtol``/``atol`` mean what they mean
    in the reference engine and both engines take nearly the same steps.
``DOPRI5`` with ``dt``
    The same tableau with fixed steps (no error control).
``RK4`` with ``dt``
    Classic fixed-step Runge-Kutta 4 with a cubic Hermite interpolant.

Like the reference engine, it restarts at every segment boundary (switching
instant, actuator-fault time, external-fault time), checks each accepted step for
non-finite values, the divergence bound and ``max_steps``, and stops at the funnel
edge as an event located by Brent's method on the step's interpolant. Fixed steps
are the segment's length over ``ceil(length / dt)``, so every boundary is hit exactly.

It hands back the same :class:`~mtnftc.engines._trajectory.Trajectory` as the
reference engine, so results and metrics are shared. A run cannot be interrupted
while inside compiled code; it takes milliseconds.
"""

from __future__ import annotations

import itertools

import numpy as np

from ..closed_loop import ClosedLoop
from ..errors import SimulationError
from ._codegen_kernel import Kernel, kernel_for
from ._packing import (
    N_COUNTERS,
    N_INFO,
    N_METRICS,
    ST_FULL,
    STATUS_CODES,
    Packed,
    pack,
    resolve_method,
    table_of,
)
from ._trajectory import Piece, Trajectory

__all__ = ["CompiledEngineUnavailable", "engine_label", "integrate_compiled", "load_kernel"]


class CompiledEngineUnavailable(SimulationError):
    """The compiled engine cannot run this scenario here (numba missing, codegen failed)."""


def load_kernel(scenario) -> Kernel:
    """Return the kernel of ``scenario``'s structure (or raise CompiledEngineUnavailable)."""
    try:
        return kernel_for(scenario)
    except ImportError as exc:
        raise CompiledEngineUnavailable(f"numba is not available ({exc})") from exc
    except (OSError, SyntaxError, TypeError, ValueError, NotImplementedError) as exc:
        raise CompiledEngineUnavailable(f"could not generate the kernel: {exc}") from exc


def engine_label(method: str, dt: float) -> str:
    """Return the engine name recorded in results."""
    if method == "DOPRI5":
        return "compiled (DOPRI5)"
    return f"compiled ({method.replace('-fixed', '')}, fixed dt = {dt:g})"


def _buffers(packed: Packed, steps: int) -> tuple:
    dim = packed.y0.size
    outs = int(packed.opt[7]) + 2 * packed.segs.shape[0] + 4  # grid + both ends of each piece
    return (
        np.empty((steps, dim + 1)),
        np.empty(steps, np.int64),
        np.empty((outs, dim + 1)),
        np.empty(outs, np.int64),
        np.zeros(N_COUNTERS, np.int64),
        np.zeros(N_INFO),
        np.zeros(N_METRICS),
    )


def run_packed(kernel: Kernel, packed: Packed) -> tuple:
    """Run the kernel once, growing the step buffer until the run fits; return the record."""
    max_steps = int(packed.opt[3])
    steps = min(max_steps + 1, 16_384)
    while True:
        rec = _buffers(packed, steps)
        try:
            kernel.module.run_one(
                packed.y0,
                packed.fpar,
                packed.ipar,
                packed.segs,
                packed.segs.shape[0],
                packed.opt,
                rec,
            )
        except Exception as exc:  # numba typing errors and the like: a bug, said plainly
            raise CompiledEngineUnavailable(f"the compiled kernel failed: {exc}") from exc
        if rec[4][0] != ST_FULL:
            return rec
        steps = min(max_steps + 2, 4 * steps)


def _trajectory(segments: list, rec: tuple, label: str, opts) -> Trajectory:
    step_buf, step_seg, out_buf, out_seg, counters, info, _ = rec
    status_code, n_steps, n_rejected, n_rhs, n_out, n_stored = (int(c) for c in counters)
    traj = Trajectory(engine=label)
    traj.n_steps, traj.n_rejected, traj.n_rhs = n_steps, n_rejected, n_rhs
    steps = step_buf[:n_stored]
    traj.step_t = steps[:, 0].tolist()
    traj.step_y = list(steps[:, 1:])
    traj.step_segment = step_seg[:n_stored].tolist()
    points, owner = out_buf[:n_out], out_seg[:n_out]
    # Runs of equal segment index, as slices (fancy indexing per piece costs more).
    bounds = [0, *(np.flatnonzero(np.diff(owner)) + 1).tolist(), n_out] if n_out else []
    for lo, hi in itertools.pairwise(bounds):
        block = points[lo:hi]
        piece = Piece(segments[int(owner[lo])], block[:, 0].copy(), block[:, 1:].T.copy())
        traj.pieces.append(piece)
    traj.t_end = float(info[0])
    if status_code:
        status, template = STATUS_CODES[status_code]
        t = float(info[1])
        message = template.format(t=t, bound=opts.divergence_bound, max_steps=opts.max_steps)
        traj.stop(status, message, time=t)
    return traj


def integrate_compiled(
    loop: ClosedLoop, *, method: str | None = None, dt: float | None = None
) -> Trajectory:
    """Integrate the closed loop with the compiled engine.

    Parameters
    ----------
    loop
        The numerical closed loop (its scenario is what gets compiled).
    method
        ``"DOPRI5"`` or ``"RK4"``; ``None`` follows ``scenario.simulation.method``
        (``RK45`` maps to ``DOPRI5``).
    dt
        Fixed step; ``None`` (the default) for adaptive DOPRI5.

    Returns
    -------
    Trajectory
        Never raises on a numerical failure: the status says how the run ended.

    Raises
    ------
    ScenarioError
        For a method the compiled engine does not have.
    CompiledEngineUnavailable
        If the kernel cannot be built or run here.
    """
    sc = loop.scenario
    method, dt = resolve_method(sc, method, dt)
    kernel = load_kernel(sc)
    segments = loop.segments()
    rec = run_packed(kernel, pack(sc, method, dt, table_of(segments)))
    return _trajectory(segments, rec, engine_label(method, dt), sc.simulation)
