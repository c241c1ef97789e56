"""Metrics and the paper's claims, as pure functions of a :class:`SimulationResult`."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .result import SimulationResult

__all__ = ["claims", "compute_metrics"]

_TRANSFORM_TERMS = ("xi", "zeta", "eta", "margin")
FAULT_WINDOW = 10.0  # seconds after a fault over which the peak error is reported


def _trapezoid(y: np.ndarray, t: np.ndarray) -> float:
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t))) if t.size > 1 else 0.0


def settle_time(result: SimulationResult) -> float:
    """Return the time after which steady-state metrics are taken."""
    opt = result.scenario.simulation.settle_time
    return result.scenario.funnel.settle_time() if opt is None else opt


def fault_times(result: SimulationResult) -> list[float]:
    """Return the actuator and external fault times that fall inside the horizon."""
    sc = result.scenario
    times = set(sc.actuators.times)
    if sc.plant.external_fault is not None:
        times.add(sc.plant.external_fault.time)
    return sorted(t for t in times if t < sc.simulation.t_final)


def _max_abs(values: np.ndarray) -> float:
    return float(np.max(np.abs(values))) if values.size else float("nan")


def compute_metrics(result: SimulationResult) -> dict:
    """Return the metrics of a run (JSON-ready).

    ``min_funnel_margin`` is the smallest distance to the nearer funnel edge over
    the funnel width, over the output grid and every accepted integrator step.
    """
    sc, t = result.scenario, result.t
    gamma = result["gamma"]
    margins = np.concatenate([result["margin"], result.step_margin])
    finite = bool(np.all(np.isfinite(margins)))
    settled = t >= settle_time(result)
    n, p = sc.n, sc.p
    states = np.stack([result[f"x{i}"] for i in range(1, n + 1)])
    estimates = np.stack([result[f"betahat_{i}"] for i in range(1, n + 1)] + [result["betahat"]])
    u = np.stack([result[f"u{j}"] for j in range(1, p + 1)])
    windows = {}
    for tf in fault_times(result):
        sel = (t >= tf) & (t <= tf + FAULT_WINDOW)
        if tf <= result.t_end and sel.any():
            windows[f"{tf:g}"] = _max_abs(gamma[sel])
    min_margin = float(np.min(margins)) if margins.size and finite else float("nan")
    return {
        "status": result.status,
        "message": result.message,
        "engine": result.engine,
        "t_end": result.t_end,
        "t_final": sc.simulation.t_final,
        "funnel_kept": bool(result.status != "funnel_violated" and finite and min_margin > 0),
        "min_funnel_margin": min_margin,
        "settle_time": settle_time(result),
        "rms_tracking_error": (
            float(np.sqrt(np.mean(gamma[settled] ** 2))) if settled.any() else float("nan")
        ),
        "max_abs_tracking_error": _max_abs(gamma[settled]),
        "max_abs_input": [_max_abs(row) for row in u],
        "max_abs_actuator_output": [_max_abs(result[f"v{j}"]) for j in range(1, p + 1)],
        "control_energy": _trapezoid(np.sum(u**2, axis=0), t),
        "max_abs_state": _max_abs(states),
        "max_betahat": float(np.max(estimates)) if estimates.size else float("nan"),
        "max_abs_tracking_error_after_fault": windows,
        "n_steps": result.n_steps,
        "n_rejected": result.n_rejected,
        "n_rhs": result.n_rhs,
        "event": result.event,
    }


def claims(result: SimulationResult) -> list[tuple[str, bool, str]]:
    """Check the paper's claims (Theorem 1) on a run.

    Returns
    -------
    list of (claim, held, detail)
    """
    m = result.metrics
    sc = result.scenario
    out = [
        (
            "error inside the funnel at every output point and integrator step",
            m["funnel_kept"],
            f"min margin {m['min_funnel_margin']:.3g} of the funnel width "
            f"over {m['n_steps']} steps",
        )
    ]
    # The transform's own terms (zeta, eta) grow without bound at the funnel edge by
    # design; boundedness is a claim about the closed loop's signals.
    names = [k for k in result.names if k not in _TRANSFORM_TERMS]
    signals = np.stack([np.asarray(result[name]) for name in names])
    bound = sc.simulation.divergence_bound
    finite = bool(np.all(np.isfinite(signals)))
    peak = float(np.max(np.abs(signals))) if finite else float("inf")
    out.append(
        (
            "every signal bounded",
            finite and peak < bound and result.status != "diverged",
            f"largest |signal| {peak:.3g} (bound {bound:g})",
        )
    )
    for tf in fault_times(result):
        reached = result.status == "completed" or result.t_end > tf + FAULT_WINDOW
        kept = m["funnel_kept"] or result.event.get("time", np.inf) > tf + FAULT_WINDOW
        peak_tf = m["max_abs_tracking_error_after_fault"].get(f"{tf:g}", float("nan"))
        out.append(
            (
                f"tracking through the fault at t = {tf:g} s",
                bool(reached and kept),
                f"max |gamma| {peak_tf:.3g} over the {FAULT_WINDOW:g} s after it",
            )
        )
    return out
