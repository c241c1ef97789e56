"""Scenario files (TOML): loading, overrides, and writing back.

The schema is documented in ``docs/scenario-files.md``. Every key is checked:
unknown keys, wrong types and invalid values raise one :class:`ScenarioError`
naming the file, the key path and the reason.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Mapping
from pathlib import Path

import sympy as sp
from sympy.printing.str import StrPrinter

from mtnftc.control.approximators import APPROXIMATORS, FuzzyBasis, RBFNetwork, grid_centres
from mtnftc.control.backstepping import Controller
from mtnftc.control.baselines import PIDController, PPCController
from mtnftc.control.taylor import MTNBasis
from mtnftc.errors import ScenarioError, one_line
from mtnftc.scenario._reading import (  # re-exported: these lived here (overrides, limits, reading)
    MAX_FILE_BYTES,  # noqa: F401
    MAX_NESTING,  # noqa: F401
    apply_overrides,
    builtin_scenarios,
    read_scenario_dict,  # noqa: F401
    remove_keys,
    scenario_dict,
)
from mtnftc.scenario.core import Scenario, SimulationOptions
from mtnftc.system.faults import FAULT_KINDS, ActuatorFaults
from mtnftc.system.funnel import Funnel
from mtnftc.system.implementation import NO_NOISE, Implementation
from mtnftc.system.plant import ExternalFault, Mode, Plant
from mtnftc.system.reference_signal import Reference
from mtnftc.system.switching import (
    PeriodicSwitching,
    RandomSwitching,
    ScheduledSwitching,
    StateSwitching,
)

__all__ = [
    "apply_overrides",
    "builtin_scenarios",
    "load_scenario",
    "remove_keys",
    "scenario_from_dict",
    "scenario_to_dict",
    "scenario_to_toml",
]

_REQUIRED = object()


class _Table:
    """A TOML table being read: tracks the keys asked for, to reject the others."""

    def __init__(self, data: object, path: str):
        if not isinstance(data, Mapping):
            raise ScenarioError(f"expected a table, got {type(data).__name__}", key=path or None)
        self.data, self.path, self.asked = data, path, []

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def get(self, name: str, default=_REQUIRED):
        self.asked.append(name)
        if name in self.data:
            return self.data[name]
        if default is _REQUIRED:
            raise ScenarioError("missing required key", key=self.key(name))
        return default

    def table(self, name: str, required: bool = True) -> _Table | None:
        value = self.get(name, _REQUIRED if required else None)
        return None if value is None else _Table(value, self.key(name))

    def tables(self, name: str, required: bool = True) -> list[_Table]:
        value = self.get(name, _REQUIRED if required else [])
        if not isinstance(value, list):
            raise ScenarioError("expected an array of tables", key=self.key(name))
        return [_Table(item, f"{self.key(name)}[{i}]") for i, item in enumerate(value)]

    def string(self, name: str, default=_REQUIRED) -> str:
        value = self.get(name, default)
        if not isinstance(value, str):
            got = type(value).__name__
            raise ScenarioError(f"expected a string, got {got}", key=self.key(name))
        return value

    def done(self) -> None:
        unknown = [k for k in self.data if k not in self.asked]
        if unknown:
            allowed = ", ".join(dict.fromkeys(self.asked))
            raise ScenarioError(
                f"unknown key {unknown[0]!r} (allowed: {allowed})", key=self.path or None
            )

    def build(self, factory, **kwargs):
        """Call ``factory(**kwargs)``, prefixing any error with this table's path."""
        try:
            return factory(**kwargs)
        except ScenarioError as exc:
            raise (exc.at(self.path) if self.path else exc) from None


def _plant(root: _Table) -> Plant:
    tab = root.table("plant")
    modes = []
    for mt in tab.tables("modes"):
        mode = mt.build(Mode, h=mt.get("h"), l=mt.get("l"), hbar=mt.get("hbar"))
        mt.done()
        modes.append(mode)
    ext = None
    et = tab.table("external_fault", required=False)
    if et is not None:
        ext = et.build(ExternalFault, E=et.get("E"), time=et.get("time"))
        et.done()
    plant = tab.build(Plant, modes=modes, x0=tab.get("x0"), external_fault=ext)
    tab.done()
    return plant


# Each fault kind's own keys (besides actuator, time, until) and their defaults.
_FAULT_KEYS = {
    "loss_of_effectiveness": {"w": _REQUIRED, "ramp": None},
    "lock_in_place": {"value": _REQUIRED},
    "stuck": {},
    "float": {},
    "bias": {"value": _REQUIRED, "w": 1.0},
}


def _actuators(root: _Table, p: int) -> ActuatorFaults:
    tab = root.table("actuators", required=False) or _Table({}, "actuators")
    faults = []
    for ft in tab.tables("faults", required=False):
        kind = ft.string("kind")
        if kind not in FAULT_KINDS:
            raise ScenarioError(
                f"must be {', '.join(FAULT_KINDS)}, got {kind!r}", key=ft.key("kind")
            )
        common = {"actuator": ft.get("actuator"), "time": ft.get("time")}
        for name, default in (("until", None), ("period", None), ("repeat", 1)):
            common[name] = ft.get(name, default)
        own = {k: ft.get(k, default) for k, default in _FAULT_KEYS[kind].items()}
        faults.append(ft.build(FAULT_KINDS[kind], **own, **common))
        ft.done()
    out = tab.build(ActuatorFaults, rho=tab.get("rho", [1.0] * p), faults=faults)
    tab.done()
    return out


def _implementation(root: _Table) -> Implementation:
    """Return ``[implementation]`` (optional; every setting off by default)."""
    tab = root.table("implementation", required=False) or _Table({}, "implementation")
    kwargs = {}
    # -- fault detection (docs/faults.md) --
    names = ("detection_delay", "lock_estimate_error")
    # -- sampling and actuator limits (docs/engines.md) --
    names += ("sample_time", "saturation", "saturation_on", "rate_limit", "rate_limit_start")
    names += ("noise", "noise_seed", "quantisation", "measurement_delay")  # -- measurement --
    for name in names:
        if name in tab.data:
            kwargs[name] = tab.get(name)
    tab.asked.extend(names)
    out = tab.build(Implementation, **kwargs)
    if "noise_seed" in kwargs and "noise" not in kwargs:  # a seed of 0 too (the default)
        raise ScenarioError(NO_NOISE, key=tab.key("noise_seed"))
    tab.done()
    return out


CONTROLLER_KINDS = ("mtn-ftc", "ppc", "pid")


def _controller(root: _Table, n: int) -> Controller | PPCController | PIDController:
    tab = root.table("controller")
    kind = tab.string("kind", "mtn-ftc")
    if kind not in CONTROLLER_KINDS:
        raise ScenarioError(
            f"must be one of {', '.join(CONTROLLER_KINDS)}, got {kind!r}", key=tab.key("kind")
        )
    if kind != "mtn-ftc":
        out = _baseline(tab, kind, n)
        tab.done()
        return out
    mu = tab.get("mu")
    if isinstance(mu, list) and len(mu) != n:
        # Checked first: otherwise c or Lambda (n values) would be blamed for it.
        raise ScenarioError(
            f"expected {n} gains (one per state), got {len(mu)}", key=tab.key("mu")
        )
    basis, inputs = _approximator(tab)
    names = (
        "q_m",
        "mu",
        "c",
        "Lambda",
        "c_F",
        "Lambda_F",
        "fault_aware",
        "betahat0",
        "betahat_F0",
        "external_fault_term",
        "locked_compensation",
    )
    defaults = {
        "external_fault_term": True,
        "locked_compensation": True,
        "c": 1.0,
        "Lambda": 1.0,
        "c_F": 1.0,
        "Lambda_F": 1.0,
        "fault_aware": True,
        "betahat0": 0.0,
        "betahat_F0": 0.0,
    }
    kwargs = {k: tab.get(k, defaults.get(k, _REQUIRED)) for k in names}
    out = tab.build(Controller, basis=basis, inputs=inputs, **kwargs)
    tab.done()
    return out


def _baseline(tab: _Table, kind: str, n: int) -> PPCController | PIDController:
    """Return the ``ppc`` or ``pid`` baseline of ``[controller]`` (:mod:`~.baselines`)."""
    if kind == "pid":
        kwargs = {k: tab.get(k, d) for k, d in (("kp", _REQUIRED), ("ki", 0.0), ("kd", 0.0))}
        return tab.build(PIDController, **kwargs, tf=tab.get("tf", 0.01))
    k = tab.get("k")
    if isinstance(k, list) and len(k) != n:
        raise ScenarioError(f"expected {n} gains (one per state), got {len(k)}", key=tab.key("k"))
    return tab.build(
        PPCController,
        k=[k] * n if not isinstance(k, list) else k,
        rho0=tab.get("rho0", None),
        rho_inf=tab.get("rho_inf", 2.0),
        decay=tab.get("decay", 0.5),
    )


def _controller_dict(c) -> dict:
    """Return the ``[controller]`` table of ``c`` (no ``kind`` for the paper's, as before)."""
    if isinstance(c, PIDController):
        return {"kind": "pid", "kp": c.kp, "ki": c.ki, "kd": c.kd, "tf": c.tf}
    if isinstance(c, PPCController):
        out = {"kind": "ppc", "k": list(c.k), "rho_inf": list(c.rho_inf), "decay": list(c.decay)}
        return out if c.rho0 is None else {**out, "rho0": list(c.rho0)}
    return {
        "q_m": c.q_m,
        "mu": list(c.mu),
        "c": list(c.c),
        "Lambda": list(c.Lambda),
        "c_F": c.c_F,
        "Lambda_F": c.Lambda_F,
        "fault_aware": c.fault_aware,
        "betahat0": list(c.betahat0),
        "betahat_F0": c.betahat_F0,
        "external_fault_term": c.external_fault_term,
        "locked_compensation": c.locked_compensation,
        **_approximator_dict(c),
    }


def _centres(tab: _Table) -> tuple:
    """Return a grid network's centres: a list, or ``{low, high, num}`` evenly spaced."""
    value = tab.get("centres")
    if isinstance(value, dict):
        grid = _Table(value, tab.key("centres"))
        low, high, num = grid.get("low"), grid.get("high"), grid.get("num")
        grid.done()
        return tab.build(grid_centres, low=low, high=high, num=num)
    return value


def _approximator(tab: _Table):
    """Return ``(basis, inputs)`` of ``[controller.approximator]`` or ``[controller.mtn]``."""
    if "approximator" in tab.data and "mtn" in tab.data:
        raise ScenarioError(
            "give [controller.approximator] or [controller.mtn], not both",
            key=tab.key("approximator"),
        )
    ap = tab.table("approximator", required=False)
    if ap is None:  # [controller.mtn], the table of the paper's MTN (as before)
        mt = tab.table("mtn", required=False) or _Table({}, "controller.mtn")
        basis = mt.build(MTNBasis, kind=mt.string("basis", "pure"), order=mt.get("order", 2))
        inputs = mt.string("inputs", "errors")
        mt.done()
        return basis, inputs
    kind = ap.string("kind", "mtn")
    if kind not in APPROXIMATORS:
        raise ScenarioError(
            f"must be one of {', '.join(APPROXIMATORS)}, got {kind!r}", key=ap.key("kind")
        )
    if kind == "mtn":
        basis = ap.build(MTNBasis, kind=ap.string("basis", "pure"), order=ap.get("order", 2))
    else:
        network = RBFNetwork if kind == "rbf" else FuzzyBasis
        basis = ap.build(network, centres=_centres(ap), width=ap.get("width", None))
    inputs = ap.string("inputs", "errors")
    ap.done()
    return basis, inputs


def _switching(root: _Table, s: int):
    tab = root.table("switching")
    kind = tab.string("kind")
    if kind == "periodic":
        seq = tab.get("sequence", list(range(1, s + 1)))
        out = tab.build(PeriodicSwitching, dwell=tab.get("dwell"), sequence=seq)
    elif kind == "schedule":
        out = tab.build(ScheduledSwitching, times=tab.get("times"), modes=tab.get("modes"))
    elif kind == "random":
        out = tab.build(
            RandomSwitching,
            min_dwell=tab.get("min_dwell"),
            max_dwell=tab.get("max_dwell"),
            seed=tab.get("seed"),
            s=s,
            initial_mode=tab.get("initial_mode", 1),
        )
    elif kind == "state":
        out = _state_switching(tab)
    else:
        raise ScenarioError(
            f"must be periodic, schedule, random or state, got {kind!r}", key=tab.key("kind")
        )
    tab.done()
    return out


def _state_switching(tab: _Table) -> StateSwitching:
    """Return ``kind = "state"``: ``regions = [{mode, when}, ..., {mode}]`` and its options."""
    items = tab.get("regions")
    if not isinstance(items, list):
        raise ScenarioError("expected an array of tables {mode, when}", key=tab.key("regions"))
    regions = []
    for i, item in enumerate(items):
        rt = _Table(item, f"{tab.key('regions')}[{i}]")
        regions.append((rt.get("mode"), rt.get("when", None)))
        rt.done()
    return tab.build(
        StateSwitching,
        regions=regions,
        hysteresis=tab.get("hysteresis", 0.0),
        min_dwell=tab.get("min_dwell", 0.0),
        max_switches=tab.get("max_switches", 10_000),
    )


def _simple(root: _Table, name: str, factory, fields: Iterable[str], required: bool):
    tab = root.table(name, required=required) or _Table({}, name)
    kwargs = {k: tab.data[k] for k in fields if k in tab.data}
    tab.asked.extend(fields)
    tab.done()
    if required:
        for k in fields:
            if k not in kwargs:
                raise ScenarioError("missing required key", key=tab.key(k))
    return tab.build(factory, **kwargs)


def scenario_from_dict(data: Mapping, source: str = "<api>") -> Scenario:
    """Build a :class:`Scenario` from the parsed content of a scenario file.

    Raises
    ------
    ScenarioError
        Naming ``source``, the key path and the reason.
    """
    try:
        root = _Table(data, "")
        plant = _plant(root)
        actuators = _actuators(root, plant.p)
        ref_tab = root.table("reference")
        reference = ref_tab.build(Reference, y_d=ref_tab.get("y_d"))
        # The controller (the compiled engine) needs y_d .. y_d^(n): derive and bound them now.
        ref_tab.build(reference.derivatives, order=plant.n)
        ref_tab.done()
        funnel = _simple(root, "funnel", Funnel, ("xi_0", "xi_inf", "a", "s_min", "s_max"), True)
        controller = _controller(root, plant.n)
        switching = _switching(root, plant.s)
        sim_fields = tuple(SimulationOptions.__dataclass_fields__)
        simulation = _simple(root, "simulation", SimulationOptions, sim_fields, False)
        name = root.string("name", "scenario")
        if not name.strip() or one_line(name) != name:
            raise ScenarioError("must be a non-empty single line of printable text", key="name")
        description = root.string("description", "")
        implementation = _implementation(root)
        root.done()
        return Scenario(
            name,
            plant,
            actuators,
            reference,
            funnel,
            controller,
            switching,
            simulation,
            description,
            implementation,
        )
    except ScenarioError as exc:
        raise _one_line_error(exc.in_source(source)) from None


def _one_line_error(exc: ScenarioError) -> ScenarioError:
    """Return ``exc`` with its reason, key and source on one line (user text can hold anything)."""
    clean = lambda text: None if text is None else one_line(text)  # noqa: E731
    return type(exc)(clean(exc.reason), key=clean(exc.key), source=clean(exc.source))


def load_scenario(
    name_or_path: str | Path, overrides: Iterable[str] = (), unset: Iterable[str] = ()
) -> Scenario:
    """Load a scenario from a built-in name (``"paper-example-1"``) or a TOML file.

    Parameters
    ----------
    name_or_path
        A name listed by :func:`builtin_scenarios`, or a path.
    overrides
        ``"KEY=VALUE"`` strings applied before validation (as ``mtnftc run --set``).
    unset
        Key paths removed before the overrides are applied (as ``mtnftc run --unset``).

    Raises
    ------
    ScenarioError
        With a one-line message naming the file, the key path and the reason.
    """
    return scenario_from_dict(*scenario_dict(name_or_path, overrides, unset))


# -- writing back ---------------------------------------------------------------------------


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
    sim = {k: getattr(sc.simulation, k) for k in SimulationOptions.__dataclass_fields__}
    sim = {k: val for k, val in sim.items() if val is not None}
    return {
        "name": sc.name,
        "description": sc.description,
        "plant": plant,
        "actuators": {"rho": list(sc.actuators.rho), "faults": faults},
        "reference": {"y_d": _expr_text(sc.reference.y_d)},
        "funnel": {k: getattr(sc.funnel, k) for k in ("xi_0", "xi_inf", "a", "s_min", "s_max")},
        "controller": _controller_dict(c),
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


def _approximator_dict(c: Controller) -> dict:
    """Return the approximator's table: ``mtn`` for the MTN (as before), else ``approximator``."""
    if isinstance(c.basis, MTNBasis):
        return {"mtn": {"basis": c.basis.kind, "order": c.basis.order, "inputs": c.inputs}}
    table = {"kind": c.basis.kind, "centres": list(c.basis.centres), "width": c.basis.width}
    return {"approximator": {**table, "inputs": c.inputs}}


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
