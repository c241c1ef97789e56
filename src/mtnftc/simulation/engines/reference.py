"""The reference engine: SciPy's step-by-step solvers with a NumPy right-hand side.

It is the accuracy oracle of mtnftc. The integration restarts at every breakpoint
(switching instant, fault time), so no step straddles a discontinuity: the mode in
force on a step is the one of its open interval. Each accepted step is checked for
non-finite values, blow-up and the funnel; leaving the funnel is a terminal event
located on the step's dense output.

Sampled (``implementation.sample_time``), each segment is cut at the sample instants
and each piece integrated by a fresh SciPy solver, the controller's update between
them (:meth:`~.closed_loop.ClosedLoop.sample`); the first piece of a segment
selects its first step as SciPy does, a later one starts with the step the solver
had (``first_step``), as the compiled engine does. With state-dependent switching the
pieces watch the region too: a switch between two samples ends the piece, and the
next one (a fresh solver) drives the new mode's plant with the held command until
the next sample.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import scipy.integrate as si
from scipy.optimize import brentq

from mtnftc.errors import ScenarioError
from mtnftc.scenario.core import SimulationOptions
from mtnftc.simulation.engines._layout import (
    FUNNEL_EVENT_MARGIN,
    INNER_EDGE_CODES,
    STALL_MARGIN,
    Metric,
    Status,
    message_for,
)
from mtnftc.simulation.engines._trajectory import Piece, Trajectory
from mtnftc.simulation.engines.closed_loop import ClosedLoop, Segment
from mtnftc.simulation.engines.kernel.metrics import inner_edge, start_metrics
from mtnftc.simulation.engines.kernel.sampling import next_stop, sample_index, take_sample
from mtnftc.system.switching import StateSwitching

# The methods only the compiled engine has.
COMPILED_ONLY = ("RK4",)

__all__ = ["integrate_reference", "output_grid"]


def output_grid(t_final: float, dt: float) -> np.ndarray:
    """Return the output times ``0, dt, 2 dt, ..., t_final``."""
    count = max(1, round(t_final / dt))
    return np.linspace(0.0, t_final, count + 1)


class _SegmentRun:
    """Integrate one segment, filling the trajectory."""

    def __init__(
        self,
        loop: ClosedLoop,
        opts: SimulationOptions,
        traj: Trajectory,
        index: int,
        region: int | None = None,
    ):
        self.loop, self.opts, self.traj, self.index = loop, opts, traj, index
        self.accepted = 0
        self.solver = None
        self.dense_calls = 0
        self.prior_attempts = traj.n_steps + traj.n_rejected
        # State-dependent switching: the region in force (None: no switch is looked for),
        # and where the run switched: (t, the region it goes to).
        self.region = region
        self.switched: tuple[float, int] | None = None
        self.initial_evals = 2  # f(t0) and the initial step's probe
        self.last_piece = True  # a sampled segment's pieces before the last are not its end
        self.h_req, self.step_rejected = None, False

    def stay(self, y: np.ndarray) -> tuple[float, int]:
        """Return the switching's ``(e, q)`` at state ``y`` (:meth:`StateSwitching.stay`)."""
        return self.loop.scenario.switching.stay(self.loop.switch_values(y), self.region)

    def margin(self, t: float, y: np.ndarray) -> float:
        funnel = self.loop.scenario.funnel
        gamma = y[0] - float(self.loop.scenario.reference.evaluate(t))
        value = float(funnel.margin(gamma, t))
        return value if np.isfinite(value) else -1.0

    def stop(self, code: Status, t: float, signal: str = "") -> None:
        """End the run with status ``code`` at ``t`` (the compiled engine's messages).

        A failure with a PPC's inner error at its funnel's edge at the last step names
        that funnel (:func:`.kernel.metrics.inner_edge`, as the driver does).
        """
        opts = self.opts
        inner = 0
        if int(code) in INNER_EDGE_CODES and self.traj.step_t:
            ratios = self.loop.inner_ratios(
                np.asarray(self.traj.step_t[-1:]), np.asarray(self.traj.step_y[-1])[:, None]
            )
            inner = inner_edge(ratios, 0)
        status, message = message_for(
            code,
            t=t,
            bound=opts.divergence_bound,
            max_steps=opts.max_steps,
            signal=signal,
            inner=inner,
        )
        event = {"time": t, "signal": signal} if signal else {"time": t}
        if inner:
            event["inner_funnel"] = inner
        self.traj.stop(status, message, **event)

    def _bad_start(self, seg: Segment, y0: np.ndarray) -> bool:
        """Stop the run if the right-hand side is not finite at the segment's start."""
        with np.errstate(all="ignore"):
            f0 = self.loop.rhs(seg.start, y0, seg)
        bad = np.flatnonzero(~np.isfinite(f0))
        if not bad.size:
            return False  # not counted: the solver evaluates f(t0) itself
        self.traj.n_rhs += 1
        name = self.loop.state_names[int(bad[0])]
        self.stop(Status.NONFINITE_START, seg.start, f"d{name}/dt")
        self.traj.pieces.append(Piece(seg, np.array([seg.start]), y0.reshape(-1, 1)))
        self.traj.t_end = seg.start
        return True

    def run(self, seg: Segment, y0: np.ndarray, grid: np.ndarray) -> np.ndarray | None:
        opts, traj = self.opts, self.traj
        if self._bad_start(seg, y0):
            return None
        solver_cls = getattr(si, opts.method)
        fun = lambda t, y: self.loop.rhs(t, y, seg)  # noqa: E731
        with np.errstate(all="ignore"):
            solver = solver_cls(
                fun, seg.start, y0, seg.end, rtol=opts.rtol, atol=opts.atol, max_step=opts.max_step
            )
        self.solver = solver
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
            traj.n_rejected += self._rejected_now()
            traj.pieces.append(Piece(seg, np.asarray(out_t), np.column_stack(out_y)))
            traj.t_end = out_t[-1]
        return out_y[-1] if ok else None

    def _steps(self, solver, inner, out_t, out_y) -> bool:
        traj = self.traj
        while solver.status == "running":
            t_old = solver.t
            h_req, before = getattr(solver, "h_abs", None), solver.nfev
            with np.errstate(all="ignore"):
                message = solver.step()
            self.h_req = h_req  # the step carried over a sample instant (as the driver's)
            self.step_rejected = solver.nfev - before > getattr(solver, "n_stages", 0)
            if solver.status == "failed":
                return self._failed(message, out_t, out_y)
            t_new, y_new = solver.t, solver.y.copy()
            traj.n_steps += 1
            self.accepted += 1
            bad = np.flatnonzero(~np.isfinite(y_new))
            if bad.size:
                self.stop(Status.NONFINITE, t_new, self.loop.state_names[int(bad[0])])
                return False
            # The dense output only where something reads it (DOP853's costs 3 evaluations),
            # as solve_ivp does with t_eval, and as the compiled engine does.
            event = self.margin(t_new, y_new) <= FUNNEL_EVENT_MARGIN
            sel = inner[(inner > t_old) & (inner <= t_new)]
            dense = None
            if event or sel.size:
                dense = solver.dense_output()
                self.dense_calls += 1
            if event:
                t_ev = self._locate(dense, t_old, t_new)
                self._grid(dense, inner, t_old, t_ev, out_t, out_y)
                y_ev = dense(t_ev)
                out_t.append(t_ev)
                out_y.append(y_ev)
                self._record(t_ev, y_ev)
                self.stop(Status.FUNNEL, t_ev)
                return False
            if self.region is not None and self._switch(
                solver, t_old, t_new, y_new, inner, out_t, out_y
            ):
                return True
            if sel.size:
                self._grid(dense, inner, t_old, t_new, out_t, out_y)
            self._record(t_new, y_new)
            stop = self._limits(t_new, y_new)
            if stop or (solver.status == "finished" and self.last_piece):
                out_t.append(t_new)
                out_y.append(y_new)
            if stop:
                return False
        return True

    def _switch(self, solver, t_old, t_new, y_new, inner, out_t, out_y) -> bool:
        """End the piece where the state-dependent switching leaves its region, if it does.

        The switch is located as the funnel event is, by Brent's method on the step's
        interpolant of ``e`` (:meth:`stay`); the piece ends there and the run goes on in
        the new region's mode.
        """
        e_new, _ = self.stay(y_new)
        if not e_new <= 0.0:
            return False
        dense = solver.dense_output()
        self.dense_calls += 1
        f = lambda t: self.stay(dense(t))[0]  # noqa: E731
        t_sw = t_old if f(t_old) <= 0.0 else _brent(f, t_old, t_new)
        self._grid(dense, inner, t_old, t_sw, out_t, out_y)
        y_sw = dense(t_sw)
        out_t.append(t_sw)
        out_y.append(y_sw)
        self._record(t_sw, y_sw)
        self.switched = (t_sw, next_region(self.loop, y_sw, self.region))
        return True

    def _limits(self, t: float, y: np.ndarray) -> bool:
        opts = self.opts
        bounded = y[: self.loop.held_start]  # not the held commands nor the stuck values
        if np.max(np.abs(bounded)) > opts.divergence_bound:
            self.stop(Status.BOUND, t)
            return True
        attempts = self.prior_attempts + self.accepted + self._rejected_now()
        if attempts >= opts.max_steps:  # step attempts, rejected ones included
            self.stop(Status.MAX_STEPS, t)
            return True
        return False

    def _rejected_now(self) -> int:
        if self.solver is None:
            return 0
        return _rejected_steps(self.solver, self.accepted, self.dense_calls, self.initial_evals)

    def _failed(self, message, out_t, out_y) -> bool:
        t, y = out_t[-1], out_y[-1]
        if self.traj.step_t:
            t, y = self.traj.step_t[-1], self.traj.step_y[-1]
        if message != si.OdeSolver.TOO_SMALL_STEP:  # another solver's own failure
            self.traj.stop("solver_failed", f"{message} at t = {t:.6g}", time=t)
        elif self.margin(t, y) < STALL_MARGIN:
            self.stop(Status.FUNNEL_STALL, t)
        else:
            self.stop(Status.TOO_SMALL, t)
        return False

    def _record(self, t: float, y: np.ndarray) -> None:
        self.traj.step_t.append(t)
        self.traj.step_y.append(y)
        self.traj.step_segment.append(self.index)

    def _locate(self, dense, t_old: float, t_new: float) -> float:
        f = lambda t: self.margin(t, dense(t)) - FUNNEL_EVENT_MARGIN  # noqa: E731
        if f(t_old) <= 0.0:
            return t_old
        return _brent(f, t_old, t_new)

    @staticmethod
    def _grid(dense, inner, t_old, t_new, out_t, out_y) -> None:
        sel = inner[(inner > t_old) & (inner <= t_new)]
        if sel.size:
            ys = dense(sel)
            out_t.extend(sel.tolist())
            out_y.extend(ys.T)


class _Clock:
    """A sampled run's controller clock: its recent readings and its last sample's index.

    ``held`` folds the held commands at every sample (the driver's ``work[9]``).
    """

    def __init__(self, p: int) -> None:
        self.readings: dict = {}  # the run's recent measurements (a measurement delay)
        self.last = [-1]  # the index of the last sample taken (the driver's work[8])
        self.held = np.zeros(Metric.COUNT + 2 * p)
        start_metrics(self.held)


class _SampledSegmentRun(_SegmentRun):
    """Integrate one segment of a sampled run: a SciPy solver per sample interval.

    With ``region`` (state-dependent switching) each piece also watches the region and
    the run ends at a switch (``switched``), the held command kept.
    """

    def __init__(self, loop, opts, traj, index, clock: _Clock, region: int | None = None):
        super().__init__(loop, opts, traj, index, region)
        self.clock = clock
        self.readings = clock.readings

    def run(self, seg: Segment, y0: np.ndarray, grid: np.ndarray) -> np.ndarray | None:
        loop, traj = self.loop, self.traj
        T = loop.scenario.implementation.sample_time
        due = take_sample(seg.start, T, self.clock.last)  # once, if a switch just passed it
        y = loop.sample(seg.start, y0, seg, self.readings, self.clock.held) if due else y0
        out_t, out_y = [seg.start], [y]
        try:
            return self._pieces(seg, y, grid, T, out_t, out_y)
        except KeyboardInterrupt:
            traj.stop("interrupted", f"interrupted by the user at t = {out_t[-1]:.6g}")
            return None
        finally:
            traj.pieces.append(Piece(seg, np.asarray(out_t), np.column_stack(out_y)))
            traj.t_end = out_t[-1]

    def _pieces(self, seg, y, grid, T, out_t, out_y) -> np.ndarray | None:
        loop, opts, traj = self.loop, self.opts, self.traj
        t0, carry = seg.start, None
        while True:
            bad = np.flatnonzero(~np.isfinite(y))
            if bad.size:
                self.stop(Status.NONFINITE, t0, loop.state_names[int(bad[0])])
                return None
            stop = next_stop(t0, seg.end, T)
            held = loop.held_input(t0, y, seg) if loop.held_constant(seg) else None
            fun = lambda t, x, held=held: loop.held_rhs(t, x, seg, held)  # noqa: E731
            with np.errstate(all="ignore"):
                bad = np.flatnonzero(~np.isfinite(fun(t0, y)))
            if bad.size:
                traj.n_rhs += 1
                self.stop(Status.NONFINITE_START, t0, f"d{loop.state_names[int(bad[0])]}/dt")
                return None
            first = None if carry is None else min(carry, stop - t0)
            solver = getattr(si, opts.method)(
                fun,
                t0,
                y,
                stop,
                rtol=opts.rtol,
                atol=opts.atol,
                max_step=opts.max_step,
                first_step=first,
            )
            self.solver, self.accepted, self.dense_calls = solver, 0, 0
            self.prior_attempts = traj.n_steps + traj.n_rejected
            self.initial_evals = 2 if first is None else 1
            self.last_piece = stop >= seg.end
            inner = grid[(grid > t0) & (grid < stop)]
            try:
                ok = self._steps(solver, inner, out_t, out_y)
            finally:
                traj.n_rhs += int(solver.nfev)
                traj.n_rejected += self._rejected_now()
                self.solver = None
            if not ok:
                return None
            if self.switched is not None:  # the switch's state: the held command kept
                return out_y[-1]
            if self.last_piece:
                return solver.y.copy()
            carry = getattr(solver, "h_abs", None)
            if carry is not None and not self.step_rejected:
                carry = max(carry, self.h_req)  # the step asked for was fine
            self.clock.last[0] = sample_index(stop, T)
            y = loop.sample(stop, solver.y.copy(), seg, self.readings, self.clock.held)
            for tg in grid[grid == stop]:  # a grid point at the sample: after the jump
                out_t.append(float(tg))
                out_y.append(y)
            t0 = stop


def _brent(f, t_old: float, t_new: float) -> float:
    """Return the root of ``f`` in ``[t_old, t_new]`` (``f(t_old) > 0 >= f(t_new)``)."""
    if f(t_new) >= 0.0:  # the interpolant ends a hair above zero: the step's end
        return t_new
    return float(brentq(f, t_old, t_new, xtol=1e-14, rtol=4 * np.finfo(float).eps))


def next_region(loop: ClosedLoop, y: np.ndarray, region: int) -> int:
    """Return the region a switch from ``region`` goes to at state ``y``."""
    return loop.scenario.switching.next_region(loop.switch_values(y), region)


def _rejected_steps(solver, accepted: int, dense_calls: int, initial: int = 2) -> int:
    """Return the rejected steps of an explicit Runge-Kutta solver (0 where SciPy hides them).

    ``initial`` evaluations precede the steps: f(t0) and the initial step's probe (2), or
    f(t0) only when the solver was given its first step (1).
    """
    extra = {si.RK45: 0, si.RK23: 0, si.DOP853: 3}.get(type(solver))
    if extra is None:
        return 0
    # f(t0) (and the initial step), n_stages per attempt (FSAL), DOP853's dense output.
    attempts = max(0, (int(solver.nfev) - initial - extra * dense_calls) // solver.n_stages)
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

    Raises
    ------
    ScenarioError
        For a method only the compiled engine has (``RK4``, a fixed ``dt``).
    """
    opts = loop.scenario.simulation
    if opts.method in COMPILED_ONLY:
        raise ScenarioError(
            f"the reference engine has no {opts.method}: use the compiled engine or one of "
            "SciPy's methods",
            key="simulation.method",
        )
    if opts.dt is not None:
        raise ScenarioError(
            "the reference engine takes adaptive steps only (SciPy's solvers): leave "
            "simulation.dt unset or use the compiled engine",
            key="simulation.dt",
        )
    traj = Trajectory(engine=f"reference ({opts.method})")
    grid = output_grid(opts.t_final, opts.output_dt)
    y = loop.initial_state()
    clock = _Clock(loop.p) if loop.sampled else None
    traj.held = None if clock is None else clock.held
    switching = None
    if isinstance(loop.scenario.switching, StateSwitching):
        switching = _Switching(loop, clock)
    before = None
    for index, seg in enumerate(loop.segments()):
        if before is not None and loop.stuck_count:  # stuck faults take v_j(t^-)
            if switching is not None:  # the pieces run in the region's mode
                mode = loop.region_mode(switching.region)
                before, seg = loop.with_mode(before, mode), loop.with_mode(seg, mode)
            y = loop.capture(seg.start, y, before, seg)
        before = seg
        if switching is not None:
            y = switching.run(seg, index, y, opts, traj, grid)
        elif clock is not None:
            y = _SampledSegmentRun(loop, opts, traj, index, clock).run(seg, y, grid)
        else:
            y = _SegmentRun(loop, opts, traj, index).run(seg, y, grid)
        if y is None:
            break
    return traj


class _Switching:
    """State-dependent switching in the reference engine: sub-pieces between switches.

    Sampled (``clock``), each sub-piece is a :class:`_SampledSegmentRun` sharing the
    run's clock: the plant switches at the located instant, the controller learns the
    new mode at its next sample.
    """

    def __init__(self, loop: ClosedLoop, clock: _Clock | None = None):
        self.loop, self.clock = loop, clock
        self.sw = loop.scenario.switching
        self.region = loop.initial_region()
        self.count = 0
        self.last = -np.inf  # the last switch's time (for min_dwell)

    def run(self, seg: Segment, index: int, y, opts, traj, grid) -> np.ndarray | None:
        """Integrate time segment ``seg`` from ``y`` through its switches; ``None``: stopped."""
        loop, t = self.loop, seg.start
        while True:
            sub = loop.with_mode(seg, loop.region_mode(self.region), start=t)
            free = self.last + self.sw.min_dwell
            if free > t:  # within the dwell time: no switch before `free`
                stop = min(free, seg.end)
                part = replace(sub, end=stop)
                y = self._piece(opts, traj, index).run(part, y, grid)
                if y is None or stop >= seg.end:
                    return y
                t = stop
                run = self._piece(opts, traj, index, self.region)
                if run.stay(y)[0] <= 0.0:  # met during the dwell time: switch at its end
                    if not self._switch(t, next_region(loop, y, self.region), opts, traj):
                        return None
                continue
            run = self._piece(opts, traj, index, self.region)
            y = run.run(sub, y, grid)
            if y is None or run.switched is None:
                return y
            t, region = run.switched
            if not self._switch(t, region, opts, traj):
                return None

    def _piece(self, opts, traj, index: int, region: int | None = None) -> _SegmentRun:
        """Return the run of one sub-piece (watching ``region`` if given)."""
        if self.clock is None:
            return _SegmentRun(self.loop, opts, traj, index, region)
        return _SampledSegmentRun(self.loop, opts, traj, index, self.clock, region)

    def _switch(self, t: float, region: int, opts, traj) -> bool:
        """Switch to ``region`` at ``t``; False (the run stops as zeno) past max_switches."""
        self.count += 1
        if self.count > self.sw.max_switches:
            status, message = message_for(
                Status.ZENO,
                t=t,
                bound=opts.divergence_bound,
                max_steps=opts.max_steps,
                switches=self.sw.max_switches,
            )
            traj.stop(status, message, time=t)
            return False
        self.region, self.last = region, t
        return True
