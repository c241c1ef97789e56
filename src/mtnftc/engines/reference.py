"""The reference engine: SciPy's step-by-step solvers with a NumPy right-hand side.

It is the accuracy oracle of mtnftc. The integration restarts at every breakpoint
(switching instant, fault time), so no step straddles a discontinuity: the mode in
force on a step is the one of its open interval. Each accepted step is checked for
non-finite values, blow-up and the funnel; leaving the funnel is a terminal event
located on the step's dense output.
"""

from __future__ import annotations

import numpy as np
import scipy.integrate as si
from scipy.optimize import brentq

from ..closed_loop import ClosedLoop, Segment
from ..scenario import SimulationOptions
from ._trajectory import FUNNEL_EVENT_MARGIN, Piece, Trajectory

__all__ = ["integrate_reference", "output_grid"]


def output_grid(t_final: float, dt: float) -> np.ndarray:
    """Return the output times ``0, dt, 2 dt, ..., t_final``."""
    count = max(1, round(t_final / dt))
    return np.linspace(0.0, t_final, count + 1)


class _SegmentRun:
    """Integrate one segment, filling the trajectory."""

    def __init__(self, loop: ClosedLoop, opts: SimulationOptions, traj: Trajectory, index: int):
        self.loop, self.opts, self.traj, self.index = loop, opts, traj, index
        self.accepted = 0

    def margin(self, t: float, y: np.ndarray) -> float:
        funnel = self.loop.scenario.funnel
        gamma = y[0] - float(self.loop.scenario.reference.evaluate(t))
        value = float(funnel.margin(gamma, t))
        return value if np.isfinite(value) else -1.0

    def run(self, seg: Segment, y0: np.ndarray, grid: np.ndarray) -> np.ndarray | None:
        opts, traj = self.opts, self.traj
        solver_cls = getattr(si, opts.method)
        fun = lambda t, y: self.loop.rhs(t, y, seg)  # noqa: E731
        with np.errstate(all="ignore"):
            solver = solver_cls(
                fun, seg.start, y0, seg.end, rtol=opts.rtol, atol=opts.atol, max_step=opts.max_step
            )
        out_t, out_y = [seg.start], [y0]
        inner = grid[(grid > seg.start) & (grid < seg.end)]
        ok = True
        try:
            ok = self._steps(solver, inner, out_t, out_y)
        except KeyboardInterrupt:
            traj.stop("interrupted", f"interrupted by the user at t = {out_t[-1]:.6g}")
            ok = False
        finally:
            traj.n_rhs += int(solver.nfev)
            traj.n_rejected += _rejected_steps(solver, self.accepted)
            traj.pieces.append(Piece(seg, np.asarray(out_t), np.column_stack(out_y)))
            traj.t_end = out_t[-1]
        return out_y[-1] if ok else None

    def _steps(self, solver, inner, out_t, out_y) -> bool:
        traj = self.traj
        while solver.status == "running":
            t_old = solver.t
            with np.errstate(all="ignore"):
                message = solver.step()
            if solver.status == "failed":
                return self._failed(message, out_t, out_y)
            t_new, y_new = solver.t, solver.y.copy()
            traj.n_steps += 1
            self.accepted += 1
            if not np.all(np.isfinite(y_new)):
                traj.stop("diverged", f"non-finite state at t = {t_new:.6g}", time=t_new)
                return False
            dense = solver.dense_output()
            if self.margin(t_new, y_new) <= FUNNEL_EVENT_MARGIN:
                t_ev = self._locate(dense, t_old, t_new)
                self._grid(dense, inner, t_old, t_ev, out_t, out_y)
                y_ev = dense(t_ev)
                out_t.append(t_ev)
                out_y.append(y_ev)
                self._record(t_ev, y_ev)
                traj.stop(
                    "funnel_violated",
                    f"the tracking error reached the funnel edge at t = {t_ev:.6g}",
                    time=t_ev,
                )
                return False
            self._grid(dense, inner, t_old, t_new, out_t, out_y)
            self._record(t_new, y_new)
            stop = self._limits(t_new, y_new)
            if stop or solver.status == "finished":
                out_t.append(t_new)
                out_y.append(y_new)
            if stop:
                return False
        return True

    def _limits(self, t: float, y: np.ndarray) -> bool:
        traj, opts = self.traj, self.opts
        if np.max(np.abs(y)) > opts.divergence_bound:
            message = f"|state| exceeded {opts.divergence_bound:g} at t = {t:.6g}"
            traj.stop("diverged", message, time=t)
            return True
        if traj.n_steps >= opts.max_steps:
            message = f"more than max_steps = {opts.max_steps} steps at t = {t:.6g}"
            traj.stop("solver_failed", message, time=t)
            return True
        return False

    def _failed(self, message, out_t, out_y) -> bool:
        t, y = out_t[-1], out_y[-1]
        if self.traj.step_t:
            t, y = self.traj.step_t[-1], self.traj.step_y[-1]
        if self.margin(t, y) < 1e-6:
            self.traj.stop(
                "funnel_violated",
                f"the tracking error reached the funnel edge at t = {t:.6g} "
                f"(the integrator could not go on inside it: {message})",
                time=t,
            )
        else:
            self.traj.stop("solver_failed", f"{message} at t = {t:.6g}", time=t)
        return False

    def _record(self, t: float, y: np.ndarray) -> None:
        self.traj.step_t.append(t)
        self.traj.step_y.append(y)
        self.traj.step_segment.append(self.index)

    def _locate(self, dense, t_old: float, t_new: float) -> float:
        f = lambda t: self.margin(t, dense(t)) - FUNNEL_EVENT_MARGIN  # noqa: E731
        if f(t_old) <= 0.0:
            return t_old
        return float(brentq(f, t_old, t_new, xtol=1e-14, rtol=4 * np.finfo(float).eps))

    @staticmethod
    def _grid(dense, inner, t_old, t_new, out_t, out_y) -> None:
        sel = inner[(inner > t_old) & (inner <= t_new)]
        if sel.size:
            ys = dense(sel)
            out_t.extend(sel.tolist())
            out_y.extend(ys.T)


def _rejected_steps(solver, accepted: int) -> int:
    """Return the rejected steps of an explicit RK45/RK23 solver (0 where SciPy hides them)."""
    if type(solver) not in (si.RK45, si.RK23):
        return 0
    # One evaluation for f(t0), one for the initial step, n_stages per attempt (FSAL).
    attempts = max(0, (int(solver.nfev) - 2) // solver.n_stages)
    return max(0, attempts - accepted)


def integrate_reference(loop: ClosedLoop) -> Trajectory:
    """Integrate the closed loop with SciPy, segment by segment.

    Parameters
    ----------
    loop
        The numerical closed loop.

    Returns
    -------
    Trajectory
        Never raises on a numerical failure: the status says how the run ended.
    """
    opts = loop.scenario.simulation
    traj = Trajectory(engine=f"reference ({opts.method})")
    grid = output_grid(opts.t_final, opts.output_dt)
    y = loop.initial_state()
    for index, seg in enumerate(loop.segments()):
        y = _SegmentRun(loop, opts, traj, index).run(seg, y, grid)
        if y is None:
            break
    return traj
