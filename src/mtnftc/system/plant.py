"""The switched strict-feedback plant class, (1).

In mode k:

    x_i' = h_{i,k}(x_1, .., x_i) x_{i+1} + l_{i,k}(x_1, .., x_i),   i < n,
    x_n' = sum_j hbar_{n_j,k} v_j + l_{n,k}(x) + K(t - T) E(x),

with ``K(t - T)`` the step that switches the external fault ``E`` on at ``T``.

Model functions are SymPy expressions; they are parsed from text by the safe
parser of :mod:`mtnftc._base.expr` when given as strings.

A plant may name its states, inputs and modes and give the units of its states and
inputs (:data:`LABEL_FIELDS`): figures and tables show them; the model's expressions, the
series and their CSV columns keep the canonical ``x1..xn`` and ``u1..up``.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import sympy as sp
from sympy.core.function import AppliedUndef

from mtnftc._base import checks as v
from mtnftc._base.expr import is_finite_real, numeric_value, parse_expression, symbols_for
from mtnftc.errors import ScenarioError

__all__ = ["LABEL_FIELDS", "ExternalFault", "Mode", "Plant", "state_names"]

# The plant's labels: field -> (what it labels, how many: "n", "p" or "s", may be empty)
LABEL_FIELDS = {
    "names": ("state names", "n", False),
    "units": ("state units", "n", True),
    "input_names": ("input names", "p", False),
    "input_units": ("input units", "p", True),
    "mode_names": ("mode names", "s", False),
}
MAX_LABEL_LENGTH = 60


def state_names(n: int) -> list[str]:
    """Return the state names ``x1..xn``."""
    return [f"x{i}" for i in range(1, n + 1)]


def as_expression(value: object, names: Sequence[str], key: str) -> sp.Expr:
    """Return ``value`` (text, number or SymPy expression) as an expression over ``names``."""
    if isinstance(value, sp.Basic):
        return _sympy_expression(value, names, key)
    try:
        return parse_expression(value, names)
    except ScenarioError as exc:
        raise exc.at(key) from None


def _sympy_expression(expr: sp.Basic, names: Sequence[str], key: str) -> sp.Expr:
    """Check a SymPy expression given through the API; its symbols are matched by name."""
    if not isinstance(expr, sp.Expr) or isinstance(expr, sp.MatrixBase):
        raise ScenarioError(f"expected a scalar expression, got {type(expr).__name__}", key=key)
    symbols = symbols_for(names)
    extra = sorted(str(s) for s in expr.free_symbols if str(s) not in symbols)
    if extra:
        raise ScenarioError(
            f"depends on {', '.join(extra)}, allowed here: {', '.join(names)}", key=key
        )
    expr = expr.xreplace({s: symbols[str(s)] for s in expr.free_symbols})
    if expr.atoms(AppliedUndef):
        raise ScenarioError("contains an undefined function", key=key)
    if expr.has(sp.zoo, sp.oo, -sp.oo, sp.nan, sp.I):
        raise ScenarioError("expression is not finite and real", key=key)
    return expr


def _expressions(values: object, count: int, names_of, key: str) -> tuple[sp.Expr, ...]:
    if isinstance(values, (str, bytes)) or not isinstance(values, Sequence):
        raise ScenarioError("expected a list of expressions", key=key)
    if len(values) != count:
        what = "n - 1" if key == "h" else "n"
        raise ScenarioError(
            f"expected {what} = {count} expressions (l has {count + (key == 'h')}), "
            f"got {len(values)}",
            key=key,
        )
    return tuple(as_expression(e, names_of(i), f"{key}[{i}]") for i, e in enumerate(values))


ZERO_AT_ORIGIN = 1e-12  # |l_i(0)| at most this counts as l_i(0) = 0 (see _is_zero)


def _is_zero(value: sp.Expr) -> bool:
    """Return whether the constant ``value`` (an ``l_i`` at ``x = 0``) is zero.

    Compared as a number: ``0.0`` and ``0.0 + sin(x1)`` give SymPy Floats, which SymPy
    no longer equals to the integer 0, and the parser folds decimal numbers in floating
    point (``0.1 + 0.2 - 0.3`` is 5.6e-17). So ``|l_i(0)| <= ZERO_AT_ORIGIN`` counts as
    zero: the rounding of decimal numbers, far below any term the loop could resolve.
    A value that is not a finite real number (``zoo``) is not zero.
    """
    if value == 0:
        return True
    if not value.is_number:
        return False
    number = numeric_value(value)
    return is_finite_real(number) and abs(number.real) <= ZERO_AT_ORIGIN


@dataclass(frozen=True)
class Mode:
    """One subsystem k of the switched plant.

    Parameters
    ----------
    h
        ``h_{1,k} .. h_{n-1,k}``: ``h[i-1]`` may depend on ``x1..xi`` only.
    l
        ``l_{1,k} .. l_{n,k}``: ``l[i-1]`` may depend on ``x1..xi`` only, with ``l(0) = 0``.
    hbar
        The known input gains ``hbar_{n_1,k} .. hbar_{n_p,k}``.
    """

    h: tuple
    l: tuple  # noqa: E741 - the paper's symbol
    hbar: tuple

    def __post_init__(self) -> None:
        if isinstance(self.l, (str, bytes)) or not isinstance(self.l, Sequence):
            raise ScenarioError("expected a list of n expressions", key="l")
        n = len(self.l)
        if n < 2:
            raise ScenarioError(f"the plant needs n >= 2 states, got n = {n}", key="l")
        names = state_names(n)
        prefix = lambda i: names[: i + 1]  # noqa: E731 - strict-feedback structure
        h = _expressions(self.h, n - 1, prefix, "h")
        l_ = _expressions(self.l, n, prefix, "l")
        hbar = v.vector(self.hbar, "hbar")
        if not hbar:
            raise ScenarioError("needs at least one actuator gain", key="hbar")
        origin = dict.fromkeys(symbols_for(names).values(), 0)
        for i, expr in enumerate(h):
            value = expr.subs(origin)
            # numeric_value, not SymPy's evalf: h = exp(exp(exp(50 + x1))) would hang that
            number = numeric_value(value) if value.is_number else None
            if number is not None and not is_finite_real(number):
                raise ScenarioError("h_i(0) is not a finite real number", key=f"h[{i}]")
            if number is not None and number.real <= 0:
                shown = sp.sstr(value) if len(sp.sstr(value)) <= 40 else f"{number.real:g}"
                raise ScenarioError(
                    f"h_i must be > 0 (Assumption 1), got h_i(0) = {shown}", key=f"h[{i}]"
                )
        for i, expr in enumerate(l_):
            value = expr.subs(origin)
            if not _is_zero(value):
                raise ScenarioError(
                    f"the plant class needs l_i(0) = 0, got {sp.sstr(value)}", key=f"l[{i}]"
                )
        object.__setattr__(self, "h", h)
        object.__setattr__(self, "l", l_)
        object.__setattr__(self, "hbar", hbar)

    @property
    def n(self) -> int:
        """Number of states."""
        return len(self.l)

    @property
    def p(self) -> int:
        """Number of actuators."""
        return len(self.hbar)


@dataclass(frozen=True)
class ExternalFault:
    """The external fault ``K(t - T) E(x)`` entering the last state equation, (1)-(2).

    Parameters
    ----------
    E
        Expression over ``x1..xn``.
    time
        The onset ``T >= 0``.
    """

    E: object
    time: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "time", v.nonnegative(self.time, "time"))

    def bind(self, n: int) -> ExternalFault:
        """Return a copy whose ``E`` is an expression checked against ``n`` states."""
        expr = as_expression(self.E, state_names(n), "E")
        return ExternalFault(expr, v.nonnegative(self.time, "time"))


@dataclass(frozen=True)
class Plant:
    """The switched plant: its modes, initial state and external fault.

    Parameters
    ----------
    modes
        The subsystems, ``modes[k-1]`` for mode ``k``; all with the same n and p.
    x0
        Initial state ``x(0)``.
    external_fault
        The external fault, or ``None``.
    names, units
        The states' names and units, n each (``()``: ``x1..xn``, no units); plain text,
        one line, at most 60 characters; a unit may be ``""`` (none).
    input_names, input_units
        The inputs' (actuators') names and units, p each (``()``: ``u1..up``).
    mode_names
        The modes' names, s of them (``()``: ``1..s``).
    """

    modes: tuple
    x0: tuple
    external_fault: ExternalFault | None = None
    names: tuple = ()
    units: tuple = ()
    input_names: tuple = ()
    input_units: tuple = ()
    mode_names: tuple = ()

    def __post_init__(self) -> None:
        modes = tuple(self.modes)
        if not modes:
            raise ScenarioError("needs at least one mode", key="modes")
        for k, mode in enumerate(modes):
            if not isinstance(mode, Mode):
                got = type(mode).__name__
                raise ScenarioError(f"expected a Mode, got {got}", key=f"modes[{k}]")
            if mode.n != modes[0].n:
                raise ScenarioError(
                    f"has {mode.n} functions (n = {mode.n}), modes[0].l has {modes[0].n}",
                    key=f"modes[{k}].l",
                )
            if mode.p != modes[0].p:
                raise ScenarioError(
                    f"has {mode.p} input gains, modes[0].hbar has {modes[0].p}",
                    key=f"modes[{k}].hbar",
                )
        object.__setattr__(self, "modes", modes)
        object.__setattr__(self, "x0", v.vector(self.x0, "x0", modes[0].n))
        if self.external_fault is not None:
            try:
                bound = self.external_fault.bind(self.n)
            except ScenarioError as exc:
                raise exc.at("external_fault") from None
            object.__setattr__(self, "external_fault", bound)
        counts = {"n": self.n, "p": self.p, "s": self.s}
        for name, (what, count, may_be_empty) in LABEL_FIELDS.items():
            value = _labels(getattr(self, name), what, counts[count], count, may_be_empty, name)
            object.__setattr__(self, name, value)

    def state_name(self, i: int) -> str:
        """Return the name of state ``i`` (1-based): its given name, or ``x<i>``."""
        return self.names[i - 1] if self.names else f"x{i}"

    def state_unit(self, i: int) -> str:
        """Return the unit of state ``i`` (1-based), ``""`` if none is given."""
        return self.units[i - 1] if self.units else ""

    def input_name(self, j: int) -> str:
        """Return the name of input ``j`` (1-based): its given name, or ``u<j>``."""
        return self.input_names[j - 1] if self.input_names else f"u{j}"

    def input_unit(self, j: int) -> str:
        """Return the unit of input ``j`` (1-based), ``""`` if none is given."""
        return self.input_units[j - 1] if self.input_units else ""

    def mode_name(self, k: int) -> str:
        """Return the name of mode ``k`` (1-based): its given name, or ``str(k)``."""
        return self.mode_names[k - 1] if self.mode_names else str(k)

    def mode_label(self, k: int) -> str:
        """Return mode ``k`` for a table or axis: ``"3"``, or ``"heating (3)"`` with names."""
        return f"{self.mode_names[k - 1]} ({k})" if self.mode_names else str(k)

    def input_values(self, values: Sequence[float], spec: str = ".4g") -> str:
        """Return one number per input for a line of text, formatted with ``spec``.

        ``"3.545, 1.2"``; with input names or units each is named and has its unit:
        ``"pump 3.545 L/s, valve 1.2"``. The numbers are the same either way.
        """
        parts = []
        for j, x in enumerate(values, start=1):
            text = format(x, spec)
            if self.input_names:
                text = f"{self.input_name(j)} {text}"
            unit = self.input_unit(j)
            parts.append(f"{text} {unit}" if unit else text)
        return ", ".join(parts)

    @property
    def n(self) -> int:
        """Number of states."""
        return self.modes[0].n

    @property
    def p(self) -> int:
        """Number of actuators."""
        return self.modes[0].p

    @property
    def s(self) -> int:
        """Number of modes."""
        return len(self.modes)


def _labels(
    value: object, what: str, count: int, symbol: str, may_be_empty: bool, key: str
) -> tuple[str, ...]:
    """Return ``value`` as a tuple of ``count`` one-line labels (or ``()``, the default)."""
    if value is None:  # through the API: the default
        return ()
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
        got = type(value).__name__
        raise ScenarioError(f"expected a list of {symbol} = {count} {what}, got {got}", key=key)
    if len(value) == 0:
        return ()
    if len(value) != count:
        raise ScenarioError(f"expected {symbol} = {count} {what}, got {len(value)}", key=key)
    for i, label in enumerate(value):
        if not isinstance(label, str):
            got = type(label).__name__
            raise ScenarioError(f"expected a string, got {got}", key=f"{key}[{i}]")
        if not label.strip() and not (may_be_empty and label == ""):
            raise ScenarioError("must not be blank", key=f"{key}[{i}]")
        if not label.isprintable() or label != label.strip():
            reason = "must be one line of printable text without surrounding spaces"
            raise ScenarioError(reason, key=f"{key}[{i}]")
        if len(label) > MAX_LABEL_LENGTH:
            raise ScenarioError(
                f"longer than {MAX_LABEL_LENGTH} characters ({len(label)})", key=f"{key}[{i}]"
            )
    return tuple(value)


@functools.lru_cache(maxsize=4096)
def value_at(expr, point: tuple, names: tuple | None = None) -> complex:
    """Return ``expr`` at ``point`` (states x1.. or ``names``), with the safe evaluator.

    Memoised: a batch builds thousands of variants of one scenario, and SymPy's ``subs``
    costs a millisecond.
    """
    if not expr.free_symbols:
        return numeric_value(expr)
    names = names or tuple(state_names(len(point)))
    values = dict(zip(symbols_for(names).values(), point, strict=True))
    return numeric_value(expr.subs(values))
