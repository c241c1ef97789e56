"""Sweep specs (TOML): reading, checking every key path, and the plan they describe.

The schema is documented in ``docs/sweeps.md``. Every problem raises one
:class:`~mtnftc.errors.ScenarioError` naming the spec file, the key and the reason,
before anything runs or is written.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import re
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

from mtnftc.errors import ScenarioError, one_line
from mtnftc.scenario.core import Scenario
from mtnftc.scenario.files import (
    apply_overrides,
    builtin_scenarios,
    read_scenario_dict,
    scenario_from_dict,
    scenario_to_dict,
)
from mtnftc.scenario.text import _toml_string, _toml_value
from mtnftc.studies.sweep.axes import Axis, parse_axis
from mtnftc.studies.sweep.paths import check_path, split_path

__all__ = [
    "COMBINE",
    "MAX_DESIGN_VALUES",
    "SweepPlan",
    "apply_values",
    "base_scenario_text",
    "load_sweep_spec",
    "plan_from_dict",
    "sample_groups",
]

COMBINE = ("product", "zip", "lhs", "sobol", "saltelli")
DEFAULT_CHUNK = 256
MAX_VARIANTS = 100_000_000
MAX_DESIGN_VALUES = 2**24
"""Most numbers of a Latin-hypercube or Saltelli design (points x axes): these designs
are drawn whole (a Latin hypercube permutes all its points on each axis), some 30 bytes
per number while SciPy draws them (2**24: about 0.5 GB). Sobol points are drawn chunk
by chunk and have no such bound."""
_SAMPLED = ("lhs", "sobol", "saltelli")
MAX_CHECKED_GROUPS = 256  # structure combinations whose paths are checked one by one
_TOP_KEYS = (
    "scenario",
    "set",
    "axis",
    "combine",
    "samples",
    "monte_carlo",
    "seed",
    "chunk",
    "switching_seeds",
)
SWITCHING_SEEDS = ("scenario", "variant")
# Paths that change what one batch call can hold (its method, step or MTN): one group each.
_GROUP_PREFIXES = ("controller.mtn", "simulation.dt", "simulation.method", "switching.kind")
_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


@dataclass(frozen=True, eq=False)
class SweepPlan:
    """A checked sweep: the base scenario, its axes and how they combine.

    Attributes
    ----------
    scenario
        The base scenario as a dict (``set`` overrides applied).
    axes
        The axes, in the spec's order.
    group_paths
        The paths of the axes applied to the scenario dict (strings, tables, lists,
        the MTN, the method): each combination of their values is one *group*, built
        once and run by one batch call per chunk.
    combine, samples, monte_carlo, seed, chunk
        As in the spec.
    seed_switching
        Whether each variant's seed becomes ``switching.seed`` where the scenario
        switches randomly: with ``monte_carlo > 1`` or ``switching_seeds = "variant"``,
        never when ``switching.seed`` is set or swept (:attr:`seeds` says which).
    text, source
        The spec's text and where it came from.
    """

    scenario: dict
    axes: tuple[Axis, ...]
    group_paths: tuple[str, ...]
    combine: str
    samples: int | None
    monte_carlo: int
    seed: int
    chunk: int
    seed_switching: bool
    text: str = ""
    source: str = "<api>"

    @property
    def grid_axes(self) -> list[Axis]:
        """The axes that span the points (all of them under lhs and sobol)."""
        if self.combine in _SAMPLED:
            return list(self.axes)
        return [a for a in self.axes if not a.random]

    @property
    def points(self) -> int:
        """Number of points of the axes (each run ``monte_carlo`` times)."""
        if self.combine == "saltelli":  # Saltelli's design: N (d + 2) points
            return self.samples * (len(self.axes) + 2)
        if self.samples is not None:
            return self.samples
        sizes = [len(a.grid()) if a.kind == "values" else a.args[2] for a in self.grid_axes]
        if self.combine == "zip":
            return sizes[0] if sizes else 1
        return math.prod(sizes)

    @property
    def total(self) -> int:
        """Number of variants."""
        return self.points * self.monte_carlo

    @property
    def n_chunks(self) -> int:
        """Number of chunks (of :attr:`chunk` variants, the last one shorter)."""
        return -(-self.total // self.chunk)

    def bounds(self, index: int) -> tuple[int, int]:
        """Return the variants ``[lo, hi)`` of chunk ``index``."""
        lo = index * self.chunk
        return lo, min(lo + self.chunk, self.total)

    @cached_property
    def seeds(self) -> str:
        """Return one line saying which switching seeds the variants run with."""
        random = [
            data["switching"]
            for _, data in sample_groups(self.scenario, self.axes, self.group_paths)
            if data.get("switching", {}).get("kind") == "random"
        ]
        if not random:
            return "switching seeds: none (the scenario does not switch randomly)"
        if self.seed_switching:
            return (
                "switching seeds: each variant's own (its seed column, from the master "
                f"seed {self.seed})"
            )
        swept = [a.path for a in self.axes if a.path in ("switching", "switching.seed")]
        if swept:
            return f"switching seeds: as the axis {swept[0]} gives them"
        values = sorted({table.get("seed", 0) for table in random})
        which = f"switching.seed = {values[0]}" if len(values) == 1 else "switching.seed"
        return f"switching seeds: the scenario's {which}, the same for every variant"

    def describe(self) -> dict:
        """Return the plan as plain data (the manifest holds it)."""
        return {
            "scenario": self.scenario,
            "axes": [a.describe() for a in self.axes],
            "group_paths": list(self.group_paths),
            "combine": self.combine,
            "samples": self.samples,
            "monte_carlo": self.monte_carlo,
            "seed": self.seed,
            "chunk": self.chunk,
            "seed_switching": self.seed_switching,
        }

    @cached_property
    def digest(self) -> str:
        """A hash of everything that decides the variants and their chunks."""
        text = json.dumps(self.describe(), sort_keys=True, default=repr)
        return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def _toml(value) -> str:
    """Return ``value`` as TOML value text (inline tables too), read back exactly."""
    if isinstance(value, dict):
        keys = (k if _BARE_KEY.fullmatch(k) else _toml_string(k) for k in value)
        items = (f"{k} = {_toml(v)}" for k, v in zip(keys, value.values(), strict=True))
        return "{" + ", ".join(items) + "}"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return _toml_value(value)


def apply_values(data: dict, items, source: str = "<sweep>") -> dict:
    """Return a copy of the scenario dict ``data`` with ``(path, value)`` pairs set."""
    return apply_overrides(data, [f"{path}={_toml(value)}" for path, value in items], source)


def _int(value, key: str, low: int, high: int) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or not low <= value <= high:
        raise ScenarioError(f"expected an integer in {low}..{high}, got {value!r}", key=key)
    return value


def _base(data: dict, folder: Path | None, source: str) -> tuple[dict, str]:
    name = data.get("scenario")
    if not isinstance(name, str) or not name.strip():
        raise ScenarioError("missing required key (a built-in name or a path)", key="scenario")
    if name not in builtin_scenarios() and folder is not None and not Path(name).is_absolute():
        name = str(folder / name)  # a path relative to the spec file
    try:
        scenario, where = read_scenario_dict(name)
    except ScenarioError as exc:
        raise ScenarioError(f"cannot load {exc}", key="scenario") from None
    overrides = data.get("set", [])
    if not isinstance(overrides, list) or not all(isinstance(s, str) for s in overrides):
        raise ScenarioError('expected an array of "KEY=VALUE" strings', key="set")
    if overrides:
        where = f"{where} (with set)"
        scenario = apply_overrides(scenario, overrides, where)
    return scenario, where


def base_scenario_text(name: str, folder: Path | None) -> str:
    """Return the text of a spec's base scenario file (``""`` if it cannot be read again).

    The file was read and checked a moment ago (:func:`spec_base`); this is its text for
    a study's own scenario file (tune's ``best.toml``, falsify's ``worst.toml``), resolved
    as there: a built-in name, else a path from the spec's folder.
    """
    builtins = builtin_scenarios()
    if name in builtins:
        path = builtins[name]
    else:
        path = Path(name)
        if folder is not None and not path.is_absolute():
            path = folder / path
    try:
        return path.read_text(encoding="utf-8").removeprefix("\ufeff")
    except (OSError, UnicodeDecodeError):
        return ""


def _resolved(data: dict) -> dict:
    """Return the scenario dict with every default filled in (as given if it is invalid)."""
    try:
        return scenario_to_dict(scenario_from_dict(data))
    except ScenarioError:
        return data


def _is_group(axis: Axis, resolved: dict) -> bool:
    if not axis.numeric or axis.path.startswith(_GROUP_PREFIXES):
        return True
    node = resolved
    for part in split_path(axis.path):
        try:
            node = node[part]
        except (KeyError, IndexError, TypeError):
            return False  # an optional simulation option: a number
    return not (isinstance(node, int | float) and not isinstance(node, bool))


def sample_groups(scenario: dict, axes: tuple[Axis, ...], group: tuple[str, ...]):
    """Yield ``(items, resolved dict)`` for the groups a sweep can make (the first 256).

    A group axis with too many values (a continuous draw) is represented by one.
    """
    by_path = {a.path: a for a in axes}
    choices = [by_path[p].finite_values() or [by_path[p].from_unit(0.0)] for p in group]
    for combo in itertools.islice(itertools.product(*choices), MAX_CHECKED_GROUPS):
        items = list(zip(group, combo, strict=True))
        yield items, _resolved(apply_values(scenario, items) if items else scenario)


def _check_paths(scenario: dict, axes: tuple[Axis, ...], group: tuple[str, ...]) -> None:
    base = _resolved(scenario)
    for axis in axes:
        if axis.path in group:
            problem = check_path(base, axis.path, leaf_may_be_new=True)
            if problem:
                raise ScenarioError(problem[1], key=problem[0])
    for items, resolved in sample_groups(scenario, axes, group):
        for axis in axes:
            if axis.path in group:
                continue
            problem = check_path(resolved, axis.path)
            if problem:
                related = [(p, v) for p, v in items if axis.path.startswith(p)]
                when = "; ".join(f"{p} = {one_line(_toml(v), 60)}" for p, v in related)
                suffix = f" (in the variants where {when})" if related else ""
                raise ScenarioError(problem[1] + suffix, key=problem[0])


def _sizes(plan_axes: list[Axis], combine: str) -> None:
    grid = [a for a in plan_axes if not a.random]
    if combine == "zip" and grid:
        sizes = {a.path: len(a.grid()) if a.kind == "values" else a.args[2] for a in grid}
        if len(set(sizes.values())) > 1:
            listed = ", ".join(f"{p} has {n}" for p, n in sizes.items())
            raise ScenarioError(f"zipped axes need equal lengths: {listed}", key="axis")


def _design_fits(combine: str, samples: int | None, d: int) -> None:
    """Refuse a Latin-hypercube or Saltelli design too large to draw at once."""
    if combine not in ("lhs", "saltelli"):
        return
    # Saltelli: the base Sobol points (N x 2d) and the design built from them (N (d + 2) x d)
    values = samples * d if combine == "lhs" else samples * (2 * d + (d + 2) * d)
    if values > MAX_DESIGN_VALUES:
        raise ScenarioError(
            f"combine = {combine!r} draws its whole design at once: {samples} samples x "
            f"{d} axes make {values} numbers, more than {MAX_DESIGN_VALUES} (about 0.5 GB "
            'while drawn): use fewer samples, or combine = "sobol" (drawn chunk by chunk)',
            key="samples",
        )


def _axes(data: dict) -> tuple[Axis, ...]:
    tables = data.get("axis", [])
    if not isinstance(tables, list):
        raise ScenarioError("expected an array of tables ([[axis]])", key="axis")
    axes = tuple(parse_axis(t, f"axis[{i}]") for i, t in enumerate(tables))
    seen: set[str] = set()
    for i, axis in enumerate(axes):
        if axis.path in seen:
            raise ScenarioError(f"{axis.path} is swept twice", key=f"axis[{i}].path")
        seen.add(axis.path)
    return axes


def plan_from_dict(
    data: dict, source: str = "<api>", folder: Path | None = None, text: str = ""
) -> SweepPlan:
    """Return the checked :class:`SweepPlan` of a parsed sweep spec.

    Raises
    ------
    ScenarioError
        Naming ``source``, the key and the reason.
    """
    try:
        return _plan(data, folder, text, source)
    except ScenarioError as exc:
        raise exc.in_source(source) from None


def spec_base(
    data: object, keys: tuple[str, ...], folder: Path | None, source: str
) -> tuple[dict, Scenario]:
    """Check a spec's top level (a table of ``keys``); return its base scenario, dict and built.

    Shared by sweep and tune specs: ``scenario`` (a built-in name or a path relative to
    the spec's ``folder``) with ``set`` overrides, validated as a scenario file is.
    """
    if not isinstance(data, dict):
        raise ScenarioError("expected a table")
    unknown = [k for k in data if k not in keys]
    if unknown:
        raise ScenarioError(f"unknown key {unknown[0]!r} (allowed: {', '.join(keys)})")
    scenario, where = _base(data, folder, source)
    try:
        sc = scenario_from_dict(scenario, where)
    except ScenarioError as exc:
        raise ScenarioError(f"the base scenario is invalid: {exc}", key="scenario") from None
    return scenario, sc


def _seed_given(data: dict, scenario: dict, axes: tuple[Axis, ...]) -> str | None:
    """Return where the spec gives ``switching.seed`` (``set`` or an axis), else None.

    ``set = ["switching.seed=3"]`` gives it, and so does a whole table with a seed
    (``switching={kind="random", ..., seed=3}``); an axis over either path sweeps it.
    """
    for a in axes:
        if a.path in ("switching.seed", "switching"):
            return f"the axis {a.path} sweeps it"
    for item in data.get("set", []):
        try:
            parts = split_path(item.split("=", 1)[0].strip())
        except (ValueError, ScenarioError):
            continue  # refused when set was applied; not reached
        table = scenario.get("switching")
        if parts == ["switching", "seed"] or (
            parts == ["switching"] and isinstance(table, dict) and "seed" in table
        ):
            return f"set gives it ({one_line(item, 60)})"
    return None


def _seed_switching(data: dict, scenario: dict, axes: tuple[Axis, ...], monte_carlo: int) -> bool:
    """Return whether each variant's own seed becomes its ``switching.seed`` (see docs/sweeps.md).

    ``switching_seeds = "variant"`` or ``"scenario"`` says so; by default, only when each
    point runs ``monte_carlo > 1`` times, and never when the spec gives the seed.
    """
    asked = data.get("switching_seeds")
    if asked is not None and asked not in SWITCHING_SEEDS:
        raise ScenarioError(
            f"must be {' or '.join(SWITCHING_SEEDS)}, got {one_line(repr(asked), 60)}",
            key="switching_seeds",
        )
    given = _seed_given(data, scenario, axes)
    if asked == "variant" and given:
        raise ScenarioError(
            f'"variant" gives each variant its own switching.seed, but {given}',
            key="switching_seeds",
        )
    if asked is not None:
        return asked == "variant"
    return monte_carlo > 1 and given is None


def _plan(data: dict, folder: Path | None, text: str, source: str) -> SweepPlan:
    scenario, _ = spec_base(data, _TOP_KEYS, folder, source)
    axes = _axes(data)
    combine = data.get("combine", "product")
    if combine not in COMBINE:
        raise ScenarioError(f"must be one of {', '.join(COMBINE)}, got {combine!r}", key="combine")
    samples = data.get("samples")
    if combine in _SAMPLED:
        samples = _int(samples, "samples", 1, MAX_VARIANTS) if samples is not None else None
        if samples is None:
            raise ScenarioError(f"combine = {combine!r} needs samples = N", key="samples")
        if not axes:
            raise ScenarioError(f"combine = {combine!r} needs at least one axis", key="axis")
    elif samples is not None:
        raise ScenarioError(
            f"only for combine = lhs, sobol or saltelli (here {combine})", key="samples"
        )
    _sizes(list(axes), combine)
    _design_fits(combine, samples, len(axes))
    resolved = _resolved(scenario)
    group = tuple(a.path for a in axes if _is_group(a, resolved))
    _check_paths(scenario, axes, group)
    monte_carlo = _int(data.get("monte_carlo", 1), "monte_carlo", 1, MAX_VARIANTS)
    plan = SweepPlan(
        scenario=scenario,
        axes=axes,
        group_paths=group,
        combine=combine,
        samples=samples,
        monte_carlo=monte_carlo,
        seed=_int(data.get("seed", 0), "seed", 0, 2**63 - 1),
        chunk=_int(data.get("chunk", DEFAULT_CHUNK), "chunk", 1, 1_000_000),
        seed_switching=_seed_switching(data, scenario, axes, monte_carlo),
        text=text,
        source=source,
    )
    if plan.total > MAX_VARIANTS:
        raise ScenarioError(f"{plan.total} variants, more than {MAX_VARIANTS}", key="axis")
    return plan


def load_sweep_spec(path: str | Path) -> SweepPlan:
    """Read and check a sweep spec file; return its :class:`SweepPlan`.

    Raises
    ------
    ScenarioError
        With a one-line message naming the file, the key and the reason.
    """
    return plan_from_dict(*read_spec_file(path))


def read_spec_file(path: str | Path) -> tuple[dict, str, Path, str]:
    """Read a spec file (sweep or tune) with a scenario file's limits.

    Returns ``(data, source, folder, text)``: the parsed table, the file's name for
    messages, its folder (relative scenario paths) and its text (kept with the results).
    """
    path = Path(path)
    source = one_line(path)
    if not path.is_file():
        reason = "not a regular file" if path.exists() else "no such file"
        raise ScenarioError(reason, source=source)
    data, _ = read_scenario_dict(path)  # the same limits as a scenario file
    return data, source, path.parent, path.read_text(encoding="utf-8")
