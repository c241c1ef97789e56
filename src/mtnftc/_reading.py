"""Reading scenario files: the built-in names, and a file's TOML text into a dict.

Kept apart from :mod:`mtnftc.scenario_file` (which builds the :class:`Scenario`, with
SymPy) so that ``mtnftc list`` reads the built-in files without importing SymPy.
"""

from __future__ import annotations

import re
import sys
from importlib import resources
from pathlib import Path

from .errors import ScenarioError, one_line

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["MAX_FILE_BYTES", "MAX_NESTING", "builtin_scenarios", "read_scenario_dict"]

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
    if _nesting(text) > MAX_NESTING:
        reason = f"arrays or inline tables nested deeper than {MAX_NESTING} levels"
        raise ScenarioError(f"invalid TOML: {reason}", source=source)
    try:
        return tomllib.loads(text), source
    except (tomllib.TOMLDecodeError, RecursionError) as exc:
        reason = one_line(str(exc).strip().split("\n")[0] or "syntax error")
        raise ScenarioError(f"invalid TOML: {reason}", source=source) from None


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
