"""Reading scenario files: the built-in names, a file's TOML text into a dict, overrides.

Kept apart from :mod:`mtnftc.scenario.files` (which builds the :class:`Scenario`, with
SymPy) so that ``mtnftc list`` reads the built-in files, and ``mtnftc show`` and
``validate`` find their recorded answer (:mod:`mtnftc.cli._checked`), without importing SymPy.
:func:`scenario_dict` is the first half of :func:`mtnftc.load_scenario`: the dict (and
the source text naming it in errors) that :func:`mtnftc.scenario_from_dict` builds from.
"""

from __future__ import annotations

import copy
import re
import sys
from collections.abc import Iterable
from importlib import resources
from pathlib import Path

from mtnftc._base.keypath import parse_key_path
from mtnftc.errors import ScenarioError, one_line

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = [
    "LABEL_KEYS",
    "MAX_FILE_BYTES",
    "MAX_NESTING",
    "apply_overrides",
    "builtin_scenarios",
    "plant_labels",
    "read_scenario_dict",
    "remove_keys",
    "scenario_dict",
    "toml_dict",
]

MAX_FILE_BYTES = 1_000_000
MAX_NESTING = 100  # arrays and inline tables; tomllib recurses (RecursionError past ~1000)


def builtin_scenarios() -> dict[str, Path]:
    """Return the built-in scenario names and their files."""
    folder = resources.files("mtnftc") / "scenarios"
    return {Path(p.name).stem: Path(str(p)) for p in folder.iterdir() if p.name.endswith(".toml")}


def read_scenario_dict(name_or_path: str | Path) -> tuple[dict, str]:
    """Read a scenario file (or a built-in name) into a dict; return it with its source."""
    builtins = builtin_scenarios()
    if isinstance(name_or_path, str) and name_or_path in builtins:
        path = builtins[name_or_path]
    else:
        path = Path(name_or_path)
    source = one_line(path)
    try:
        exists, regular = path.exists(), path.is_file()
    except (OSError, ValueError) as exc:  # a name too long, a NUL byte...
        reason = one_line(getattr(exc, "strerror", None) or exc)
        raise ScenarioError(f"cannot read: {reason}", source=source) from None
    if not exists:
        known = ", ".join(sorted(builtins))
        raise ScenarioError(
            f"no such file or built-in scenario (built-in: {known})", source=source
        )
    if not regular:
        raise ScenarioError("not a regular file", source=source)
    try:
        with path.open("rb") as fh:
            raw = fh.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        reason = one_line(exc.strerror or exc)
        raise ScenarioError(f"cannot read: {reason}", source=source) from None
    if len(raw) > MAX_FILE_BYTES:
        raise ScenarioError(f"file larger than {MAX_FILE_BYTES} bytes", source=source)
    if not raw.strip():
        raise ScenarioError("file is empty", source=source)
    if b"\x00" in raw:
        raise ScenarioError("binary file (contains NUL bytes), expected TOML text", source=source)
    try:
        text = raw.decode("utf-8").removeprefix("\ufeff")
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"not UTF-8 text (byte {exc.start})", source=source) from None
    return toml_dict(text, source), source


def toml_dict(text: str, source: str) -> dict:
    """Return TOML ``text`` as a dict; a ScenarioError naming ``source`` if it is not TOML.

    Arrays or inline tables nested deeper than :data:`MAX_NESTING` are refused before
    tomllib's recursion meets them.
    """
    if _nesting(text) > MAX_NESTING:
        reason = f"arrays or inline tables nested deeper than {MAX_NESTING} levels"
        raise ScenarioError(f"invalid TOML: {reason}", source=source)
    try:
        return tomllib.loads(text)
    except (tomllib.TOMLDecodeError, RecursionError) as exc:
        reason = one_line(str(exc).strip().split("\n")[0] or "syntax error")
        raise ScenarioError(f"invalid TOML: {reason}", source=source) from None


# The [plant] keys that name the states, inputs and modes and give their units.
LABEL_KEYS = ("names", "units", "input_names", "input_units", "mode_names")


def plant_labels(data: dict) -> dict[str, tuple[str, ...]]:
    """Return a scenario dict's ``[plant]`` names and units (:data:`LABEL_KEYS`), as written.

    Empty where a key is not given, and all empty if one is not a list of strings (a
    file mtnftc did not write): what reads them (a run folder's figures and tables)
    then keeps its generic labels.
    """
    plant = data.get("plant", {}) if isinstance(data, dict) else {}
    given = {k: plant.get(k, ()) if isinstance(plant, dict) else () for k in LABEL_KEYS}
    if not all(
        isinstance(v, list | tuple) and all(isinstance(x, str) for x in v) for v in given.values()
    ):
        return dict.fromkeys(LABEL_KEYS, ())
    return {k: tuple(v) for k, v in given.items()}


def scenario_dict(
    name_or_path: str | Path, overrides: Iterable[str] = (), unset: Iterable[str] = ()
) -> tuple[dict, str]:
    """Return the dict a scenario is built from, and its source (as :func:`load_scenario`).

    The file (or built-in name) is read, the ``unset`` key paths removed, then the
    ``overrides`` applied; the source names the file and says ``(with --unset and
    --set)`` when they were used.

    Raises
    ------
    ScenarioError
        With a one-line message naming the file, the key path and the reason.
    """
    overrides = string_list(overrides, "KEY=VALUE strings", "<api>", "overrides")
    unset = string_list(unset, "key paths", "<api>", "unset")
    data, source = read_scenario_dict(name_or_path)
    if unset:
        data = remove_keys(data, unset, f"{source} (with --unset)")
    if overrides or unset:
        used = " and ".join(o for o, given in (("--unset", unset), ("--set", overrides)) if given)
        source = f"{source} (with {used})"
    if overrides:
        data = apply_overrides(data, overrides, source)
    return data, source


# -- overrides ------------------------------------------------------------------------------


def _parse_value(text: str, key: str, source: str):
    if _nesting(f"v = {text}") > MAX_NESTING:
        reason = f"value nested deeper than {MAX_NESTING} levels"
        raise ScenarioError(reason, key=one_line(key), source=source)
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except (tomllib.TOMLDecodeError, RecursionError):
        return text  # a bare string, such as an expression


def string_list(value: object, what: str, source: str, key: str | None = None) -> list:
    """Return ``value`` as a list; refuse a lone string (it would be read letter by letter)."""
    if isinstance(value, str | bytes):
        shown = one_line(repr(value), 80)
        raise ScenarioError(
            f"expected a list of {what}, got the string {shown} (wrap it in a list)",
            key=key,
            source=source,
        )
    return list(value)


def _split_override(item: object, source: str) -> tuple[str, list, str]:
    """Return the key, its parsed path and the value text of one ``KEY=VALUE``."""
    if not isinstance(item, str):
        got = type(item).__name__
        raise ScenarioError(f"expected a KEY=VALUE string, got {got}", source=source)
    key, sep, text = item.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ScenarioError(f"expected KEY=VALUE, got {one_line(repr(item))}", source=source)
    try:
        return key, list(parse_key_path(key)), text
    except ScenarioError as exc:
        raise exc.in_source(source) from None


def remove_keys(data: dict, keys: Iterable[str], source: str = "--unset") -> dict:
    """Return a copy of ``data`` without the values at ``keys`` (``mtnftc --unset``).

    Each key is a key path (:mod:`mtnftc._base.keypath`): ``plant.external_fault`` removes a
    table, ``simulation.max_step`` a value (its default applies again),
    ``actuators.faults[1]`` one element of an array.

    Raises
    ------
    ScenarioError
        If a key path is invalid or names nothing.
    """
    keys = string_list(keys, "key paths", source)
    data = copy.deepcopy(data)
    for key in keys:
        try:
            parts = parse_key_path(key)
        except ScenarioError as exc:
            raise exc.in_source(source) from None
        node = data
        for part in parts[:-1]:
            node = _child(node, part)
            if node is None:
                break
        last = parts[-1]
        if isinstance(last, int) and isinstance(node, list) and last < len(node):
            del node[last]
        elif isinstance(last, str) and isinstance(node, dict) and last in node:
            del node[last]
        else:
            raise ScenarioError("no such key to unset", key=key, source=source)
    return data


def _child(node, part):
    """Return ``node[part]`` if there is one, else None."""
    if isinstance(part, int):
        return node[part] if isinstance(node, list) and part < len(node) else None
    return node.get(part) if isinstance(node, dict) else None


def apply_overrides(data: dict, overrides: Iterable[str], source: str = "--set") -> dict:
    """Return a copy of ``data`` with ``KEY=VALUE`` overrides applied.

    ``KEY`` is a key path (:mod:`mtnftc._base.keypath`: dotted names with ``[i]`` indices,
    ``controller.mu``, ``actuators.faults[0].time``); ``VALUE`` is a TOML value, or else
    a string. A TOML inline table replaces a whole table: ``switching={kind="random",
    min_dwell=0.5, max_dwell=2, seed=1}`` (the keys of the old table are gone).
    """
    overrides = string_list(overrides, "KEY=VALUE strings", source)
    data = copy.deepcopy(data)
    for item in overrides:
        key, parts, text = _split_override(item, source)
        node = data
        for depth, part in enumerate(parts[:-1]):
            nxt = parts[depth + 1]
            if isinstance(part, int):
                if not isinstance(node, list) or part >= len(node):
                    raise ScenarioError("index out of range", key=key, source=source)
                node = node[part]
            else:
                if not isinstance(node, dict):
                    raise ScenarioError("not a table", key=key, source=source)
                node = node.setdefault(part, [] if isinstance(nxt, int) else {})
        last = parts[-1]
        value = _parse_value(text.strip(), key, source)
        if isinstance(last, int):
            if not isinstance(node, list) or last > len(node):
                raise ScenarioError("index out of range", key=key, source=source)
            node[last : last + 1] = [value]
        elif isinstance(node, dict):
            node[last] = value
        else:
            raise ScenarioError("not a table", key=key, source=source)
    return data


# What _nesting jumps over: each kind of string, and comments.
_SKIP = {
    '"""': re.compile(r'(?:[^"\\]|\\.|"(?!""))*""""{0,2}', re.DOTALL),
    "'''": re.compile(r"(?:[^']|'(?!''))*''''{0,2}", re.DOTALL),
    '"': re.compile(r'(?:[^"\\\n]|\\.)*"'),
    "'": re.compile(r"[^'\n]*'"),
    "#": re.compile(r"[^\n]*"),
}
_NEXT = re.compile(r"\"\"\"|'''|[\"'#\[\]{}]")


def _nesting(text: str) -> int:
    """Return the deepest nesting of ``[ ]`` and ``{ }`` outside strings and comments.

    A cheap scan (regular expressions jump over strings and comments), so that text
    nested thousands of levels deep is refused before tomllib's recursion meets it.
    """
    if text.count("[") + text.count("{") <= MAX_NESTING:
        return 0
    depth = deepest = pos = 0
    while (match := _NEXT.search(text, pos)) is not None:
        token = match.group()
        if token in _SKIP:
            rest = _SKIP[token].match(text, match.end())
            if rest is None:  # an unterminated string: tomllib reports it
                return deepest
            pos = rest.end()
            continue
        depth += 1 if token in "[{" else -1
        deepest = max(deepest, depth)
        pos = match.end()
    return deepest
