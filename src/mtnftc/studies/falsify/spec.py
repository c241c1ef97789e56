"""Falsification specs (TOML): what the adversary may choose, the specification, the search.

The schema is documented in ``docs/falsification.md``. A spec is a sweep spec's base
scenario (``scenario``, ``set``) with

* ``[[param]]`` tables: a scenario number (a key path in the ``--set`` grammar, as a
  sweep names it: ``actuators.faults[0].time``, ``plant.x0[1]``, ``switching.hysteresis``)
  and its ``bounds = [low, high]``; two more paths name numbers inside expressions:
  ``plant.external_fault.scale`` (a factor on ``E(x)``) and ``reference.y_d[i]`` (the
  ``i``-th number written in ``y_d``, counted from 0);
* an optional ``[switching]`` table: the switching signal as ``pieces`` dwell times in
  ``[min_dwell, max_dwell]`` and their modes (``modes``, default all), searched as a
  schedule;
* ``specification``: ``"funnel"`` (default) or a Signal Temporal Logic formula over the
  result's series (:mod:`.robustness`);
* the search: ``optimisers``, ``budget`` (simulations per optimiser), ``population``,
  ``seed``, ``stop_when_falsified``.

Every problem raises one :class:`~mtnftc.errors.ScenarioError` naming the spec file, the
key and the reason, before anything runs or is written.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mtnftc.errors import ScenarioError, one_line
from mtnftc.scenario.core import Scenario
from mtnftc.studies.sweep.paths import check_path, value_at
from mtnftc.studies.sweep.spec import (
    _int,
    _resolved,
    _toml,
    apply_values,
    base_scenario_text,
    read_spec_file,
    spec_base,
)

__all__ = [
    "OPTIMISERS",
    "FalsifyPlan",
    "Param",
    "SwitchingSearch",
    "falsify_plan_from_dict",
    "load_falsify_spec",
]

OPTIMISERS = ("cma", "de", "random", "sobol")
MAX_BUDGET = 1_000_000
MAX_PIECES = 10_000
_TOP_KEYS = (
    "scenario",
    "set",
    "param",
    "switching",
    "specification",
    "optimisers",
    "budget",
    "population",
    "seed",
    "stop_when_falsified",
)
_PARAM_KEYS = ("path", "bounds")
_SWITCHING_KEYS = ("pieces", "min_dwell", "max_dwell", "modes")
# Paths that change the compiled structure: not numbers to search (simulation.* neither).
_STRUCTURAL = ("controller.mtn", "switching.kind")
SCALE_PATH = "plant.external_fault.scale"
_Y_D = re.compile(r"reference\.y_d\[([0-9]+)\]")
# A number as written in an expression (not the digits of a name such as x1).
NUMBER = re.compile(r"(?<![A-Za-z0-9_.])(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")


@dataclass(frozen=True)
class Param:
    """One searched number and its bounds.

    Attributes
    ----------
    path
        The key path (``plant.external_fault.scale`` and ``reference.y_d[i]`` included).
    low, high
        The bounds, ``low < high``.
    kind
        ``"number"`` (a scenario number), ``"scale"`` (a factor on ``E(x)``) or
        ``"y_d"`` (number ``index`` of the reference's text).
    """

    path: str
    low: float
    high: float
    kind: str = "number"
    index: int = 0

    @property
    def in_expression(self) -> bool:
        """Whether the number is inside an expression (its value changes the structure)."""
        return self.kind != "number"

    def value(self, u: np.ndarray) -> np.ndarray:
        """Return the values at the unit coordinates ``u`` (``0 -> low``, ``1 -> high``)."""
        return np.clip(
            self.low + np.asarray(u, dtype=float) * (self.high - self.low), self.low, self.high
        )


@dataclass(frozen=True)
class SwitchingSearch:
    """The switching signal as the adversary chooses it: ``pieces`` modes and dwells.

    The first piece starts at 0 in a chosen mode; each of the ``pieces - 1`` dwells in
    ``[min_dwell, max_dwell]`` ends a piece, and the next piece's mode is one of the
    other ``modes`` (chosen when there are more than two). The last piece holds to the
    end of the horizon; pieces that start at or after it are dropped.
    """

    pieces: int
    min_dwell: float
    max_dwell: float
    modes: tuple[int, ...]

    @property
    def size(self) -> int:
        """Unit coordinates it takes: the first mode, the dwells, the later modes (s > 2)."""
        later = self.pieces - 1 if len(self.modes) > 2 else 0
        return 1 + (self.pieces - 1) + later

    def labels(self) -> list[str]:
        """Return the names of its coordinates (history columns)."""
        names = ["switching.first_mode"]
        names += [f"switching.dwell[{k}]" for k in range(self.pieces - 1)]
        if len(self.modes) > 2:
            names += [f"switching.next_mode[{k}]" for k in range(self.pieces - 1)]
        return names

    def table(self, u: np.ndarray, t_final: float) -> dict:
        """Return the schedule (a scenario's ``[switching]`` table) at unit coordinates ``u``."""
        s, k = len(self.modes), self.pieces - 1
        u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
        first = min(int(u[0] * s), s - 1)  # [0, 1] -> 0..s-1
        dwells = self.min_dwell + u[1 : 1 + k] * (self.max_dwell - self.min_dwell)
        times = np.cumsum(dwells)
        kept = int(np.searchsorted(times >= t_final, True))  # the switches before t_final
        steps = np.ones(k, dtype=np.int64)  # to the next of the other modes
        if s > 2:
            steps = np.minimum((u[1 + k :] * (s - 1)).astype(np.int64), s - 2) + 1
        index = (first + np.cumsum(steps[:kept])) % s
        return {
            "kind": "schedule",
            "times": [0.0, *times[:kept].tolist()],
            "modes": [self.modes[first], *(self.modes[i] for i in index.tolist())],
        }


@dataclass(frozen=True, eq=False)
class FalsifyPlan:
    """A checked falsification spec (see the module documentation)."""

    scenario: dict
    params: tuple[Param, ...]
    switching: SwitchingSearch | None
    specification: str
    optimisers: tuple[str, ...]
    budget: int
    population: int
    seed: int
    stop_when_falsified: bool
    text: str = ""
    source: str = "<api>"
    # the base scenario file's text ("" for a base given otherwise) and the spec's set
    # overrides: worst.toml is that file with the overridden and searched keys changed
    base_text: str = field(default="", repr=False)
    base_set: tuple[str, ...] = ()
    _t_final: float = field(default=50.0, repr=False)
    # the scenario built from ``scenario`` when the spec was checked: a search without
    # expression params runs every candidate from it instead of building it again
    built: Scenario | None = field(default=None, repr=False)

    @property
    def dim(self) -> int:
        """Unit coordinates of a candidate."""
        return len(self.params) + (self.switching.size if self.switching else 0)

    @property
    def t_final(self) -> float:
        """The horizon."""
        return self._t_final

    def labels(self) -> list[str]:
        """Return a name per coordinate (the params' paths, then the switching's)."""
        return [p.path for p in self.params] + (self.switching.labels() if self.switching else [])

    def items(self, u: np.ndarray) -> list[tuple[str, object]]:
        """Return the ``(path, value)`` pairs a candidate sets in the scenario dict."""
        out: list[tuple[str, object]] = []
        for j, p in enumerate(self.params):
            value = float(p.value(u[j]))
            if p.kind == "number":
                out.append((p.path, value))
        out += self.expression_items(u)
        if self.switching is not None:
            out.append(("switching", self.switching.table(u[len(self.params) :], self.t_final)))
        return out

    def expression_items(self, u: np.ndarray) -> list[tuple[str, str]]:
        """Return the expressions a candidate rewrites (``E`` scaled, ``y_d``'s numbers)."""
        out = []
        scale = [(j, p) for j, p in enumerate(self.params) if p.kind == "scale"]
        if scale:
            j, p = scale[0]
            E = self.scenario["plant"]["external_fault"]["E"]
            out.append(("plant.external_fault.E", f"{float(p.value(u[j]))!r}*({E})"))
        numbers = {
            p.index: float(p.value(u[j])) for j, p in enumerate(self.params) if p.kind == "y_d"
        }
        if numbers:
            text = self.scenario["reference"]["y_d"]
            out.append(("reference.y_d", rewrite_numbers(text, numbers)))
        return out

    def candidate_dict(self, u: np.ndarray) -> dict:
        """Return the scenario dict of a candidate (the worst case's file is made from it)."""
        return apply_values(self.scenario, self.items(u), self.source)

    def describe(self) -> dict:
        """Return the plan as plain data (``summary.json`` holds it)."""
        sw = self.switching
        return {
            "scenario": self.scenario,
            "params": [{"path": p.path, "bounds": [p.low, p.high]} for p in self.params],
            "switching": None
            if sw is None
            else {
                "pieces": sw.pieces,
                "min_dwell": sw.min_dwell,
                "max_dwell": sw.max_dwell,
                "modes": list(sw.modes),
            },
            "specification": self.specification,
            "optimisers": list(self.optimisers),
            "budget": self.budget,
            "population": self.population,
            "seed": self.seed,
            "stop_when_falsified": self.stop_when_falsified,
        }


def rewrite_numbers(text: str, numbers: dict[int, float]) -> str:
    """Return ``text`` with its ``i``-th written number replaced by ``numbers[i]``."""
    count = iter(range(10**9))

    def swap(match: re.Match) -> str:
        i = next(count)
        return f"({numbers[i]!r})" if i in numbers else match.group(0)

    return NUMBER.sub(swap, text)


def _bounds(table: dict, key: str) -> tuple[float, float]:
    value = table.get("bounds")
    if (
        not isinstance(value, list)
        or len(value) != 2
        or not all(isinstance(x, int | float) and not isinstance(x, bool) for x in value)
    ):
        raise ScenarioError("expected bounds = [low, high], two numbers", key=f"{key}.bounds")
    low, high = float(value[0]), float(value[1])
    if not (math.isfinite(low) and math.isfinite(high)):
        raise ScenarioError("the bounds must be finite", key=f"{key}.bounds")
    if not low < high:
        raise ScenarioError(
            f"empty bounds [{low:g}, {high:g}]: need low < high", key=f"{key}.bounds"
        )
    return low, high


def _expression_param(path: str, low: float, high: float, resolved: dict) -> Param | None:
    """Return the param of a number inside an expression (``E``'s scale, ``y_d``'s), or None."""
    if path == SCALE_PATH:
        if "external_fault" not in resolved.get("plant", {}):
            raise ScenarioError("the scenario has no external fault")
        return Param(path, low, high, "scale")
    match = _Y_D.fullmatch(path)
    if match is None:
        return None
    index, count = int(match.group(1)), len(NUMBER.findall(resolved["reference"]["y_d"]))
    if index >= count:
        raise ScenarioError(f"y_d has {count} numbers (indices count from 0)")
    return Param(path, low, high, "y_d", index)


def _check_number_path(path: str, resolved: dict, searched_switching: bool) -> None:
    """Refuse a path that names no number the adversary may choose (one line, no key)."""
    head = path.split(".")[0].split("[")[0]
    if head == "simulation":
        raise ScenarioError(
            "the simulation's settings (horizon, tolerances) are not the adversary's to "
            "choose: set them with set = [...]"
        )
    if path.startswith(_STRUCTURAL):
        raise ScenarioError(
            f"{one_line(path, 80)} changes the compiled structure; a falsification searches "
            "numbers"
        )
    if searched_switching and head == "switching":
        raise ScenarioError(
            "the [switching] table searches the switching signal: its keys are not params"
        )
    problem = check_path(resolved, path)
    if problem:
        raise ScenarioError(f"{problem[0]}: {problem[1]}")
    current = value_at(resolved, path)
    if current is not None and (isinstance(current, bool) or not isinstance(current, int | float)):
        raise ScenarioError(
            f"{one_line(path, 80)} is not a number (it holds {one_line(_toml(current), 60)})"
        )


def _param(table: object, key: str, resolved: dict, searched_switching: bool) -> Param:
    if not isinstance(table, dict):
        raise ScenarioError("expected a table ([[param]])", key=key)
    unknown = [k for k in table if k not in _PARAM_KEYS]
    if unknown:
        raise ScenarioError(
            f"unknown key {unknown[0]!r} (allowed: {', '.join(_PARAM_KEYS)})", key=key
        )
    path = table.get("path")
    if not isinstance(path, str) or not path.strip():
        raise ScenarioError("missing required key (a scenario key path)", key=f"{key}.path")
    low, high = _bounds(table, key)
    try:
        param = _expression_param(path, low, high, resolved)
        if param is None:
            _check_number_path(path, resolved, searched_switching)
    except ScenarioError as exc:
        raise ScenarioError(exc.reason, key=f"{key}.path") from None
    return param or Param(path, low, high)


def _positive(table: dict, name: str, key: str) -> float:
    value = table.get(name)
    if (
        isinstance(value, bool)
        or not isinstance(value, int | float)
        or not (math.isfinite(value) and value > 0)
    ):
        raise ScenarioError(f"expected a positive number, got {value!r}", key=f"{key}.{name}")
    return float(value)


def _switching(table: object, resolved: dict) -> SwitchingSearch:
    key = "switching"
    if not isinstance(table, dict):
        raise ScenarioError("expected a table", key=key)
    unknown = [k for k in table if k not in _SWITCHING_KEYS]
    if unknown:
        raise ScenarioError(
            f"unknown key {unknown[0]!r} (allowed: {', '.join(_SWITCHING_KEYS)})", key=key
        )
    pieces = _int(table.get("pieces"), f"{key}.pieces", 2, MAX_PIECES)
    low, high = _positive(table, "min_dwell", key), _positive(table, "max_dwell", key)
    if high < low:
        raise ScenarioError(
            f"empty bounds: max_dwell {high:g} < min_dwell {low:g}", key=f"{key}.max_dwell"
        )
    s = len(resolved["plant"]["modes"])
    modes = table.get("modes", list(range(1, s + 1)))
    if (
        not isinstance(modes, list)
        or not all(isinstance(m, int) and not isinstance(m, bool) and 1 <= m <= s for m in modes)
        or len(set(modes)) != len(modes)
    ):
        raise ScenarioError(f"expected distinct modes among 1..{s}", key=f"{key}.modes")
    if len(modes) < 2:
        raise ScenarioError("switching needs at least two modes", key=f"{key}.modes")
    return SwitchingSearch(pieces, low, high, tuple(modes))


def _optimisers(value: object) -> tuple[str, ...]:
    if value is None:
        return OPTIMISERS
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        raise ScenarioError(f"expected a list among {', '.join(OPTIMISERS)}", key="optimisers")
    for name in value:
        if name not in OPTIMISERS:
            raise ScenarioError(
                f"unknown optimiser {one_line(name, 40)!r} (known: {', '.join(OPTIMISERS)})",
                key="optimisers",
            )
    if len(set(value)) != len(value):
        raise ScenarioError("an optimiser is named twice", key="optimisers")
    return tuple(value)


def _specification(value: object, sc: Scenario) -> str:
    from .robustness import FUNNEL, check_formula

    if value is None or value == FUNNEL:
        return FUNNEL
    if not isinstance(value, str) or not value.strip():
        raise ScenarioError(
            f'expected "{FUNNEL}" or a Signal Temporal Logic formula', key="specification"
        )
    check_formula(value, sc)
    return value


def _plan(data: dict, folder: Path | None, text: str, source: str) -> FalsifyPlan:
    scenario, sc = spec_base(data, _TOP_KEYS, folder, source)
    resolved = _resolved(scenario)
    switching = None
    if "switching" in data:
        switching = _switching(data["switching"], resolved)
    tables = data.get("param", [])
    if not isinstance(tables, list):
        raise ScenarioError("expected an array of tables ([[param]])", key="param")
    params = tuple(
        _param(t, f"param[{i}]", resolved, switching is not None) for i, t in enumerate(tables)
    )
    seen: set[str] = set()
    for i, p in enumerate(params):
        if p.path in seen:
            raise ScenarioError(f"{p.path} is searched twice", key=f"param[{i}].path")
        seen.add(p.path)
    if not params and switching is None:
        raise ScenarioError(
            "nothing to search: give [[param]] tables or a [switching] table", key="param"
        )
    stop = data.get("stop_when_falsified", True)
    if not isinstance(stop, bool):
        raise ScenarioError(f"expected true or false, got {stop!r}", key="stop_when_falsified")
    return FalsifyPlan(
        scenario=scenario,
        params=params,
        switching=switching,
        specification=_specification(data.get("specification"), sc),
        optimisers=_optimisers(data.get("optimisers")),
        budget=_int(data.get("budget", 200), "budget", 1, MAX_BUDGET),
        population=_int(data.get("population", 16), "population", 2, 100_000),
        seed=_int(data.get("seed", 0), "seed", 0, 2**32 - 1),
        stop_when_falsified=stop,
        text=text,
        source=source,
        base_text=base_scenario_text(data["scenario"], folder),
        base_set=tuple(data.get("set", [])),
        _t_final=sc.simulation.t_final,
        built=sc,
    )


def falsify_plan_from_dict(
    data: dict, source: str = "<api>", folder: Path | None = None, text: str = ""
) -> FalsifyPlan:
    """Return the checked :class:`FalsifyPlan` of a parsed spec.

    Raises
    ------
    ScenarioError
        Naming ``source``, the key and the reason.
    """
    try:
        return _plan(data, folder, text, source)
    except ScenarioError as exc:
        raise exc.in_source(source) from None


def load_falsify_spec(path: str | Path) -> FalsifyPlan:
    """Read and check a falsification spec file; return its :class:`FalsifyPlan`.

    Raises
    ------
    ScenarioError
        With a one-line message naming the file, the key and the reason.
    """
    return falsify_plan_from_dict(*read_spec_file(path))
