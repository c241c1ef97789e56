"""Key paths into a scenario: one grammar for ``--set``, ``--unset`` and ``simulate_many``.

A key path names one value of a scenario file (or one field of a :class:`Scenario`):
dotted names, each optionally followed by ``[i]`` indices counted from 0::

    path    := segment ("." segment)*
    segment := name ("[" digits "]")*
    name    := [A-Za-z_][A-Za-z0-9_]*

``controller.mu``, ``controller.mu[0]``, ``actuators.faults[1].time``, ``switching``.
"""

from __future__ import annotations

import re

from mtnftc.errors import ScenarioError, one_line

__all__ = ["format_key_path", "parse_key_path"]

_SEGMENT = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)((?:\[[0-9]+\])*)")
_INDEX = re.compile(r"\[([0-9]+)\]")


def parse_key_path(path: str, *, what: str = "key path") -> tuple[str | int, ...]:
    """Return the parts of a key path: names (``str``) and indices (``int``).

    Parameters
    ----------
    path
        The key path, e.g. ``"actuators.faults[1].time"``.
    what
        How the error names it (``"key path"``, ``"parameter path"``).

    Raises
    ------
    ScenarioError
        ``not a valid key path`` (naming the path) if ``path`` does not follow the grammar.

    Examples
    --------
    >>> parse_key_path("actuators.faults[1].time")
    ('actuators', 'faults', 1, 'time')
    """
    parts: list[str | int] = []
    pieces = path.split(".") if isinstance(path, str) else [None]
    for piece in pieces:
        match = _SEGMENT.fullmatch(piece) if piece is not None else None
        if match is None:
            raise ScenarioError(
                f"not a valid {what} (expected names and [i] indices, as in "
                "actuators.faults[0].time)",
                key=one_line(path),
            )
        parts.append(match.group(1))
        parts.extend(int(i) for i in _INDEX.findall(match.group(2)))
    return tuple(parts)


def format_key_path(parts: tuple[str | int, ...] | list[str | int]) -> str:
    """Return the text of a key path (inverse of :func:`parse_key_path`)."""
    out = ""
    for part in parts:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else part)
    return out
