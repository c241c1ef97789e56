"""The switched strict-feedback plant class, (1).

In mode k:

    x_i' = h_{i,k}(x_1, .., x_i) x_{i+1} + l_{i,k}(x_1, .., x_i),   i < n,
    x_n' = sum_j hbar_{n_j,k} v_j + l_{n,k}(x) + K(t - T) E(x),

with ``K(t - T)`` the step that switches the external fault ``E`` on at ``T``.

Model functions are SymPy expressions; they are parsed from text by the safe
parser of :mod:`mtnftc._base.expr` when given as strings.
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

__all__ = ["ExternalFault", "Mode", "Plant", "state_names"]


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
            if value != 0:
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
    """

    modes: tuple
    x0: tuple
    external_fault: ExternalFault | None = None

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
