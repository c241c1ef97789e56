"""Tune specs (TOML): bounds on scenario key paths, an objective, constraints, the optimiser.

The schema is documented in ``docs/tuning.md``. A tune spec is a sweep spec's base
scenario (``scenario``, ``set``) and ``[[axis]]`` tables whose values are *bounds*
rather than grids, with an objective (one metric, as named in ``metrics.json``) and
constraints written in a tiny grammar (:func:`parse_constraint`), never evaluated as
code. Every problem raises one :class:`~mtnftc.errors.ScenarioError` naming the spec
file, the key and the reason, before anything runs or is written.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

from mtnftc.errors import ScenarioError, one_line
from mtnftc.scenario.core import Scenario
from mtnftc.studies.sweep.axes import _number, _pair
from mtnftc.studies.sweep.paths import check_path, value_at
from mtnftc.studies.sweep.spec import (
    _int,
    _resolved,
    base_scenario_text,
    read_spec_file,
    spec_base,
)

__all__ = [
    "COUNT_LIMITS",
    "MAX_POPULATION",
    "Constraint",
    "TuneAxis",
    "TunePlan",
    "check_population",
    "load_tune_spec",
    "metric_names",
    "never_measured",
    "optimiser_count",
    "parse_constraint",
    "tune_plan_from_dict",
]

_TOP_KEYS = (
    "scenario",
    "set",
    "axis",
    "objective",
    "direction",
    "constraints",
    "seed",
    "popsize",
    "maxiter",
    "tol",
    "mutation",
    "recombination",
    "include_base",
)
_AXIS_KEYS = ("path", "bounds", "range", "uniform", "loguniform", "integers", "scale")
_BOUND_KINDS = ("bounds", "range", "uniform", "loguniform", "integers")
_GRID_ONLY = {
    "values": "a list of values is a sweep's grid",
    "choice": "a choice among values",
    "normal": "a normal draw has no bounds",
}
# The metrics of a single run (metrics.json) that are one number per run.
SCALAR_METRICS = (
    "min_funnel_margin",
    "rms_tracking_error",
    "max_abs_tracking_error",
    "control_energy",
    "max_abs_state",
    "max_betahat",
    "n_steps",
    "n_rejected",
    "n_rhs",
)
PER_ACTUATOR = ("max_abs_input", "max_abs_actuator_output")  # bare name: the largest one
BOOLEAN_METRICS = ("funnel_kept",)
# Paths that change the compiled structure, method or step: one batch call cannot vary them.
_STRUCTURAL = ("controller.mtn", "simulation.dt", "simulation.method", "switching.kind")
_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_CONSTRAINT = re.compile(r"\s*([A-Za-z_][A-Za-z0-9_]*)\s*(?:([<>=!]+)\s*(\S.*?))?\s*")
_FULL_NUMBER = re.compile(rf"{_NUMBER}")
MAX_EXACT_INTEGER = 2**53  # the largest integer range an integer axis takes (float64)
MAX_POPULATION = 100_000  # candidates of one generation (one batch call)
COUNT_LIMITS = {"seed": (0, 2**63 - 1), "popsize": (1, 10_000), "maxiter": (0, 100_000)}
_COUNTS = (("seed", 0), ("popsize", 15), ("maxiter", 100))


@dataclass(frozen=True)
class TuneAxis:
    """One tuned key path and its bounds.

    Attributes
    ----------
    path
        The scenario key path, in the ``--set`` grammar.
    low, high
        The bounds, both included.
    log
        Search uniformly in ``log(value)`` rather than in ``value``.
    integer
        Integer values only (SciPy's ``integrality``).
    """

    path: str
    low: float
    high: float
    log: bool = False
    integer: bool = False

    def search_bounds(self) -> tuple[float, float]:
        """Return the bounds in the optimiser's coordinate (``log`` of them on a log axis)."""
        if self.log:
            return math.log(self.low), math.log(self.high)
        return self.low, self.high

    def value(self, u):
        """Return the scenario values at the optimiser's coordinates ``u`` (an array)."""
        import numpy as np

        if self.log:
            # exp(log(high)) may differ from high in the last bit: keep inside the bounds
            return np.clip(np.exp(u), self.low, self.high)
        return np.rint(u).astype(np.int64) if self.integer else np.asarray(u, dtype=float)

    def describe(self) -> dict:
        """Return the axis as plain data."""
        return {
            "path": self.path,
            "low": self.low,
            "high": self.high,
            "log": self.log,
            "integer": self.integer,
        }


@dataclass(frozen=True)
class Constraint:
    """One constraint: ``metric >= bound``, ``metric <= bound`` or a true boolean metric.

    Its *slack* (:meth:`slack`) is positive or zero where it holds.
    """

    text: str
    metric: str
    op: str | None = None  # "<=", ">=" or None for a boolean metric
    bound: float = 0.0

    def slack(self, values):
        """Return the slack of ``values`` (an array): ``>= 0`` where the constraint holds.

        A boolean metric: +1 where true, -1 where false. NaN (a metric the run did not
        produce) is ``-inf``, worse than any finite violation.
        """
        import numpy as np

        v = np.asarray(values, dtype=float)
        if self.op is None:
            s = np.where(v > 0.5, 1.0, -1.0)
        else:
            s = v - self.bound if self.op == ">=" else self.bound - v
        return np.where(np.isnan(s), -np.inf, s)


def metric_names(sc: Scenario) -> tuple[str, ...]:
    """Return the metric names a tune of ``sc`` may use (objective and constraints)."""
    names = [*SCALAR_METRICS]
    for name in PER_ACTUATOR:
        names += [name] + [f"{name}_{j}" for j in range(1, sc.p + 1)]
    names += [
        f"max_abs_tracking_error_after_fault_{k}" for k in range(1, len(sc.actuators.faults) + 1)
    ]
    if sc.plant.external_fault is not None:
        names.append("max_abs_tracking_error_after_external_fault")
    return tuple(names)


def _known(name: str, sc: Scenario, key: str, boolean: bool) -> None:
    allowed = metric_names(sc)
    if name in BOOLEAN_METRICS and not boolean:
        raise ScenarioError(f"{name} is true or false: use it as a constraint", key=key)
    if name not in allowed and name not in BOOLEAN_METRICS:
        listed = ", ".join((*allowed, *BOOLEAN_METRICS))
        raise ScenarioError(f"unknown metric {name!r} (allowed: {listed})", key=key)


def parse_constraint(text: object, sc: Scenario, key: str = "constraints") -> Constraint:
    """Return the :class:`Constraint` of ``text``: ``NAME``, ``NAME >= X`` or ``NAME <= X``.

    ``NAME`` is a metric of :func:`metric_names` (a bare name must be a boolean metric,
    ``funnel_kept``); ``X`` a decimal number. Nothing is evaluated as code.
    """
    if not isinstance(text, str):
        raise ScenarioError(
            f"expected a string like 'min_funnel_margin >= 0.2', got {text!r}", key=key
        )
    shown = one_line(text.strip(), 80)
    match = _CONSTRAINT.fullmatch(text)
    if match is None:
        raise ScenarioError(
            f"{shown!r}: expected 'METRIC', 'METRIC >= NUMBER' or 'METRIC <= NUMBER'", key=key
        )
    name, op, number = match.groups()
    if op is None:
        _known(name, sc, key, boolean=True)
        if name not in BOOLEAN_METRICS:
            raise ScenarioError(
                f"{shown!r}: {name} is a number; compare it (e.g. '{name} <= 1.5')", key=key
            )
        return Constraint(text.strip(), name)
    if op not in ("<=", ">="):
        raise ScenarioError(f"{shown!r}: the comparison must be <= or >=, got {op!r}", key=key)
    _known(name, sc, key, boolean=False)
    if not _FULL_NUMBER.fullmatch(number) or not math.isfinite(float(number)):
        raise ScenarioError(f"{shown!r}: {number!r} is not a finite number", key=key)
    return Constraint(text.strip(), name, op, float(number))


@dataclass(frozen=True, eq=False)
class TunePlan:
    """A checked tune: the base scenario, the bounds, the objective, constraints, optimiser.

    Attributes
    ----------
    scenario
        The base scenario as a dict (``set`` overrides applied).
    axes
        The tuned paths and their bounds, in the spec's order.
    objective, direction
        The metric to optimise and ``"minimize"`` or ``"maximize"``.
    constraints
        The constraints, in the spec's order.
    seed, popsize, maxiter, tol, mutation, recombination
        SciPy's :func:`~scipy.optimize.differential_evolution` settings.
    include_base
        Put the base scenario's values into the first population.
    text, source
        The spec's text and where it came from.
    base_text, base_set
        The base scenario file's text (a built-in's own file; ``""`` for a base given
        otherwise) and the spec's ``set`` overrides: ``best.toml`` is that file with the
        overridden and tuned keys changed, and the rest as the user wrote it.
    """

    scenario: dict
    axes: tuple[TuneAxis, ...]
    objective: str
    direction: str
    constraints: tuple[Constraint, ...]
    seed: int = 0
    popsize: int = 15
    maxiter: int = 100
    tol: float = 0.01
    mutation: float | tuple[float, float] = (0.5, 1.0)
    recombination: float = 0.7
    include_base: bool = False
    text: str = ""
    source: str = "<api>"
    base_text: str = ""
    base_set: tuple[str, ...] = ()

    @property
    def population(self) -> int:
        """Candidates per generation (SciPy's ``popsize`` times the number of axes)."""
        return self.popsize * len(self.axes)

    def base_values(self) -> list:
        """Return the base scenario's value at each axis's path."""
        resolved = _resolved(self.scenario)
        return [value_at(resolved, axis.path) for axis in self.axes]

    def describe(self) -> dict:
        """Return the plan as plain data (``summary.json`` holds it)."""
        return {
            "axes": [a.describe() for a in self.axes],
            "objective": self.objective,
            "direction": self.direction,
            "constraints": [c.text for c in self.constraints],
            "seed": self.seed,
            "popsize": self.popsize,
            "population": self.population,
            "maxiter": self.maxiter,
            "tol": self.tol,
            "mutation": list(self.mutation) if isinstance(self.mutation, tuple) else self.mutation,
            "recombination": self.recombination,
            "include_base": self.include_base,
        }


def _float(value, key: str, low: float, high: float) -> float:
    number = _number(value, key)
    if not low <= number <= high:
        raise ScenarioError(f"expected a number in [{low:g}, {high:g}], got {number:g}", key=key)
    return number


def _range_bounds(value: object, key: str) -> tuple[float, float, str | None]:
    if not isinstance(value, dict):
        raise ScenarioError("expected a table {start, stop, scale}", key=key)
    if "num" in value:
        raise ScenarioError(
            "num has no meaning in a tune (the optimiser picks the values): give start and stop",
            key=f"{key}.num",
        )
    unknown = sorted(set(value) - {"start", "stop", "scale"})
    if unknown:
        raise ScenarioError(f"unknown key {unknown[0]!r} (allowed: start, stop, scale)", key=key)
    for name in ("start", "stop"):
        if name not in value:
            raise ScenarioError("missing required key", key=f"{key}.{name}")
    low, high = _pair([value["start"], value["stop"]], key, "start, stop")
    return low, high, value.get("scale")


def _integer_axis(path: str, value: object, scale: object, key: str) -> TuneAxis:
    if not (
        isinstance(value, list)
        and len(value) == 2
        and all(isinstance(x, int) and not isinstance(x, bool) for x in value)
        and value[0] < value[1]
    ):
        raise ScenarioError(
            f"expected [low, high] integers, low < high, got {value!r}", key=f"{key}.integers"
        )
    if any(abs(x) > MAX_EXACT_INTEGER for x in value):
        raise ScenarioError(
            f"expected integers within +-2**53 (the optimiser searches in float64, which "
            f"holds no larger integer exactly), got {one_line(value, 80)}",
            key=f"{key}.integers",
        )
    if scale not in (None, "lin"):
        raise ScenarioError("an integer axis is searched on a linear scale", key=f"{key}.scale")
    return TuneAxis(path, float(value[0]), float(value[1]), integer=True)


def _kind(table: dict, key: str) -> str:
    for kind, why in _GRID_ONLY.items():
        if kind in table:
            raise ScenarioError(
                f"{kind}: {why}, not bounds; a tune needs bounds = [low, high], "
                "range = {start, stop}, loguniform = [low, high] or integers = [low, high]",
                key=f"{key}.{kind}",
            )
    unknown = sorted(set(table) - set(_AXIS_KEYS))
    if unknown:
        raise ScenarioError(
            f"unknown key {unknown[0]!r} (allowed: {', '.join(_AXIS_KEYS)})", key=key
        )
    kinds = [k for k in _BOUND_KINDS if k in table]
    if len(kinds) != 1:
        raise ScenarioError(
            f"give exactly one of {', '.join(_BOUND_KINDS)}, got {len(kinds)}", key=key
        )
    return kinds[0]


def parse_tune_axis(table: object, key: str) -> TuneAxis:
    """Return the :class:`TuneAxis` of one ``[[axis]]`` table of a tune spec."""
    if not isinstance(table, dict):
        raise ScenarioError("expected a table", key=key)
    kind = _kind(table, key)
    path = table.get("path")
    if not isinstance(path, str) or not path.strip():
        raise ScenarioError("missing required key (a scenario key path)", key=f"{key}.path")
    path, where, scale = path.strip(), f"{key}.{kind}", table.get("scale")
    if kind == "integers":
        return _integer_axis(path, table[kind], scale, key)
    if kind == "range":
        low, high, inner = _range_bounds(table[kind], where)
        if inner is not None and scale is not None:
            raise ScenarioError("give scale once (in range or beside it)", key=f"{key}.scale")
        scale = inner if inner is not None else scale
    else:
        low, high = _pair(table[kind], where, "low, high")
        if kind == "loguniform":
            if scale not in (None, "log"):
                raise ScenarioError("loguniform is a log scale", key=f"{key}.scale")
            scale = "log"
    if scale not in (None, "lin", "log"):
        raise ScenarioError(f"must be lin or log, got {scale!r}", key=f"{key}.scale")
    if scale == "log" and low <= 0:
        raise ScenarioError(f"a log scale needs low > 0, got {low:g}", key=where)
    return TuneAxis(path, low, high, log=scale == "log")


def _check_axis(axis: TuneAxis, resolved: dict, key: str) -> None:
    problem = check_path(resolved, axis.path)
    if problem:
        raise ScenarioError(problem[1], key=problem[0])
    if axis.path.startswith(_STRUCTURAL):
        raise ScenarioError(
            "changes the compiled structure, method or step, which one batch call cannot "
            "vary: sweep it (mtnftc sweep) and tune each value",
            key=axis.path,
        )
    node = value_at(resolved, axis.path)
    if node is None or isinstance(node, bool) or not isinstance(node, int | float):
        what = "nothing" if node is None else f"a {type(node).__name__}"
        if node is None and axis.path.startswith(("simulation.", "implementation.")):
            return  # an optional setting (max_step, sample_time...): a number when set
        raise ScenarioError(f"holds {what}, not a number: only numbers can be tuned", key=key)


def _axes(data: dict, resolved: dict) -> tuple[TuneAxis, ...]:
    tables = data.get("axis")
    if not isinstance(tables, list) or not tables:
        raise ScenarioError("expected at least one [[axis]] table with bounds", key="axis")
    axes = []
    for i, table in enumerate(tables):
        axis = parse_tune_axis(table, f"axis[{i}]")
        if any(a.path == axis.path for a in axes):
            raise ScenarioError(f"{axis.path} is tuned twice", key=f"axis[{i}].path")
        _check_axis(axis, resolved, axis.path)
        axes.append(axis)
    return tuple(axes)


def _span(path: str, value: float, axes: tuple[TuneAxis, ...]) -> tuple[float, float]:
    """Return the least and the greatest value ``path`` takes: its bounds, or ``value``."""
    axis = next((a for a in axes if a.path == path), None)
    return (value, value) if axis is None else (axis.low, axis.high)


def never_measured(metric: str, sc: Scenario, axes: tuple[TuneAxis, ...]) -> str | None:
    """Return why ``metric`` cannot be measured for any candidate, else None.

    A window after a fault exists only for a fault before ``t_final``
    (:func:`mtnftc.simulation.metrics` leaves it NaN past it), and the steady-state metrics
    (``rms_tracking_error``, ``max_abs_tracking_error``) only when the settle time is
    at most ``t_final``. Checked on the axes' bounds (the earliest fault or settle
    time against the latest ``t_final``).
    """
    _, t_final = _span("simulation.t_final", sc.simulation.t_final, axes)
    if metric.startswith("max_abs_tracking_error_after_"):
        if metric.endswith("external_fault"):
            path, time = "plant.external_fault.time", sc.plant.external_fault.time
        else:
            k = int(metric.rsplit("_", 1)[1]) - 1
            path, time = f"actuators.faults[{k}].time", sc.actuators.faults[k].time
        earliest, _ = _span(path, time, axes)
        if earliest >= t_final:
            return f"{path} >= {earliest:g} is not before simulation.t_final <= {t_final:g}"
        return None
    if metric not in ("rms_tracking_error", "max_abs_tracking_error"):
        return None
    if sc.simulation.settle_time is not None or any(
        a.path == "simulation.settle_time" for a in axes
    ):
        path = "simulation.settle_time"
        earliest, _ = _span(path, sc.simulation.settle_time or 0.0, axes)
    else:
        path = "the settle time ln(100) / funnel.a"
        _, a_high = _span("funnel.a", sc.funnel.a, axes)
        earliest = math.log(100.0) / a_high
    if earliest > t_final:
        return f"its steady state starts after {path} >= {earliest:g}, past t_final <= {t_final:g}"
    return None


def _objective(data: dict, sc: Scenario) -> tuple[str, str]:
    name = data.get("objective")
    if not isinstance(name, str) or not name.strip():
        raise ScenarioError(
            "missing required key (a metric name, e.g. control_energy)", key="objective"
        )
    _known(name.strip(), sc, "objective", boolean=False)
    direction = data.get("direction", "minimize")
    if direction not in ("minimize", "maximize"):
        raise ScenarioError(f"must be minimize or maximize, got {direction!r}", key="direction")
    return name.strip(), direction


def _optimiser(data: dict) -> dict:
    mutation = data.get("mutation", (0.5, 1.0))
    if isinstance(mutation, list):
        low, high = _pair(mutation, "mutation", "low, high")
        if low < 0 or high >= 2:
            raise ScenarioError("expected 0 <= low < high < 2", key="mutation")
        mutation = (low, high)
    elif not isinstance(mutation, tuple):
        mutation = _float(mutation, "mutation", 0.0, 1.999)
    counts = {name: optimiser_count(name, data.get(name, default)) for name, default in _COUNTS}
    return {
        **counts,
        "tol": _float(data.get("tol", 0.01), "tol", 0.0, 1e6),
        "mutation": mutation,
        "recombination": _float(data.get("recombination", 0.7), "recombination", 0.0, 1.0),
    }


def optimiser_count(name: str, value: object) -> int:
    """Return ``seed``, ``popsize`` or ``maxiter`` checked (the spec's and the options' rule)."""
    return _int(value, name, *COUNT_LIMITS[name])


def check_population(plan: TunePlan) -> None:
    """Refuse a population (``popsize`` x axes) outside 5..:data:`MAX_POPULATION`."""
    if plan.population < 5:
        raise ScenarioError(
            f"popsize x axes = {plan.population} candidates; differential evolution needs "
            "at least 5",
            key="popsize",
        )
    if plan.population > MAX_POPULATION:
        raise ScenarioError(
            f"popsize x axes = {plan.population} candidates, more than {MAX_POPULATION} "
            "(one generation is one batch call, some 8 kB per candidate)",
            key="popsize",
        )


def tune_plan_from_dict(
    data: dict, source: str = "<api>", folder: Path | None = None, text: str = ""
) -> TunePlan:
    """Return the checked :class:`TunePlan` of a parsed tune spec.

    Raises
    ------
    ScenarioError
        Naming ``source``, the key and the reason.
    """
    try:
        return _plan(data, folder, text, source)
    except ScenarioError as exc:
        raise exc.in_source(source) from None


def _plan(data: dict, folder: Path | None, text: str, source: str) -> TunePlan:
    scenario, sc = spec_base(data, _TOP_KEYS, folder, source)
    axes = _axes(data, _resolved(scenario))
    objective, direction = _objective(data, sc)
    items = data.get("constraints", [])
    if not isinstance(items, list):
        raise ScenarioError("expected an array of strings", key="constraints")
    constraints = tuple(parse_constraint(c, sc, f"constraints[{i}]") for i, c in enumerate(items))
    used = [("objective", objective)]
    used += [(f"constraints[{i}]", c.metric) for i, c in enumerate(constraints)]
    for key, metric in used:
        reason = never_measured(metric, sc, axes)
        if reason:
            raise ScenarioError(f"{metric} is NaN for every candidate: {reason}", key=key)
    include_base = data.get("include_base", False)
    if not isinstance(include_base, bool):
        raise ScenarioError(f"expected true or false, got {include_base!r}", key="include_base")
    plan = TunePlan(
        scenario=scenario,
        axes=axes,
        objective=objective,
        direction=direction,
        constraints=constraints,
        include_base=include_base,
        text=text,
        source=source,
        base_text=base_scenario_text(data["scenario"], folder),
        base_set=tuple(data.get("set", [])),
        **_optimiser(data),
    )
    check_population(plan)
    if include_base:
        for i, (axis, value) in enumerate(zip(axes, plan.base_values(), strict=True)):
            if value is None:
                raise ScenarioError(
                    f"include_base: {axis.path} is unset in the base scenario: it has no "
                    "base value to include",
                    key=f"axis[{i}]",
                )
            if not axis.low <= value <= axis.high:
                raise ScenarioError(
                    f"include_base: the base value {value!r} of {axis.path} is outside "
                    f"[{axis.low:g}, {axis.high:g}]",
                    key=f"axis[{i}]",
                )
    return plan


def load_tune_spec(path: str | Path) -> TunePlan:
    """Read and check a tune spec file; return its :class:`TunePlan`.

    Raises
    ------
    ScenarioError
        With a one-line message naming the file, the key and the reason.
    """
    return tune_plan_from_dict(*read_spec_file(path))
