"""The axes of a sweep: grids (``values``, ``range``) and seeded random draws.

An axis names one scenario key path and how its values are made:

* ``values = [...]``: the listed values;
* ``range = {start, stop, num, scale}``: ``num`` points from ``start`` to ``stop``
  (both included), evenly spaced (``scale = "lin"``, the default) or geometrically
  (``"log"``);
* ``uniform = [low, high]``, ``loguniform = [low, high]``, ``normal = {mean, std}``,
  ``integers = [low, high]`` (both included), ``choice = [...]``: a random draw.

A grid axis is combined with the others (product or zip); a random axis is drawn
anew for every variant, from that variant's seed. Under Latin-hypercube or Sobol
sampling every axis is a distribution over the unit interval (:meth:`Axis.from_unit`):
a range is uniform (or log-uniform) between its ends, a list of values a choice.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from numbers import Integral, Real

import numpy as np

from mtnftc.errors import ScenarioError

__all__ = ["GRID", "KINDS", "RANDOM", "Axis", "parse_axis"]

GRID = ("values", "range")
RANDOM = ("uniform", "loguniform", "normal", "integers", "choice")
KINDS = GRID + RANDOM
MAX_GRID = 10_000_000  # points of one range
INT64 = (-(2**63), 2**63 - 1)  # an integer axis's column (and its parameter arrays) is int64


def _is_number(x: object) -> bool:
    return isinstance(x, Real) and not isinstance(x, bool)


@dataclass(frozen=True, eq=False)
class Axis:
    """One swept key path.

    Parameters
    ----------
    path
        The scenario key path (``actuators.faults[0].time``), in the ``--set`` grammar.
    kind
        One of :data:`KINDS`.
    args
        The values (``values``, ``choice``); ``(start, stop, num, log)`` (``range``);
        ``(low, high)`` or ``(mean, std)`` (the draws).
    """

    path: str
    kind: str
    args: tuple

    @property
    def random(self) -> bool:
        """Whether the axis is drawn per variant (rather than a grid)."""
        return self.kind in RANDOM

    @property
    def numeric(self) -> bool:
        """Whether every value the axis can take is a real number (not a bool)."""
        if self.kind in ("values", "choice"):
            return all(_is_number(v) for v in self.args)
        return True

    @property
    def integral(self) -> bool:
        """Whether every value is an integer (the column is then int64)."""
        if self.kind in ("values", "choice"):
            return all(isinstance(v, Integral) and not isinstance(v, bool) for v in self.args)
        return self.kind == "integers"

    def finite_values(self) -> list | None:
        """Return every value the axis can take, if there are few, else None."""
        if self.kind in ("values", "choice"):
            return list(self.args)
        if self.kind == "range":
            return self.grid() if self.args[2] <= 1000 else None
        if self.kind == "integers" and self.args[1] - self.args[0] < 1000:
            return list(range(self.args[0], self.args[1] + 1))
        return None

    def grid(self) -> list:
        """Return the values of a grid axis."""
        if self.kind == "values":
            return list(self.args)
        start, stop, num, log = self.args
        pts = np.geomspace(start, stop, num) if log else np.linspace(start, stop, num)
        return [float(x) for x in pts]

    def draw(self, rng: np.random.Generator):
        """Return one random value of a random axis."""
        a = self.args
        if self.kind == "uniform":
            return float(rng.uniform(a[0], a[1]))
        if self.kind == "loguniform":
            return float(math.exp(rng.uniform(math.log(a[0]), math.log(a[1]))))
        if self.kind == "normal":
            return float(rng.normal(a[0], a[1]))
        if self.kind == "integers":
            return int(rng.integers(a[0], a[1], endpoint=True))
        return a[int(rng.integers(len(a)))]

    def from_unit(self, u: float):
        """Return the value at quantile ``u`` in [0, 1) (Latin hypercube, Sobol)."""
        from scipy.stats import norm

        a = self.args
        if self.kind in ("values", "choice"):
            return a[min(int(u * len(a)), len(a) - 1)]
        if self.kind == "integers":
            return int(a[0] + min(int(u * (a[1] - a[0] + 1)), a[1] - a[0]))
        if self.kind == "normal":
            return float(a[0] + a[1] * norm.ppf(min(max(u, 1e-12), 1 - 1e-12)))
        low, high = a[:2]
        log = self.kind == "loguniform" or (self.kind == "range" and a[3])
        if log:
            return float(math.exp(math.log(low) + u * (math.log(high) - math.log(low))))
        return float(low + u * (high - low))

    def to_unit(self, values) -> np.ndarray:
        """Return the quantiles in [0, 1] of ``values`` (the inverse of :meth:`from_unit`)."""
        from scipy.stats import norm

        a, v = self.args, np.asarray(values)
        if self.kind in ("values", "choice"):
            index = {json_key(x): i for i, x in enumerate(a)}
            return (np.asarray([index[json_key(x)] for x in v.tolist()]) + 0.5) / len(a)
        v = v.astype(float)
        if self.kind == "integers":
            return (v - a[0] + 0.5) / (a[1] - a[0] + 1)
        if self.kind == "normal":
            return norm.cdf((v - a[0]) / a[1])
        low, high = a[:2]
        if self.kind == "loguniform" or (self.kind == "range" and a[3]):
            return (np.log(v) - math.log(low)) / (math.log(high) - math.log(low))
        return (v - low) / (high - low) if high != low else np.full(v.shape, 0.5)

    def describe(self) -> dict:
        """Return the axis as plain data (for the manifest and the spec's digest)."""
        return {"path": self.path, "kind": self.kind, "args": list(self.args)}


def json_key(value) -> str:
    """Return ``value`` as canonical JSON text (to compare tables and lists)."""
    if isinstance(value, str):
        try:
            value = json.loads(value)  # a JSON column's text
        except ValueError:
            pass
    return json.dumps(value, sort_keys=True)


def _number(value: object, key: str) -> float:
    if not _is_number(value):
        raise ScenarioError(f"expected a finite number, got {value!r}", key=key)
    try:
        number = float(value)
    except OverflowError:  # an integer beyond the largest float
        reason = "expected a finite number, got an integer beyond the float range"
        raise ScenarioError(reason, key=key) from None
    if not math.isfinite(number):
        raise ScenarioError(f"expected a finite number, got {value!r}", key=key)
    return number


def _in_int64(values, key: str) -> None:
    """Refuse an integer outside int64: the axis's column and parameter arrays are int64."""
    for i, x in enumerate(values):
        if isinstance(x, int) and not isinstance(x, bool) and not INT64[0] <= x <= INT64[1]:
            shown = f"{x:.3e}".replace("e+", "e")
            raise ScenarioError(
                f"the integer {shown} is outside the 64-bit range (|x| < 2**63)",
                key=f"{key}[{i}]",
            )


def _pair(value: object, key: str, what: str) -> tuple[float, float]:
    if not isinstance(value, list) or len(value) != 2:
        raise ScenarioError(f"expected [{what}], got {value!r}", key=key)
    low, high = (_number(x, key) for x in value)
    if not low < high:
        raise ScenarioError(f"expected low < high, got [{low:g}, {high:g}]", key=key)
    return low, high


def _range(value: object, key: str) -> tuple:
    if not isinstance(value, dict):
        raise ScenarioError("expected a table {start, stop, num, scale}", key=key)
    unknown = sorted(set(value) - {"start", "stop", "num", "scale"})
    if unknown:
        raise ScenarioError(
            f"unknown key {unknown[0]!r} (allowed: start, stop, num, scale)", key=key
        )
    for name in ("start", "stop", "num"):
        if name not in value:
            raise ScenarioError("missing required key", key=f"{key}.{name}")
    start, stop = _number(value["start"], f"{key}.start"), _number(value["stop"], f"{key}.stop")
    num = value["num"]
    if not isinstance(num, int) or isinstance(num, bool) or not 1 <= num <= MAX_GRID:
        raise ScenarioError(f"expected an integer in 1..{MAX_GRID}, got {num!r}", key=f"{key}.num")
    scale = value.get("scale", "lin")
    if scale not in ("lin", "log"):
        raise ScenarioError(f"must be lin or log, got {scale!r}", key=f"{key}.scale")
    if scale == "log" and (start <= 0 or stop <= 0):
        raise ScenarioError("a log range needs start > 0 and stop > 0", key=key)
    return (start, stop, num, scale == "log")


def _args(kind: str, value: object, key: str) -> tuple:
    if kind in ("values", "choice"):
        if not isinstance(value, list) or not value:
            raise ScenarioError("expected a non-empty array", key=key)
        _in_int64(value, key)
        return tuple(value)
    if kind == "range":
        return _range(value, key)
    if kind == "uniform":
        return _pair(value, key, "low, high")
    if kind == "loguniform":
        low, high = _pair(value, key, "low, high")
        if low <= 0:
            raise ScenarioError(f"expected low > 0, got {low:g}", key=key)
        return (low, high)
    if kind == "integers":
        if (
            not isinstance(value, list)
            or len(value) != 2
            or not all(isinstance(x, int) and not isinstance(x, bool) for x in value)
        ):
            raise ScenarioError(f"expected [low, high] integers, got {value!r}", key=key)
        _in_int64(value, key)
        if value[0] > value[1]:
            raise ScenarioError(f"expected low <= high, got {value!r}", key=key)
        return tuple(value)
    if not isinstance(value, dict) or set(value) != {"mean", "std"}:  # normal
        raise ScenarioError("expected a table {mean, std}", key=key)
    mean, std = _number(value["mean"], f"{key}.mean"), _number(value["std"], f"{key}.std")
    if std <= 0:
        raise ScenarioError(f"must be > 0, got {std:g}", key=f"{key}.std")
    return (mean, std)


def parse_axis(table: object, key: str) -> Axis:
    """Return the :class:`Axis` of one ``[[axis]]`` table (``key`` names it in errors)."""
    if not isinstance(table, dict):
        raise ScenarioError("expected a table", key=key)
    unknown = sorted(set(table) - {"path", *KINDS})
    if unknown:
        allowed = ", ".join(("path", *KINDS))
        raise ScenarioError(f"unknown key {unknown[0]!r} (allowed: {allowed})", key=key)
    path = table.get("path")
    if not isinstance(path, str) or not path.strip():
        raise ScenarioError("missing required key (a scenario key path)", key=f"{key}.path")
    kinds = [k for k in KINDS if k in table]
    if len(kinds) != 1:
        raise ScenarioError(
            f"give exactly one of {', '.join(KINDS)}, got {len(kinds)}", key=f"{key}"
        )
    kind = kinds[0]
    return Axis(path.strip(), kind, _args(kind, table[kind], f"{key}.{kind}"))
