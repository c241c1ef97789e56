"""The specification a falsification tries to break, and the robustness of a run against it.

Two kinds of specification:

``"funnel"`` (the default), the paper's guarantee: the tracking error stays inside the
    funnel over the whole horizon. Its robustness is the run's ``min_funnel_margin``
    (the distance to the nearer funnel edge over the funnel's width, on the output
    points and every accepted integrator step), in ``(0, 1/2]`` for a run that keeps
    the funnel. A run stops where the error reaches the edge, so its margin is never
    below zero; a run that stops at ``t_v`` (it left the funnel, diverged, or its
    solver failed) has the robustness ``-(1e-9 + (t_final - t_v) / t_final)``:
    negative, and the more so the earlier it stopped (:func:`funnel_robustness`).

A Signal Temporal Logic formula over the result's series (``gamma``, ``u1``, ``x2``,
    ``margin``... as in ``timeseries.csv``), e.g. ``always[10,50](abs(gamma) < 0.05)``,
    monitored by RTAMT's dense-time offline monitor on the output points and every
    accepted integrator step (:class:`StlMonitor`); its robustness is the formula's at
    ``t = 0``. A run that does not complete fails every specification: its robustness
    is the lesser of the formula's on the part that ran and the funnel's above.
"""

from __future__ import annotations

import logging
import math
import re

import numpy as np

from mtnftc.errors import ScenarioError, one_line
from mtnftc.scenario.core import Scenario
from mtnftc.simulation.engines._layout import FUNNEL_EVENT_MARGIN

__all__ = ["FUNNEL", "StlMonitor", "check_formula", "funnel_robustness", "signal_names"]

FUNNEL = "funnel"
# RTAMT's STL words (operators, functions, units): not signals.
_WORDS = frozenset(
    "always eventually historically once until since unless next prev and or not implies "
    "iff xor abs sqrt exp pow rise fall true false G F H O U S X s ms us ns".split()
)
_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def funnel_robustness(status: str, margin: float, stop_time: float, t_final: float) -> float:
    """Return the funnel specification's robustness of a run (see the module documentation).

    ``status`` ``invalid`` or ``interrupted``: NaN (no run to judge).
    """
    if status == "completed":
        return float(margin) if math.isfinite(margin) else -FUNNEL_EVENT_MARGIN
    if status in ("invalid", "interrupted"):
        return math.nan
    lost = max(t_final - stop_time, 0.0) / t_final if math.isfinite(stop_time) else 1.0
    return -(FUNNEL_EVENT_MARGIN + lost)


def signal_names(sc: Scenario) -> list[str]:
    """Return the names of a scenario's series (``timeseries.csv``'s columns, ``t`` excluded)."""
    from mtnftc.simulation.engines.closed_loop import ClosedLoop

    loop = ClosedLoop(sc)
    y0 = loop.initial_state()[:, None]
    with np.errstate(all="ignore"):
        return list(loop.signals(np.zeros(1), y0, loop.segments()[0]))


def formula_signals(formula: str) -> list[str]:
    """Return the names a formula uses that are not STL words, in order of first use."""
    out: list[str] = []
    for match in _NAME.finditer(formula):
        name = match.group(0)
        before = formula[: match.start()]
        # a number's exponent (1e-3) or a time unit (5s) follows a digit
        if name in _WORDS or before.endswith(tuple("0123456789.")):
            continue
        if name not in out:
            out.append(name)
    return out


def _parse(formula: str, names: list[str]):
    try:
        import rtamt
    except ImportError:
        raise ScenarioError(
            'an STL specification needs rtamt: pip install "mtnftc[falsify]"',
            key="specification",
        ) from None
    spec = rtamt.StlDenseTimeSpecification()
    for name in names:
        spec.declare_var(name, "float")
    spec.spec = formula
    log = logging.getLogger()
    level = log.level
    log.setLevel(logging.ERROR)  # RTAMT logs its implicit declarations on the root logger
    try:
        spec.parse()
    except Exception as exc:  # RTAMT's parse errors (its own type, KeyError...): user input
        reason = one_line(str(exc).replace("RTAMT Exception:", "").strip(), 200)
        raise ScenarioError(f"not a valid STL formula: {reason}", key="specification") from None
    finally:
        log.setLevel(level)
    return spec


def check_formula(formula: str, sc: Scenario) -> list[str]:
    """Check an STL formula against ``sc``'s series; return the signals it uses.

    Raises
    ------
    ScenarioError
        ``specification: unknown signal 'q' (the series are: ...)`` or the parser's
        reason, on one line.
    """
    known = signal_names(sc)
    used = formula_signals(formula)
    for name in used:
        if name not in known:
            raise ScenarioError(
                f"unknown signal {one_line(name, 40)!r} in the formula (the series are: "
                f"{', '.join(known)})",
                key="specification",
            )
    if not used:
        raise ScenarioError("the formula names no signal", key="specification")
    _parse(formula, used)
    return used


def merged_series(t: np.ndarray, series: dict, step_t: np.ndarray, steps: dict) -> tuple:
    """Return times and series of the output points and the steps, merged, times increasing.

    A step on an output point is dropped (the output holds both sides of a breakpoint);
    equal output times (the two sides) keep the first and the last value, the last 1e-9 s
    later (RTAMT's dense time needs increasing times).
    """
    own = ~np.isin(step_t, t)
    step_t, steps = step_t[own], {k: v[own] for k, v in steps.items()}
    times = np.concatenate([t, step_t])
    order = np.argsort(times, kind="stable")
    times = times[order]
    values = {k: np.concatenate([series[k], steps[k]])[order] for k in series}
    first = np.ones(times.size, bool)
    first[1:] = times[1:] != times[:-1]
    last = np.ones(times.size, bool)
    last[:-1] = times[1:] != times[:-1]
    keep = first | last
    shifted = times.copy()
    shifted[~first] += np.minimum(1e-9 * np.maximum(1.0, np.abs(times[~first])), 1e-6)
    keep_t = shifted[keep]
    bad = np.flatnonzero(np.diff(keep_t) <= 0) + 1
    mask = np.ones(keep_t.size, bool)
    mask[bad] = False  # a nudged time that reached the next one: dropped
    return keep_t[mask], {k: v[keep][mask] for k, v in values.items()}


class StlMonitor:
    """An STL formula's robustness on runs (RTAMT's dense-time offline monitor)."""

    def __init__(self, formula: str, sc: Scenario):
        self.formula = formula
        self.names = check_formula(formula, sc)

    def robustness_of(self, t: np.ndarray, series: dict) -> float:
        """Return the formula's robustness at the first time of the signals ``series``."""
        spec = _parse(self.formula, self.names)
        data = [[name, np.column_stack([t, series[name]]).tolist()] for name in self.names]
        try:
            out = spec.evaluate(*data)
        except Exception as exc:  # a non-finite value, RTAMT's limits: no verdict
            raise ValueError(f"RTAMT could not evaluate the formula: {exc}") from None
        if not out:
            return math.nan
        return float(out[0][1])

    def robustness(self, result) -> float:
        """Return the robustness of a :class:`~mtnftc.SimulationResult` (module documentation)."""
        steps = result.step_series()
        series = {name: np.asarray(result[name], dtype=float) for name in self.names}
        t, merged = merged_series(
            np.asarray(result.t), series, result.step_t, {k: steps[k] for k in self.names}
        )
        finite = np.all([np.isfinite(v) for v in merged.values()], axis=0)
        if not finite.all():  # a run's last points may not be finite: judge what is
            t, merged = t[finite], {k: v[finite] for k, v in merged.items()}
        value = self.robustness_of(t, merged) if t.size >= 2 else math.nan
        if result.status == "completed":
            return value
        stopped = funnel_robustness(
            result.status, math.nan, result.stop_time, result.scenario.simulation.t_final
        )
        return stopped if not math.isfinite(value) else min(value, stopped)
