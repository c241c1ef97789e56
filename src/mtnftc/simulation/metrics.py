"""Metrics and the paper's claims, as pure functions of a :class:`SimulationResult`."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from mtnftc.simulation.engines import _layout, _packing

if TYPE_CHECKING:
    from mtnftc.scenario.core import Scenario
    from mtnftc.simulation.result import SimulationResult

__all__ = [
    "AFTER_EXTERNAL_FAULT",
    "AFTER_FAULT",
    "METRIC_NAMES",
    "after_fault_columns",
    "assumption_1",
    "claims",
    "claims_heading",
    "compute_metrics",
    "metric_name",
    "metrics_dict",
    "step_info",
]

_TRANSFORM_TERMS = ("xi", "zeta", "eta", "margin")
PAPER_EXAMPLES = ("paper-example-1", "paper-example-2")
FAULT_WINDOW = _layout.FAULT_WINDOW  # seconds after a fault over which the peak error is reported


AFTER_FAULT = "max_abs_tracking_error_after_fault"
AFTER_EXTERNAL_FAULT = "max_abs_tracking_error_after_external_fault"

# The readable name and the unit of every metric a run, a batch or a study's table writes,
# by its key: a dotted key for the nested dicts of metrics.json (``step_info.output.Peak``),
# ``*`` for the part of a key that varies (a fault's time, an actuator's number, a
# signal's name), which the name shows where it has ``{}``. The paper's examples have no
# physical units: "y's unit" is whatever unit the model gives its output y (u's: its
# actuators' commands, x's: its states); a margin is a fraction of the funnel's width.
# The report (``mtnftc report``) reads its tables' names and units here; a test checks
# that every key a run, a batch and a sweep write has an entry.
METRIC_NAMES: dict[str, tuple[str, str]] = {
    "status": ("status", ""),
    "message": ("message", ""),
    "engine": ("engine (integrator)", ""),
    "t_end": ("end of the run", "s"),
    "t_final": ("horizon t_final", "s"),
    "funnel_kept": ("funnel kept", ""),
    "min_funnel_margin": ("min funnel margin", "of the funnel width"),
    "settle_time": ("funnel settled from (steady metrics after it)", "s"),
    "rms_tracking_error": ("rms tracking error, funnel settled", "y's unit"),
    "max_abs_tracking_error": ("max |tracking error|, funnel settled", "y's unit"),
    "max_abs_input": ("max |u_j| (commands, per actuator)", "u's unit"),
    "max_abs_input_*": ("max |u_{}| (command)", "u's unit"),
    "max_abs_actuator_output": ("max |v_j| (delivered, per actuator)", "u's unit"),
    "max_abs_actuator_output_*": ("max |v_{}| (delivered)", "u's unit"),
    "control_energy": ("control energy, integral of sum u_j^2", "u's unit^2 s"),
    "max_abs_state": ("max |x_i| (plant states)", "x's unit"),
    "max_betahat": ("max betahat (adaptive estimates)", ""),
    "min_inner_funnel_margin": ("min inner funnel margins (steps 2..n)", "of the funnel width"),
    AFTER_FAULT: ("max |tracking error| after each fault (none in the horizon)", "y's unit"),
    f"{AFTER_FAULT}.*": ("max |tracking error| after the fault at t = {} s", "y's unit"),
    f"{AFTER_FAULT}_*": ("max |tracking error| after actuator fault {}", "y's unit"),
    AFTER_EXTERNAL_FAULT: ("max |tracking error| after the external fault", "y's unit"),
    "fault_time": ("actuator fault times", "s"),
    "fault_time_*": ("time of actuator fault {}", "s"),
    "external_fault_time": ("time of the external fault", "s"),
    "n_steps": ("integrator steps accepted", ""),
    "n_rejected": ("integrator steps rejected", ""),
    "n_rhs": ("right-hand side evaluations", ""),
    "compute_time": ("compute time per variant", "s"),
    "event": ("stop event (none)", ""),
    "event_time": ("time of the stop event", "s"),
    "event.time": ("time of the stop event", "s"),
    "event.signal": ("signal that stopped the run", ""),
    "event.inner_funnel": ("inner funnel that was left", ""),
    "event.values": ("values at the last output point (none)", ""),
    "event.values.*": ("{} at the last output point", ""),
    "event.values_time": ("last output point before the stop", "s"),
    "step_info": ("step response (none)", ""),
    "step_info.tracking_error.SettlingTime": ("tracking error: settling time", "s"),
    "step_info.tracking_error.SettlingBand": ("tracking error: settling band", "y's unit"),
    "step_info.tracking_error.Overshoot": ("tracking error: overshoot", "%"),
    "step_info.tracking_error.Peak": ("tracking error: peak |gamma|", "y's unit"),
    "step_info.tracking_error.PeakTime": ("tracking error: time of the peak", "s"),
    "step_info.output.SettlingTime": ("output: settling time", "s"),
    "step_info.output.Overshoot": ("output: overshoot over max y_d", "%"),
    "step_info.output.Peak": ("output: peak |y|", "y's unit"),
    "step_info.output.PeakTime": ("output: time of the peak", "s"),
}


def metric_name(key: str) -> tuple[str, str] | None:
    """Return the readable name and the unit of a metric's key, or None if it has no entry.

    ``key`` is a :data:`METRIC_NAMES` key, or one with a varying last part in place of
    its ``*``: ``max_abs_tracking_error_after_fault.8`` is "max |tracking error| after
    the fault at t = 8 s", ``max_abs_input_2`` "max |u_2| (command)".
    """
    if key in METRIC_NAMES:
        return METRIC_NAMES[key]
    for sep in (".", "_"):
        stem, _, last = key.rpartition(sep)
        entry = METRIC_NAMES.get(f"{stem}{sep}*") if stem else None
        if entry is not None and (sep == "." or last.isdigit()):
            return entry[0].replace("{}", last), entry[1]
    return None


def after_fault_columns(
    windows, fault_time: np.ndarray, external_fault_time: np.ndarray | None = None
) -> dict[str, np.ndarray]:
    """Return the peak errors after the faults as flat columns, one per fault, by its index.

    The one flattening of :data:`AFTER_FAULT` (a dict per variant, by fault time as
    ``f"{time:g}"``, the times inside the horizon only) into columns: the batch's
    ``to_pandas`` and ``to_xarray``, the sweep's table and the tune's metrics read it.
    ``windows`` holds one such dict per variant (or None); ``fault_time`` the variants' actuator
    fault times, one column per ``[[actuators.faults]]`` in order (NaN: no such fault);
    ``external_fault_time`` the external fault's, if one has one (NaN: none).

    Returns ``max_abs_tracking_error_after_fault_1`` ... (one per column of
    ``fault_time``) and, with ``external_fault_time``,
    ``max_abs_tracking_error_after_external_fault``; NaN where a variant has no window
    at that time (a fault at or after ``t_final``, a variant that did not run).
    """
    windows = [w if isinstance(w, dict) else {} for w in windows]  # None: a part not run
    times = np.asarray(fault_time, dtype=float).reshape(len(windows), -1)
    out = {}
    columns = [(f"{AFTER_FAULT}_{k + 1}", times[:, k]) for k in range(times.shape[1])]
    if external_fault_time is not None:
        columns.append((AFTER_EXTERNAL_FAULT, np.asarray(external_fault_time, dtype=float)))
    for name, at in columns:
        out[name] = np.array(
            [
                w.get(f"{t:g}", math.nan) if math.isfinite(t) else math.nan
                for w, t in zip(windows, at.tolist(), strict=True)
            ],
            dtype=float,
        )
    return out


def settle_time(result: SimulationResult) -> float:
    """Return the time after which steady-state metrics are taken."""
    return _packing.settle_time(result.scenario)


def fault_times(result: SimulationResult) -> list[float]:
    """Return the actuator and external fault times that fall inside the horizon."""
    return _packing.windows_of(result.scenario)


def _finite_or_nan(value: float) -> float:
    return float(value) if value != -math.inf else math.nan  # -inf: no point at all


def metrics_dict(
    acc: np.ndarray, sc: Scenario, *, status: str, message: str, engine: str, t_end: float, counts
) -> dict:
    """Return the named metrics of a folded run (``acc``: layout :class:`~._layout.Metric`).

    ``counts`` is ``(n_steps, n_rejected, n_rhs)``.
    ``min_funnel_margin`` is the smallest distance to the nearer funnel edge over the
    funnel width, over the output points and every accepted integrator step; NaN if
    any of them is not finite. The PPC baseline adds ``min_inner_funnel_margin``, the
    same for each of its inner funnels ``|e_i| < rho_i`` (steps 2..n), NaN once one is
    not finite. A sampled run's ``max_abs_input`` and ``control_energy`` are those of
    the held commands at its samples (``max_abs_actuator_output`` at its samples and
    points).
    """
    M, p = _layout.Metric, sc.p
    finite = acc[M.NONFINITE] == 0.0 and math.isfinite(acc[M.MIN_MARGIN])
    margin = float(acc[M.MIN_MARGIN]) if finite else math.nan
    settled = acc[M.SETTLED]
    windows = {}
    for w, tf in enumerate(_packing.windows_of(sc)):
        value = acc[M.COUNT + 2 * p + (sc.n - 1) + w]
        if value != -math.inf:
            windows[f"{tf:g}"] = float(value)
    out = {
        "status": status,
        "message": message,
        "engine": engine,
        "t_end": float(t_end),
        "t_final": sc.simulation.t_final,
        "funnel_kept": bool(status != "funnel_violated" and finite and margin > 0),
        "min_funnel_margin": margin,
        "settle_time": _packing.settle_time(sc),
        "rms_tracking_error": (math.sqrt(acc[M.SUM_G2] / settled) if settled > 0 else math.nan),
        "max_abs_tracking_error": _finite_or_nan(acc[M.MAX_G]),
        "max_abs_input": [_finite_or_nan(acc[M.COUNT + j]) for j in range(p)],
        "max_abs_actuator_output": [_finite_or_nan(acc[M.COUNT + p + j]) for j in range(p)],
        "control_energy": float(acc[M.ENERGY]),
        "max_abs_state": _finite_or_nan(acc[M.MAX_X]),
        "max_betahat": _finite_or_nan(acc[M.MAX_B]),
        "max_abs_tracking_error_after_fault": windows,
        "n_steps": int(counts[0]),
        "n_rejected": int(counts[1]),
        "n_rhs": int(counts[2]),
    }
    if sc.controller.inner_funnels():
        inner = [float(acc[M.COUNT + 2 * p + i]) for i in range(sc.controller.inner_funnels())]
        out["min_inner_funnel_margin"] = [x if math.isfinite(x) else math.nan for x in inner]
    return out


def fold_signals(result: SimulationResult, held: np.ndarray | None = None) -> np.ndarray:
    """Fold a result's NumPy series with the driver's rule set (:mod:`.kernel.metrics`).

    ``held``: a sampled run's held commands folded at its samples (``fold_sample``, the
    reference engine's ``Trajectory.held``); without it the commands are read on the
    output points.
    """
    sc = result.scenario
    n, p = sc.n, sc.p
    t = np.ascontiguousarray(result.t)
    states = [result[f"x{i}"] for i in range(1, n + 1)]
    estimates = sc.controller.state_names()[: sc.controller.estimate_count()]
    states += [result[name] for name in estimates]  # (the baselines have none)
    u = np.stack([result[f"u{j}"] for j in range(1, p + 1)])
    v = np.stack([result[f"v{j}"] for j in range(1, p + 1)])
    windows = np.array(_packing.windows_of(sc), dtype=float)
    acc = np.zeros(_layout.metric_size(p, windows.size, n))
    inner = np.empty((0, t.size))
    if sc.controller.inner_funnels():  # e_i / rho_i, as the driver's ppc_ratios
        with np.errstate(all="ignore"):
            inner = np.stack([result[f"e{i}"] / result[f"rho{i}"] for i in range(2, n + 1)])
    if held is None:  # no sample folded: a continuous run
        held = np.zeros(_layout.Metric.COUNT + 2 * p)
    _fold()(
        t,
        np.ascontiguousarray(result["gamma"]),
        np.ascontiguousarray(result["margin"]),
        np.ascontiguousarray(u),
        np.ascontiguousarray(v),
        np.ascontiguousarray(states),
        np.ascontiguousarray(result.step_margin, dtype=float),
        np.ascontiguousarray(inner, dtype=float),
        np.ascontiguousarray(result.step_inner, dtype=float),
        held,
        n,
        _packing.settle_time(sc),
        windows,
        result.t_end,
        acc,
    )
    return acc


def _fold():
    """Return the compiled fold of the driver if numba is there, else the same code in Python."""
    try:
        from mtnftc.simulation.engines._kernels import driver

        return driver().module.fold_run
    except ImportError:
        from mtnftc.simulation.engines.kernel.metrics import fold_run

        return fold_run


def compute_metrics(
    result: SimulationResult, acc: np.ndarray | None = None, held: np.ndarray | None = None
) -> dict:
    """Return the metrics of a run (JSON-ready), from ``acc`` or folded from its series.

    ``held`` as :func:`fold_signals` takes it.
    """
    if acc is None:
        acc = fold_signals(result, held)
    out = metrics_dict(
        acc,
        result.scenario,
        status=result.status,
        message=result.message,
        engine=result.engine,
        t_end=result.t_end,
        counts=(result.n_steps, result.n_rejected, result.n_rhs),
    )
    out["event"] = result.event
    out["step_info"] = step_info(result)
    return out


def step_info(result: SimulationResult) -> dict:
    """Return step-response figures of the tracking error and the output (python-control's names).

    ``tracking_error`` (gamma = y - y_d, which starts at gamma(0) and should go to 0):

    * ``SettlingTime``: the first time from which gamma stays inside the steady funnel
      band ``-s_min xi_inf <= gamma <= s_max xi_inf`` (``SettlingBand``) to the end of
      the run; 0 if it never leaves it, NaN if it is outside at the end or the run
      stopped early (a partial run cannot show that it settled);
    * ``Overshoot``: how far gamma swings past 0, against the side it started on, in
      percent of ``|gamma(0)|`` (0 if it never crosses; NaN if ``gamma(0) = 0``);
    * ``Peak``, ``PeakTime``: the largest ``|gamma|`` and its first time.

    ``output`` (y): ``SettlingTime`` as above (y inside the band around y_d), ``Peak`` and
    ``PeakTime`` of ``|y|``, and ``Overshoot``: how far y's maximum exceeds y_d's, in
    percent of ``max |y_d|`` (NaN if y_d is 0 throughout).
    """
    sc, t = result.scenario, np.asarray(result.t)
    y, y_d, gamma = result.tracking_signals()
    lo, hi = -sc.funnel.s_min * sc.funnel.xi_inf, sc.funnel.s_max * sc.funnel.xi_inf
    settling = _settling_time(t, gamma, lo, hi, result.status == "completed")
    g0 = float(gamma[0])
    with np.errstate(all="ignore"):
        swing = float(np.max(-np.sign(g0) * gamma)) if g0 != 0 else math.nan
        overshoot = 100.0 * max(swing, 0.0) / abs(g0) if g0 != 0 else math.nan
        ref_peak = float(np.max(np.abs(y_d)))
        excess = float(np.max(y)) - float(np.max(y_d))
        y_over = 100.0 * excess / ref_peak if ref_peak > 0 else math.nan
    return {
        "tracking_error": {
            "SettlingTime": settling,
            "SettlingBand": [lo, hi],
            "Overshoot": overshoot,
            **_peak(t, gamma),
        },
        "output": {
            "SettlingTime": settling,
            "Overshoot": max(y_over, 0.0) if ref_peak > 0 else math.nan,
            **_peak(t, y),
        },
    }


def _settling_time(t: np.ndarray, x: np.ndarray, lo: float, hi: float, complete: bool) -> float:
    outside = ~((x >= lo) & (x <= hi))  # NaN counts as outside
    if not complete or outside[-1]:
        return math.nan
    if not outside.any():
        return 0.0
    return float(t[np.flatnonzero(outside)[-1] + 1])


def _peak(t: np.ndarray, x: np.ndarray) -> dict:
    magnitude = np.abs(x)
    if not np.isfinite(magnitude).all():
        return {"Peak": math.nan, "PeakTime": math.nan}
    i = int(np.argmax(magnitude))
    return {"Peak": float(magnitude[i]), "PeakTime": float(t[i])}


def claims(result: SimulationResult) -> list[tuple[str, bool, str]]:
    """Check the paper's claims (Theorem 1) on a run.

    A claim is about the whole horizon: on a run that did not complete none is held,
    and one that held up to the stop says so ("not shown: the run stopped ..."). The
    PPC baseline adds its own theorem's claim on its inner funnels.

    Returns
    -------
    list of (claim, held, detail)
    """
    out = _claims(result)
    if result.status == "completed":
        return out
    stop = f"not shown: the run stopped ({result.status}) at t = {result.stop_time:.4g} s"
    return [(claim, False, f"{stop}; {detail}" if held else detail) for claim, held, detail in out]


def _claims(result: SimulationResult) -> list[tuple[str, bool, str]]:
    """Return the claims as a completed run shows them (:func:`claims`)."""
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
    if "min_inner_funnel_margin" in m:  # the PPC's theorem: every step's error in its funnel
        inner = m["min_inner_funnel_margin"]
        kept = all(math.isfinite(x) and x > 0 for x in inner)
        steps = ", ".join(f"e{i + 2} {x:.3g}" for i, x in enumerate(inner))
        out.append(
            (
                "every inner error e_i inside its funnel rho_i (the PPC's steps 2..n)",
                kept,
                f"min margins {steps} of the funnels' widths",
            )
        )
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
        if result.t_end <= tf or not math.isfinite(peak_tf):
            detail = f"not reached: the run stopped at t = {result.t_end:.4g} s"
        else:
            detail = f"max |gamma| {peak_tf:.3g} over the {FAULT_WINDOW:g} s after it"
            if not reached:
                detail += f" (the run stopped {result.t_end - tf:.3g} s after it)"
        out.append((f"tracking through the fault at t = {tf:g} s", bool(reached and kept), detail))
    if sc.controller.has_assumption_1():  # a hypothesis on q_m, which the baselines have not
        out.append(assumption_1(result))
    return out


def claims_heading(result: SimulationResult) -> str:
    """Return the heading of the claims check: the paper's only for the paper's examples."""
    kind = result.scenario.controller.kind
    if kind != "mtn-ftc":
        return f"claims of Theorem 1, checked on the {kind} baseline"
    if result.scenario.name in PAPER_EXAMPLES:
        return "claims of the paper (Theorem 1)"
    return "claims of Theorem 1"


def assumption_1(result: SimulationResult) -> tuple[str, bool, str]:
    """Check Assumption 1, ``q_m <= h_{i,sigma(t)}(x(t))``, at every output point of a run.

    The scenario checks it where ``h`` is constant and at ``x(0)``; along the computed
    trajectory it is one more line of the claims check (a hypothesis of Theorem 1,
    not one of its conclusions).

    Returns
    -------
    (claim, held, detail)
    """
    from mtnftc._base.codegen import broadcast_rows, numpy_function
    from mtnftc.system.plant import state_names

    sc = result.scenario
    q_m, names = sc.controller.q_m, state_names(sc.n)
    x = [np.asarray(result[name]) for name in names]
    sigma = np.asarray(result["sigma"])
    lowest, where = math.inf, ""
    for k, mode in enumerate(sc.plant.modes, start=1):
        active = sigma == k
        if not active.any():
            continue
        with np.errstate(all="ignore"):
            h = broadcast_rows(numpy_function(mode.h, names)(*x), x[0])[:, active]
        h = np.where(np.isfinite(h), h, np.inf)
        i, j = np.unravel_index(np.argmin(h), h.shape)
        if h[i, j] < lowest:
            lowest = float(h[i, j])
            where = f"h_{{{i + 1},{k}}} at t = {result.t[active][j]:.4g} s"
    claim = "Assumption 1 along the trajectory: q_m <= h_{i,sigma(t)}(x(t))"
    if not math.isfinite(lowest):
        return claim, False, "no finite state to evaluate h at"
    return claim, lowest >= q_m, f"smallest h {lowest:.4g} ({where}), q_m {q_m:g}"
