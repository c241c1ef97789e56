"""A scenario's numbers as the flat arrays the compiled kernel takes.

Everything here is a *number* of the run, never part of the compiled structure:
the funnel, the gains, the MTN basis kind, order and inputs, the initial state,
the per-segment table (mode, external fault on, h' and locked sum of the plant
and of the controller), the tolerances and the output grid. The array layouts are
documented in :mod:`mtnftc.engines._kernel`.

:func:`segment_table` is :meth:`mtnftc.closed_loop.ClosedLoop.segments` in array
form, so the segments of a run are derived in one place for both engines.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..closed_loop import ClosedLoop
from ..errors import ScenarioError
from ..scenario import Scenario
from ..taylor import BASES

__all__ = [
    "METHODS",
    "STATUS_CODES",
    "Packed",
    "pack",
    "resolve_method",
    "segment_table",
    "table_of",
]

METHODS = ("DOPRI5", "RK4")
# The kernel's status codes, as (Trajectory status, message template).
STATUS_CODES = {
    0: ("completed", "the run reached t_final"),
    1: ("funnel_violated", "the tracking error reached the funnel edge at t = {t:.6g}"),
    2: ("diverged", "non-finite state at t = {t:.6g}"),
    3: ("diverged", "|state| exceeded {bound:g} at t = {t:.6g}"),
    4: ("solver_failed", "more than max_steps = {max_steps} steps at t = {t:.6g}"),
    5: (
        "solver_failed",
        "Required step size is less than spacing between numbers. at t = {t:.6g}",
    ),
    6: (
        "funnel_violated",
        "the tracking error reached the funnel edge at t = {t:.6g} (the integrator could not"
        " go on inside it: Required step size is less than spacing between numbers.)",
    ),
}
ST_FULL = 7
N_COUNTERS, N_INFO, N_METRICS = 6, 2, 12
_CODES = {"DOPRI5": 0, "DOPRI5-fixed": 1, "RK4": 2}


def resolve_method(sc: Scenario, method: str | None, dt: float | None) -> tuple[str, float]:
    """Return the kernel method name (``DOPRI5``, ``DOPRI5-fixed``, ``RK4``) and its step.

    ``method=None`` follows the scenario: SciPy's ``RK45`` is the same Dormand-Prince
    pair, so it maps to ``DOPRI5``; any other SciPy method cannot be compiled.
    """
    if method is None:
        if sc.simulation.method != "RK45":
            raise ScenarioError(
                f"the compiled engine integrates with DOPRI5 (SciPy's RK45) or RK4, not "
                f"{sc.simulation.method}",
                key="simulation.method",
            )
        method = "DOPRI5"
    if method not in METHODS:
        raise ScenarioError(f"must be one of {', '.join(METHODS)}, got {method!r}", key="method")
    if dt is None:
        if method == "RK4":
            raise ScenarioError("fixed-step RK4 needs a step dt", key="dt")
        return "DOPRI5", 0.0
    if not np.isfinite(dt) or dt <= 0:
        raise ScenarioError(f"must be a positive number, got {dt!r}", key="dt")
    return ("RK4" if method == "RK4" else "DOPRI5-fixed"), float(dt)


def segment_table(sc: Scenario) -> np.ndarray:
    """Return the segment table of ``sc``: :meth:`ClosedLoop.segments` in array form.

    Columns: start, end, mode, external, h', locked sum, controller h', controller
    locked sum. (A :class:`ClosedLoop` generates its NumPy functions only on first use,
    so building one per batch variant costs only the segment look-up.)
    """
    return table_of(ClosedLoop(sc).segments())


@dataclass(frozen=True)
class Packed:
    """The run-time arrays of one scenario (one variant of a batch)."""

    y0: np.ndarray
    fpar: np.ndarray
    ipar: np.ndarray
    segs: np.ndarray
    opt: np.ndarray


def table_of(segments) -> np.ndarray:
    """Return the segment table of :class:`~mtnftc.closed_loop.Segment` objects."""
    return np.array(
        [
            (
                g.start,
                g.end,
                g.mode,
                float(g.external),
                g.h_prime,
                g.locked_sum,
                g.ctrl_h_prime,
                g.ctrl_locked_sum,
            )
            for g in segments
        ],
        dtype=float,
    ).reshape(-1, 8)


def pack(
    sc: Scenario, method: str = "DOPRI5", dt: float = 0.0, segs: np.ndarray | None = None
) -> Packed:
    """Return ``sc``'s numbers as kernel arrays, for a method of :func:`resolve_method`.

    ``segs`` is the segment table if the caller has it already (see :func:`table_of`).
    """
    c, f, o = sc.controller, sc.funnel, sc.simulation
    fpar = np.array(
        [
            f.xi_0,
            f.xi_inf,
            f.a,
            f.s_min,
            f.s_max,
            c.q_m,
            c.c_F,
            c.Lambda_F,
            0.5 * np.log(f.s_min / f.s_max),
            *c.mu,
            *c.c,
            *c.Lambda,
        ],
        dtype=float,
    )
    ipar = np.array(
        [
            BASES.index(c.basis.kind),
            c.basis.order,
            int(c.inputs.startswith("states")),
            int(c.inputs.endswith("+reference")),
        ],
        dtype=np.int64,
    )
    count = max(1, round(o.t_final / o.output_dt))  # as reference.output_grid
    settle = f.settle_time() if o.settle_time is None else o.settle_time
    opt = np.array(
        [
            o.rtol,
            o.atol,
            o.max_step,
            o.max_steps,
            o.divergence_bound,
            _CODES[method],
            dt,
            count,
            o.t_final,
            settle,
            float(np.sum(np.square(sc.actuators.rho))),
        ],
        dtype=float,
    )
    y0 = np.array([*sc.plant.x0, *c.betahat0, c.betahat_F0], dtype=float)
    return Packed(y0, fpar, ipar, segment_table(sc) if segs is None else segs, opt)
