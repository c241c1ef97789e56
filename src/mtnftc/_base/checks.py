"""Small checks shared by the configuration objects.

Each raises :class:`~mtnftc.errors.ScenarioError` naming the field, so that the
same message reaches a user of the Python API and of a scenario file (where the
loader prefixes the key path and the file name).
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from numbers import Integral, Real

from mtnftc.errors import ScenarioError


def real(value: object, key: str) -> float:
    """Return ``value`` as a finite float, or raise naming ``key``."""
    if type(value) is float:  # the common case, without the ABC check (a batch checks many)
        out = value
    elif isinstance(value, bool) or not isinstance(value, Real):
        raise ScenarioError(f"expected a number, got {_kind(value)}", key=key)
    else:
        try:
            out = float(value)
        except OverflowError:  # an integer too large for a float
            raise ScenarioError("must be finite, got a number too large", key=key) from None
    if not math.isfinite(out):
        raise ScenarioError(f"must be finite, got {out}", key=key)
    return out


def positive(value: object, key: str) -> float:
    """Return ``value`` as a finite float > 0."""
    out = real(value, key)
    if out <= 0:
        raise ScenarioError(f"must be > 0, got {out:g}", key=key)
    return out


TINY = sys.float_info.min
"""The smallest normal double (2.2e-308); below it a number loses precision (subnormal)."""
HUGE = sys.float_info.max
"""The largest double (1.8e308)."""


def divisor(value: object, key: str, formula: str) -> float:
    """Return ``value`` as a float > 0 that a formula divides by: a normal double.

    A subnormal number (below :data:`TINY`) has lost precision, and its reciprocal
    overflows for most of them (``1 / 1e-320`` is ``inf``); ``formula`` says where the
    value divides.
    """
    out = positive(value, key)
    if out < TINY:
        raise ScenarioError(
            f"{out:g} is below the smallest normal double ({TINY:.4g}), and {formula} "
            "divides by it",
            key=key,
        )
    return out


def nonnegative(value: object, key: str) -> float:
    """Return ``value`` as a finite float >= 0."""
    out = real(value, key)
    if out < 0:
        raise ScenarioError(f"must be >= 0, got {out:g}", key=key)
    return out


def integer(value: object, key: str, *, low: int | None = None, high: int | None = None) -> int:
    """Return ``value`` as an int within ``[low, high]``."""
    if type(value) is not int and (isinstance(value, bool) or not isinstance(value, Integral)):
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        else:
            raise ScenarioError(f"expected an integer, got {_kind(value)}", key=key)
    if low is not None and value < low:
        raise ScenarioError(f"must be >= {low}, got {value}", key=key)
    if high is not None and value > high:
        raise ScenarioError(f"must be <= {high}, got {value}", key=key)
    return int(value)


def vector(
    value: object, key: str, length: int | None = None, *, check=real, broadcast: bool = False
) -> tuple:
    """Return ``value`` as a tuple of checked numbers (a scalar broadcasts if allowed)."""
    if broadcast and length is not None and not isinstance(value, (list, tuple)):
        value = [value] * length
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
        raise ScenarioError(f"expected a list, got {_kind(value)}", key=key)
    if length is not None and len(value) != length:
        raise ScenarioError(f"expected {length} values, got {len(value)}", key=key)
    return tuple(check(v, f"{key}[{i}]") for i, v in enumerate(value))


def _kind(value: object) -> str:
    if isinstance(value, str):
        shown = value if len(value) <= 30 else value[:27] + "..."
        return f"the string {shown!r}"
    return type(value).__name__
