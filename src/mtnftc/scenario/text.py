"""A scenario as text: the dict and TOML of its file, its summary, its HTML.

:func:`scenario_to_dict` is the inverse of :func:`~.files.scenario_from_dict`, and
:func:`scenario_to_toml` writes it so that loading the text gives the same scenario.
"""

from __future__ import annotations

import dataclasses
import html
import math
import re
from collections.abc import Mapping
from typing import TYPE_CHECKING

import sympy as sp
from sympy.printing.str import StrPrinter

from mtnftc.errors import ScenarioError
from mtnftc.system.plant import LABEL_FIELDS
from mtnftc.system.switching import PeriodicSwitching, ScheduledSwitching, StateSwitching

if TYPE_CHECKING:
    from mtnftc.scenario.core import Scenario

__all__ = ["scenario_html", "scenario_repr", "scenario_to_dict", "scenario_to_toml"]

_REQUIRED = object()
# a fault kind's keys in its table, and their defaults (_REQUIRED: none)
_FAULT_KEYS = {
    "loss_of_effectiveness": {"w": _REQUIRED, "ramp": None},
    "lock_in_place": {"value": _REQUIRED},
    "stuck": {},
    "float": {},
    "bias": {"value": _REQUIRED, "w": 1.0},
}


class _ExactPrinter(StrPrinter):
    """SymPy's str printer, with every float written so that it reads back the same.

    ``sstr`` writes 15 significant digits (``0.1234567890123456789`` would come back
    as ``0.123456789012346``); the shortest round-trip ``repr`` of the double is used
    instead (the parser reads every number as a double).
    """

    def _print_Float(self, expr: sp.Float) -> str:
        return repr(float(expr))


def _expr_text(expr: sp.Expr) -> str:
    return _ExactPrinter().doprint(expr)


def scenario_to_dict(sc: Scenario) -> dict:
    """Return the scenario as the dict a scenario file holds (inverse of scenario_from_dict)."""
    plant: dict = {
        "x0": list(sc.plant.x0),
        # the labels given (names, units, input_names, input_units, mode_names)
        **{k: list(getattr(sc.plant, k)) for k in LABEL_FIELDS if getattr(sc.plant, k)},
        "modes": [
            {
                "h": [_expr_text(e) for e in m.h],
                "l": [_expr_text(e) for e in m.l],
                "hbar": list(m.hbar),
            }
            for m in sc.plant.modes
        ],
    }
    if sc.plant.external_fault is not None:
        ext = sc.plant.external_fault
        plant["external_fault"] = {"E": _expr_text(ext.E), "time": ext.time}
    faults = [_fault_dict(f) for f in sc.actuators.faults]
    c = sc.controller
    sw = sc.switching
    if isinstance(sw, PeriodicSwitching):
        switching = {"kind": "periodic", "dwell": sw.dwell, "sequence": list(sw.sequence)}
    elif isinstance(sw, ScheduledSwitching):
        switching = {"kind": "schedule", "times": list(sw.times), "modes": list(sw.modes)}
    elif isinstance(sw, StateSwitching):
        regions = [{"mode": m} if w is None else {"mode": m, "when": w} for m, w in sw.regions]
        switching = {
            "kind": "state",
            "regions": regions,
            "hysteresis": sw.hysteresis,
            "min_dwell": sw.min_dwell,
            "max_switches": sw.max_switches,
        }
    else:
        switching = {
            "kind": "random",
            "min_dwell": sw.min_dwell,
            "max_dwell": sw.max_dwell,
            "seed": sw.seed,
            "initial_mode": sw.initial_mode,
        }
    sim = {f.name: getattr(sc.simulation, f.name) for f in dataclasses.fields(sc.simulation)}
    sim = {k: val for k, val in sim.items() if val is not None}
    return {
        "name": sc.name,
        "description": sc.description,
        "plant": plant,
        "actuators": {"rho": list(sc.actuators.rho), "faults": faults},
        "reference": {"y_d": _expr_text(sc.reference.y_d)},
        "funnel": {k: getattr(sc.funnel, k) for k in ("xi_0", "xi_inf", "a", "s_min", "s_max")},
        "controller": c.table(),
        "switching": switching,
        "simulation": sim,
        **_implementation_dict(sc),
    }


def _fault_dict(fault) -> dict:
    """Return one ``[[actuators.faults]]`` table (optional keys only where they are set)."""
    out = {"actuator": fault.actuator, "kind": fault.kind, "time": fault.time}
    for key in _FAULT_KEYS[fault.kind]:
        value = getattr(fault, key)
        if value is not None and not (fault.kind == "bias" and key == "w" and value == 1.0):
            out[key] = value
    if fault.until is not None:
        out["until"] = fault.until
    if fault.period is not None:
        out["period"], out["repeat"] = fault.period, fault.repeat
    return out


def _implementation_dict(sc: Scenario) -> dict:
    """Return ``{"implementation": table}`` with the non-default settings, or ``{}``."""
    table = sc.implementation.non_default()
    # -- fault detection --
    if isinstance(table.get("lock_estimate_error"), tuple):
        table["lock_estimate_error"] = list(table["lock_estimate_error"])
    # -- sampling and actuator limits --
    for name in ("saturation", "rate_limit", "noise", "quantisation"):
        if isinstance(table.get(name), tuple):
            table[name] = list(table[name])
    return {"implementation": table} if table else {}


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return _toml_string(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):  # an inline table (the switching's regions)
        return (
            "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in value.items()) + "}"
        )
    raise TypeError(f"cannot write {type(value).__name__} to TOML")


def _toml_key(key: str) -> str:
    """Return ``key`` bare if TOML allows it, else quoted."""
    return key if re.fullmatch(r"[A-Za-z0-9_-]+", key) else _toml_string(key)


_ESCAPES = {
    "\\": "\\\\",
    '"': '\\"',
    "\b": "\\b",
    "\t": "\\t",
    "\n": "\\n",
    "\f": "\\f",
    "\r": "\\r",
}
_MUST_ESCAPE = re.compile(r'[\\"\x00-\x1f\x7f]')


def _toml_string(text: str) -> str:
    r"""Return ``text`` as a TOML basic string: UTF-8, only ``\``, ``"`` and controls escaped.

    (JSON's escaping is not TOML's: it writes a character outside the BMP as a surrogate
    pair, ``"\ud83d\ude80"``, which TOML readers refuse.)
    """
    if any("\ud800" <= ch <= "\udfff" for ch in text):
        raise ScenarioError("contains a lone surrogate character, which TOML cannot hold")
    escape = lambda m: _ESCAPES.get(m.group(), f"\\u{ord(m.group()):04x}")  # noqa: E731
    return '"' + _MUST_ESCAPE.sub(escape, text) + '"'


def _toml_table(data: Mapping, prefix: str, lines: list[str]) -> None:
    scalars = {k: v for k, v in data.items() if not isinstance(v, dict) and not _is_tables(v)}
    for k, v in scalars.items():
        lines.append(f"{k} = {_toml_value(v)}")
    for k, v in data.items():
        name = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            lines.extend(["", f"[{name}]"])
            _toml_table(v, name, lines)
        elif _is_tables(v):
            for item in v:
                lines.extend(["", f"[[{name}]]"])
                _toml_table(item, name, lines)


def _is_tables(value) -> bool:
    return isinstance(value, list) and bool(value) and all(isinstance(v, dict) for v in value)


def scenario_to_toml(sc: Scenario) -> str:
    """Return the scenario as TOML text that :func:`load_scenario` reads back."""
    lines: list[str] = []
    _toml_table(scenario_to_dict(sc), "", lines)
    return "\n".join(lines).strip() + "\n"


def scenario_html(sc: Scenario) -> str:
    """Return a scenario as HTML (Jupyter): its dimensions and its TOML text."""
    head = f"<b>Scenario</b> {html.escape(sc.name)} (n={sc.n}, p={sc.p}, s={sc.s})"
    return f"<div>{head}<pre>{html.escape(scenario_to_toml(sc))}</pre></div>"


def scenario_repr(sc: Scenario) -> str:
    """Return a readable multi-line summary of a scenario."""
    sw = type(sc.switching).__name__
    faults = ", ".join(
        f"{type(f).__name__}(actuator {f.actuator}, t={f.time:g})" for f in sc.actuators.faults
    )
    ext = sc.plant.external_fault
    lines = [
        f"Scenario({sc.name!r}: n={sc.n}, p={sc.p}, s={sc.s}",
        f"  reference  y_d = {sc.reference.y_d}",
        f"  faults     {faults or 'none'}"
        + (f"; external E = {ext.E} at t={ext.time:g}" if ext is not None else ""),
        f"  funnel     xi_0={sc.funnel.xi_0:g}, xi_inf={sc.funnel.xi_inf:g}, a={sc.funnel.a:g}, "
        f"s_min={sc.funnel.s_min:g}, s_max={sc.funnel.s_max:g}",
        f"  controller {sc.controller.summary()}",
        f"  switching  {sw}",
        f"  simulation t_final={sc.simulation.t_final:g}, {sc.simulation.method})",
    ]
    labels = _labels_line(sc)
    if labels:
        lines.insert(1, f"  labels     {labels}")
    return "\n".join(lines)


def _labels_line(sc: Scenario) -> str:
    """Return the plant's names and units in one line (``""`` if it has none)."""
    pl = sc.plant

    def listed(names, units) -> str:
        return ", ".join(f"{a} [{u}]" if u else a for a, u in zip(names, units, strict=True))

    parts = []
    if pl.names or pl.units:
        parts.append("states " + listed(map(pl.state_name, range(1, pl.n + 1)),
                                         map(pl.state_unit, range(1, pl.n + 1))))  # fmt: skip
    if pl.input_names or pl.input_units:
        parts.append("inputs " + listed(map(pl.input_name, range(1, pl.p + 1)),
                                        map(pl.input_unit, range(1, pl.p + 1))))  # fmt: skip
    if pl.mode_names:
        parts.append("modes " + ", ".join(pl.mode_names))
    return "; ".join(parts)
