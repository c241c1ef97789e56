"""Scenario files (TOML): loading, overrides, and writing back.

The schema is documented in ``docs/scenario-files.md``. Every key is checked:
unknown keys, wrong types and invalid values raise one :class:`ScenarioError`
naming the file, the key path and the reason.
"""

from __future__ import annotations

import copy
from collections.abc import Iterable, Mapping
from pathlib import Path

from mtnftc._base.keypath import parse_key_path
from mtnftc.control.base import ControllerKind
from mtnftc.control.kinds import KINDS
from mtnftc.errors import ScenarioError, one_line
from mtnftc.scenario.core import Scenario, SimulationOptions
from mtnftc.scenario.reading import (  # re-exported: these lived here (overrides, reading)
    MAX_FILE_BYTES,  # noqa: F401
    MAX_NESTING,  # noqa: F401
    apply_overrides,
    builtin_scenarios,
    read_scenario_dict,  # noqa: F401
    remove_keys,
    scenario_dict,
)
from mtnftc.scenario.text import (  # the writer lives in .text; re-exported here
    _FAULT_KEYS,
    _REQUIRED,
    scenario_to_dict,
    scenario_to_toml,
)
from mtnftc.system.faults import FAULT_KINDS, ActuatorFaults
from mtnftc.system.funnel import Funnel
from mtnftc.system.implementation import NO_NOISE, Implementation
from mtnftc.system.plant import LABEL_FIELDS, ExternalFault, Mode, Plant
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
    "edited_file_text",
    "load_scenario",
    "remove_keys",
    "scenario_from_dict",
    "scenario_to_dict",
    "scenario_to_toml",
]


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
    labels = {name: tab.get(name, ()) for name in LABEL_FIELDS}  # names, units, ...
    plant = tab.build(Plant, modes=modes, x0=tab.get("x0"), external_fault=ext, **labels)
    tab.done()
    return plant


# Each fault kind's own keys (besides actuator, time, until) and their defaults.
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


def _controller(root: _Table, n: int) -> ControllerKind:
    """Return the ``[controller]`` of its ``kind`` (:data:`mtnftc.control.kinds.KINDS`)."""
    tab = root.table("controller")
    kind = tab.string("kind", "mtn-ftc")
    if kind not in KINDS:
        raise ScenarioError(
            f"must be one of {', '.join(KINDS)}, got {kind!r}", key=tab.key("kind")
        )
    out = KINDS[kind].from_table(tab, n)
    tab.done()
    return out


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


def edited_file_text(
    base_text: str, data: dict, paths: Iterable[str], source: str = "<api>"
) -> str:
    """Return the scenario file ``base_text`` with the keys at ``paths`` set as in ``data``.

    The file keeps what its user wrote (comments, expressions such as ``"1/1.5"``, the
    order of its keys): only the keys at ``paths`` change, through tomlkit; a key the file
    lacks is added (the first missing key on a path takes ``data``'s whole subtree there).
    Where that cannot give a file that reads back to ``data`` exactly (no base text: a
    scenario given as a dict), the resolved scenario (every key, defaults included) is
    returned instead. ``data`` must be a valid scenario (``source`` names it if not).
    Tune's ``best.toml`` and falsify's ``worst.toml`` are written by it.
    """
    if base_text:
        import tomlkit

        try:
            doc = tomlkit.parse(base_text)
            for path in paths:
                _put(doc, data, parse_key_path(path))
            text = tomlkit.dumps(doc)
            if tomlkit.parse(text).unwrap() == data:
                return text
        except (tomlkit.exceptions.TOMLKitError, ValueError, LookupError, TypeError):
            pass  # (a ScenarioError is one) the resolved one below
    return scenario_to_toml(scenario_from_dict(data, source))


def _put(doc, data: dict, parts: tuple) -> None:
    """Set ``doc``'s value at key path ``parts`` to ``data``'s; add what ``doc`` lacks.

    The first key missing from ``doc`` on the way takes ``data``'s whole subtree there
    (a tuned default, such as ``implementation.sample_time`` in a file without the table).
    """
    node, want = doc, data
    for depth, part in enumerate(parts):
        want = want[part]
        missing = part >= len(node) if isinstance(part, int) else part not in node
        if missing and isinstance(part, int):
            node.append(copy.deepcopy(want))
            return
        if missing or depth == len(parts) - 1:
            node[part] = copy.deepcopy(want)
            return
        node = node[part]
