"""Safe parsing of model expressions into SymPy.

User text such as ``"0.1*x1*sin(x1)"`` is parsed with :mod:`ast` and walked
against an allow-list: numbers, declared names, ``+ - * / **``, unary signs and
a fixed set of functions. Each node is turned into a SymPy object directly;
nothing is ever passed to ``eval``, ``exec``, ``sympify`` or ``parse_expr``.
The parser is bounded in text length, nesting depth, node count and exponent
size, so no expression can hang it or exhaust memory. Every constant part is
evaluated in complex floating point as soon as it is built (bottom-up, never by
SymPy's ``evalf``, which can run for ever on ``exp(exp(exp(50)))``), and refused
unless it is a finite real number: the magnitude of every constant SymPy later
sees is bounded by that of a double.
"""

from __future__ import annotations

import ast
import cmath
import math
import warnings
from collections.abc import Iterable, Mapping

import sympy as sp

from mtnftc.errors import ExpressionError, one_line

__all__ = [
    "FUNCTIONS",
    "MAX_DEPTH",
    "MAX_EXPONENT",
    "MAX_LENGTH",
    "numeric_value",
    "parse_expression",
]

MAX_LENGTH = 2000
MAX_DEPTH = 40
MAX_NODES = 500
MAX_EXPONENT = 64
MAX_RATIONAL_BITS = 4096  # exact rationals raised to integer powers stay below this size

FUNCTIONS: Mapping[str, sp.Function] = {
    "sin": sp.sin,
    "cos": sp.cos,
    "tan": sp.tan,
    "exp": sp.exp,
    "log": sp.log,
    "sqrt": sp.sqrt,
    "tanh": sp.tanh,
    "sinh": sp.sinh,
    "cosh": sp.cosh,
    "atan": sp.atan,
    "abs": sp.Abs,
    "Abs": sp.Abs,
}
CONSTANTS: Mapping[str, sp.Expr] = {"pi": sp.pi, "E": sp.E}

_BINARY = {
    ast.Add: lambda a, b: a + b,
    ast.Sub: lambda a, b: a - b,
    ast.Mult: lambda a, b: a * b,
    ast.Div: lambda a, b: a / b,
}


def _describe(node: ast.AST) -> str:
    names = {
        ast.Attribute: "attribute access",
        ast.Subscript: "subscripts",
        ast.Lambda: "lambdas",
        ast.ListComp: "comprehensions",
        ast.GeneratorExp: "comprehensions",
        ast.SetComp: "comprehensions",
        ast.DictComp: "comprehensions",
        ast.Compare: "comparisons",
        ast.BoolOp: "boolean operators",
        ast.IfExp: "conditional expressions",
        ast.Starred: "starred arguments",
        ast.JoinedStr: "strings",
        ast.NamedExpr: "assignment expressions",
    }
    for kind, text in names.items():
        if isinstance(node, kind):
            return text
    if isinstance(node, ast.Constant):
        return f"constants of type {type(node.value).__name__}"
    if isinstance(node, ast.BinOp):
        return f"the operator {type(node.op).__name__}"
    return f"{type(node).__name__} syntax"


class _Builder:
    """Turn an allow-listed AST into a SymPy expression."""

    def __init__(self, symbols: Mapping[str, sp.Symbol]):
        self.symbols = symbols
        self.nodes = 0
        self.values: dict = {}  # the value of each constant part built so far

    def build(self, node: ast.AST, depth: int = 0) -> sp.Expr:
        self.nodes += 1
        if self.nodes > MAX_NODES:
            raise ExpressionError(f"expression has more than {MAX_NODES} parts")
        if depth > MAX_DEPTH:
            raise ExpressionError(f"expression is nested deeper than {MAX_DEPTH} levels")
        expr = self._build(node, depth)
        if expr.is_number:
            # Bottom-up: every constant part is a finite real before it is built upon,
            # so no later step (SymPy's included) meets an astronomically large number.
            self.value(expr, node)
        return expr

    def value(self, expr: sp.Expr, node: ast.AST | None = None) -> float:
        """Return the value of the constant ``expr``; refuse it unless finite and real."""
        if expr not in self.values:
            shown = ast.unparse(node) if node is not None else None
            self.values[expr] = _finite_real(expr, self.values, shown)
        return self.values[expr]

    def _build(self, node: ast.AST, depth: int) -> sp.Expr:
        if isinstance(node, ast.Constant):
            return self._constant(node)
        if isinstance(node, ast.Name):
            return self._name(node.id)
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.UAdd, ast.USub)):
            operand = self.build(node.operand, depth + 1)
            return -operand if isinstance(node.op, ast.USub) else operand
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Pow):
            return self._power(node, depth)
        if isinstance(node, ast.BinOp) and type(node.op) in _BINARY:
            left = self.build(node.left, depth + 1)
            right = self.build(node.right, depth + 1)
            if isinstance(node.op, ast.Div) and right.is_zero:
                raise ExpressionError("division by zero")
            return _BINARY[type(node.op)](left, right)
        if isinstance(node, ast.Call):
            return self._call(node, depth)
        raise ExpressionError(f"not allowed in an expression: {_describe(node)}")

    def _constant(self, node: ast.Constant) -> sp.Expr:
        value = node.value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ExpressionError(f"not allowed in an expression: {_describe(node)}")
        if isinstance(value, int):
            if abs(value) > 10**15:
                raise ExpressionError(f"integer literal {value} is too large")
            return sp.Integer(value)
        if not math.isfinite(value):
            raise ExpressionError("non-finite number in expression")
        return sp.Float(value)

    def _name(self, name: str) -> sp.Expr:
        if name in self.symbols:
            return self.symbols[name]
        if name in CONSTANTS:
            return CONSTANTS[name]
        allowed = ", ".join(sorted(self.symbols)) or "none"
        raise ExpressionError(f"unknown name {name!r} (allowed names here: {allowed})")

    def _power(self, node: ast.BinOp, depth: int) -> sp.Expr:
        base = self.build(node.left, depth + 1)
        exponent = self.build(node.right, depth + 1)
        if not exponent.is_number:
            raise ExpressionError("exponents must be numbers")
        power = self.value(exponent)  # finite and real, checked when it was built
        if abs(power) > MAX_EXPONENT:
            shown = one_line(sp.sstr(exponent), 40)
            raise ExpressionError(f"exponent {shown} exceeds the limit of {MAX_EXPONENT}")
        if base.is_number and abs(self.value(base)) > 1e15:
            raise ExpressionError("power of a number too large")
        if base.is_zero and power < 0:
            raise ExpressionError("division by zero")
        if isinstance(base, sp.Rational) and isinstance(exponent, sp.Integer):
            # exact arithmetic: (p/q)**k has k times the digits of p/q
            bits = max(int(base.p).bit_length(), int(base.q).bit_length()) * abs(int(exponent))
            if bits > MAX_RATIONAL_BITS:
                raise ExpressionError("power of a number too large (too many digits)")
        return base**exponent

    def _call(self, node: ast.Call, depth: int) -> sp.Expr:
        if not isinstance(node.func, ast.Name):
            what = _describe(node.func)
            raise ExpressionError(f"not allowed in an expression: calls through {what}")
        name = node.func.id
        if name not in FUNCTIONS:
            known = ", ".join(sorted(FUNCTIONS))
            raise ExpressionError(f"unknown function {name!r} (allowed: {known})")
        if node.keywords:
            raise ExpressionError("keyword arguments are not allowed")
        if len(node.args) != 1:
            raise ExpressionError(f"{name}() takes exactly one argument")
        arg = node.args[0]
        if isinstance(arg, ast.Starred):
            raise ExpressionError("starred arguments are not allowed")
        return FUNCTIONS[name](self.build(arg, depth + 1))


_NUMERIC = {
    sp.sin: cmath.sin,
    sp.cos: cmath.cos,
    sp.tan: cmath.tan,
    sp.exp: cmath.exp,
    sp.log: cmath.log,
    sp.tanh: cmath.tanh,
    sp.sinh: cmath.sinh,
    sp.cosh: cmath.cosh,
    sp.atan: cmath.atan,
    sp.Abs: abs,
    sp.sign: lambda z: complex(0 if z == 0 else z / abs(z)),
}
_NOT_FINITE = {sp.zoo: complex("nan"), sp.oo: complex("inf"), -sp.oo: complex("-inf")}


def _numeric(expr: sp.Expr, known: Mapping | None = None) -> complex:
    """Evaluate a constant expression in complex floating point (never SymPy's ``evalf``).

    Raises ``TypeError``, ``ValueError``, ``OverflowError`` or ``ZeroDivisionError`` when
    it cannot; ``known`` maps already evaluated parts to their values.
    """
    if known and expr in known:
        return complex(known[expr])
    if expr is sp.pi:
        return complex(math.pi)
    if expr is sp.E:
        return complex(math.e)
    if expr is sp.I:
        return 1j
    if expr in _NOT_FINITE:
        return _NOT_FINITE[expr]
    if isinstance(expr, sp.Rational):
        return complex(int(expr.p) / int(expr.q))
    if isinstance(expr, sp.Number):
        return complex(float(expr))
    args = [_numeric(a, known) for a in expr.args]
    if isinstance(expr, sp.Add):
        return complex(sum(args))
    if isinstance(expr, sp.Mul):
        return complex(math.prod(args))
    if isinstance(expr, sp.Pow):
        return complex(args[0] ** args[1])
    if expr.func in _NUMERIC and len(args) == 1:
        return complex(_NUMERIC[expr.func](*args))
    raise TypeError(f"cannot evaluate {expr.func}")


def numeric_value(expr: sp.Expr) -> complex:
    """Return the value of a constant expression in complex floating point, never hanging.

    The result is ``nan`` when it cannot be evaluated (an unknown function, an
    overflow, a pole); callers test it with :func:`cmath.isfinite` and its ``imag``.
    """
    try:
        return _numeric(expr)
    except (TypeError, ValueError, OverflowError, ZeroDivisionError, RecursionError):
        return complex("nan")


def is_finite_real(value: complex) -> bool:
    """Return whether ``value`` (from :func:`numeric_value`) is a finite real number."""
    return cmath.isfinite(value) and abs(value.imag) <= 1e-12 * max(1.0, abs(value))


def _finite_real(expr: sp.Expr, known: Mapping | None = None, text: str | None = None) -> float:
    """Return the value of the constant ``expr``, or refuse it with a one-line error."""
    shown = one_line(text or sp.sstr(expr), 40)
    try:
        value = _numeric(expr, known)
    except OverflowError:
        raise ExpressionError(f"{shown} is not finite (too large)") from None
    except (TypeError, ValueError, ZeroDivisionError):
        raise ExpressionError(f"{shown} is not a finite real number") from None
    if cmath.isinf(value):
        raise ExpressionError(f"{shown} is not finite (too large)")
    if not is_finite_real(value):
        raise ExpressionError(f"{shown} is not a finite real number")
    return value.real


def _check_constants(expr: sp.Expr) -> None:
    """Refuse constant parts that are not finite reals, such as exp(1000) or (-8)**(1/3).

    They are evaluated in floating point: sympy's ``evalf`` can take forever on
    ``exp(exp(exp(50)))``.
    """
    pending = [expr]
    while pending:
        sub = pending.pop()
        if isinstance(sub, sp.Number) or not sub.args:
            continue
        if not sub.is_number:
            pending.extend(sub.args)
            continue
        _finite_real(sub)


def symbols_for(names: Iterable[str]) -> dict[str, sp.Symbol]:
    """Return real SymPy symbols for ``names`` (the ones mtnftc uses everywhere)."""
    return {name: sp.Symbol(name, real=True) for name in names}


def parse_expression(text: object, names: Iterable[str]) -> sp.Expr:
    """Parse ``text`` into a SymPy expression over the allowed ``names``.

    Parameters
    ----------
    text
        The expression, a ``str`` (or a plain number).
    names
        The variable names allowed in it, for instance ``["x1", "x2"]``.

    Returns
    -------
    sympy.Expr
        The expression, built from real symbols named as in ``names``.

    Raises
    ------
    ExpressionError
        If the text is not a valid, allowed, finite expression.
    """
    symbols = symbols_for(names)
    if isinstance(text, bool):
        raise ExpressionError("expected an expression (a string or a number), got a boolean")
    if isinstance(text, (int, float)):
        text = repr(float(text)) if isinstance(text, float) else str(text)
    if not isinstance(text, str):
        raise ExpressionError(f"expected an expression string, got {type(text).__name__}")
    if len(text) > MAX_LENGTH:
        raise ExpressionError(f"expression longer than {MAX_LENGTH} characters")
    if not text.strip():
        raise ExpressionError("empty expression")
    if "\x00" in text:
        raise ExpressionError("expression contains a NUL character")
    # A cheap bound before ast.parse, whose own recursion could otherwise blow up.
    if text.count("(") > MAX_DEPTH * 4:
        raise ExpressionError(f"expression is nested deeper than {MAX_DEPTH} levels")
    try:
        with warnings.catch_warnings():  # "invalid decimal literal" and the like
            warnings.simplefilter("ignore", SyntaxWarning)
            tree = ast.parse(text.strip(), mode="eval")
    except (SyntaxError, ValueError, RecursionError, MemoryError) as exc:
        msg = one_line(getattr(exc, "msg", None) or "invalid syntax")
        shown = one_line(repr(text.strip()), 60)
        raise ExpressionError(f"cannot parse {shown}: {msg}") from None
    builder = _Builder(symbols)
    try:
        expr = builder.build(tree.body)
    except RecursionError:
        raise ExpressionError(f"expression is nested deeper than {MAX_DEPTH} levels") from None
    _check_result(expr)
    return expr


def _check_result(expr: sp.Expr) -> None:
    """Refuse a built expression that is not finite and real, or whose numbers are absurd."""
    if expr.has(sp.zoo, sp.oo, -sp.oo, sp.nan):
        raise ExpressionError("expression is not finite (division by zero?)")
    if expr.has(sp.I):
        raise ExpressionError("expression is not real")
    for power in expr.atoms(sp.Pow):
        # sympy merges nested powers, (x**64)**64 = x**4096: bound the result too.
        if power.exp.is_number and abs(_finite_real(power.exp)) > MAX_EXPONENT:
            shown = one_line(sp.sstr(power.exp), 40)
            raise ExpressionError(f"exponent {shown} exceeds the limit of {MAX_EXPONENT}")
    _check_constants(expr)
    for number in expr.atoms(sp.Number):
        try:
            too_large = abs(float(number)) > 1e300
        except OverflowError:
            too_large = True
        if too_large:
            raise ExpressionError("a number in the expression is too large")
