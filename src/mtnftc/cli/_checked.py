"""What ``mtnftc show`` and ``validate`` print, recorded once per input (a validated cache).

Building a :class:`~mtnftc.scenario.core.Scenario` imports SymPy (0.2-0.25 s, more than the
0.3 s these commands may take) because the checks are SymPy's: ``l_i(0) = 0`` holds
after SymPy's own simplification, a division by ``x1 - x1`` is a division by zero,
``(x1**64)**64`` is the power ``x1**4096``, and ``show`` prints SymPy's canonical form
of every expression. A second, SymPy-free set of rules would drift from those, so the
answer is not computed twice: :func:`check` builds the scenario with the one set of
rules the first time it meets an input, records what the two commands print (a
:class:`Checked`), and returns the record, without SymPy, when it meets the same input
again, as ruff and mypy do for the files they check.

The record's key is the SHA-256 of everything the answer depends on:

- the dict the scenario is built from (the file's TOML after ``--unset`` and ``--set``,
  in its own key order) and the source text that names it in messages;
- the content of every ``.py`` and ``.toml`` file of the installed mtnftc package (an
  edited source file is a new key, whatever the version says);
- the versions of Python, SymPy, mpmath and NumPy (the only libraries scenario
  building imports; a test checks that), and of tomli on Python 3.10.

So a record is never stale for the code on disk. Only successes are recorded: an
invalid input is built again each time and fails with the same message as ever. A
record that cannot be read, does not parse, or does not hold the expected key and
fields is ignored and written again. Readings of ours: code changed in memory only
(a test's ``monkeypatch`` of mtnftc) is not seen by the key, and a library whose
files change without its version changing (an editable SymPy checkout) is not either.

Records live in ``scenarios/`` of the cache folder (:mod:`mtnftc.simulation.engines._cache`,
``$MTNFTC_CACHE_DIR``), as JSON, at most :data:`MAX_RECORDS` of them (the least
recently used go). A cache folder that cannot be trusted or written is not used, and
nothing is said: the commands then take the full time.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
import sys
import warnings
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING

from mtnftc.output import atomic_write_text
from mtnftc.scenario.reading import scenario_dict

if TYPE_CHECKING:
    from mtnftc.scenario.core import Scenario

__all__ = ["MAX_RECORDS", "Checked", "check"]

FORMAT = 2  # of a record; part of the key
MAX_RECORDS = 256
LIBRARIES = ("sympy", "mpmath", "numpy") + (("tomli",) if sys.version_info < (3, 11) else ())
_ROW = {"phase": int, "start": float, "mode": int, "h_prime": float, "locked_sum": float}


@dataclass(frozen=True)
class Checked:
    """A valid scenario, as ``mtnftc show`` and ``validate`` print it.

    Parameters
    ----------
    name, n, p, s
        The scenario's name, numbers of states, actuators and modes.
    toml
        The resolved scenario as TOML (:func:`mtnftc.scenario_to_toml`).
    derived
        :meth:`Scenario.derived`'s rows: h'_{n,k} and the locked sums (8).
    breakpoints
        :meth:`Scenario.breakpoints`, in ``(0, t_final)``.
    t_final
        The horizon.
    warnings
        The warnings building the scenario gave, in order.
    mode_labels
        Each mode's label for the derived table (``Plant.mode_label``): ``"heating (1)"``
        with ``[plant] mode_names``, else none (the table shows the numbers).
    """

    name: str
    n: int
    p: int
    s: int
    toml: str
    derived: tuple[dict, ...]
    breakpoints: tuple[float, ...]
    t_final: float
    warnings: tuple[str, ...]
    mode_labels: tuple[str, ...] = ()

    @classmethod
    def of(cls, sc: Scenario, messages: Iterable[str] = ()) -> Checked:
        """Return the record of ``sc``, built with the ``messages`` warned meanwhile."""
        from mtnftc.scenario.files import scenario_to_toml

        rows = tuple({k: kind(row[k]) for k, kind in _ROW.items()} for row in sc.derived())
        return cls(
            sc.name,
            sc.n,
            sc.p,
            sc.s,
            scenario_to_toml(sc),
            rows,
            tuple(float(t) for t in sc.breakpoints()),
            float(sc.simulation.t_final),
            tuple(messages),
            tuple(map(sc.plant.mode_label, range(1, sc.s + 1))) if sc.plant.mode_names else (),
        )

    @classmethod
    def from_dict(cls, data: object) -> Checked | None:
        """Return the record held by ``data`` (JSON), or None unless every field is right."""
        if not isinstance(data, Mapping) or set(data) != set(cls.__dataclass_fields__):
            return None
        rows, points, messages = data["derived"], data["breakpoints"], data["warnings"]
        labels = data["mode_labels"]
        good = (
            all(type(data[k]) is int for k in ("n", "p", "s"))
            and all(isinstance(data[k], str) for k in ("name", "toml"))
            and type(data["t_final"]) is float
            and all(isinstance(x, list) for x in (rows, points, messages, labels))
            and all(isinstance(m, str) for m in labels)
            and all(map(_good_row, rows))
            and all(type(t) is float for t in points)
            and all(isinstance(m, str) for m in messages)
        )
        if not good:
            return None
        tuples = {"derived": rows, "breakpoints": points, "warnings": messages}
        tuples["mode_labels"] = labels
        return cls(**{**data, **{k: tuple(value) for k, value in tuples.items()}})


def _good_row(row: object) -> bool:
    return (
        isinstance(row, dict)
        and row.keys() == _ROW.keys()
        and all(type(row[k]) is kind for k, kind in _ROW.items())
    )


def check(
    name_or_path: str | Path, overrides: Iterable[str] = (), unset: Iterable[str] = ()
) -> Checked:
    """Return the record of a scenario (:func:`mtnftc.load_scenario`'s arguments).

    Builds the scenario (with SymPy) unless the same input was checked before by the
    same code (see the module's docstring); the warnings of the build are in the record,
    not issued.

    Raises
    ------
    ScenarioError
        As :func:`mtnftc.load_scenario`, with the same message.
    """
    data, source = scenario_dict(name_or_path, overrides, unset)
    key = _key(data, source)
    folder = _folder() if key is not None else None
    if folder is not None:
        found = _read(folder / f"{key}.json", key)
        if found is not None:
            return found
    from mtnftc.scenario.files import scenario_from_dict

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sc = scenario_from_dict(data, source)
    checked = Checked.of(sc, [str(w.message) for w in caught])
    if folder is not None:
        _write(folder, key, checked)
    return checked


def _key(data: dict, source: str) -> str | None:
    """Return the record's key, or None if the input cannot be keyed (a TOML date)."""
    environment = _environment()
    if environment is None:
        return None
    try:
        text = json.dumps([FORMAT, environment, source, data], allow_nan=True)
    except (TypeError, ValueError, RecursionError):
        return None
    return hashlib.sha256(text.encode("ascii")).hexdigest()


@functools.cache
def _environment() -> list | None:
    """Return the fingerprint of the code that builds a scenario, or None if unknown."""
    package = Path(__file__).resolve().parents[1]  # all of mtnftc, not the CLI alone
    digest = hashlib.sha256()
    files = sorted(p for p in package.rglob("*") if p.suffix in (".py", ".toml") and p.is_file())
    try:
        for path in files:
            content = path.read_bytes()
            name = path.relative_to(package).as_posix()
            digest.update(f"{name}\0{len(content)}\0".encode() + content)
        versions = {name: metadata.version(name) for name in LIBRARIES}
    except (OSError, metadata.PackageNotFoundError):
        return None
    return [digest.hexdigest(), sys.version, versions]


def _folder() -> Path | None:
    """Return the records' folder (created owner-only), or None if it cannot be used."""
    from mtnftc.simulation.engines import cache_subfolder

    return cache_subfolder("scenarios")


def _read(path: Path, key: str) -> Checked | None:
    try:
        record = json.loads(path.read_text("utf-8"))
    except (OSError, ValueError, RecursionError):
        return None
    if not isinstance(record, dict) or record.get("key") != key:
        return None
    found = Checked.from_dict(record.get("checked"))
    if found is not None:
        with contextlib.suppress(OSError):
            os.utime(path)  # recently used: pruned last
    return found


def _write(folder: Path, key: str, checked: Checked) -> None:
    text = json.dumps({"key": key, "checked": asdict(checked)}, allow_nan=True)
    with contextlib.suppress(OSError):  # a record that cannot be written is no error
        atomic_write_text(folder / f"{key}.json", text)
        _prune(folder)


def _prune(folder: Path) -> None:
    """Remove the least recently used records beyond :data:`MAX_RECORDS`."""
    records = list(folder.glob("*.json"))
    if len(records) <= MAX_RECORDS:
        return
    used = {}
    for path in records:
        with contextlib.suppress(OSError):
            used[path] = path.stat().st_mtime_ns
    for path in sorted(used, key=used.get)[: len(used) - MAX_RECORDS]:
        with contextlib.suppress(OSError):
            path.unlink()
