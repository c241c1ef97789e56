"""The per-structure model function: the only compiled code that depends on a scenario.

A scenario's *model* is its plant expressions ``h_{i,k}``, ``l_{i,k}`` (every mode),
its external fault ``E(x)`` and its reference ``y_d(t)`` with the derivatives the
controller needs. Their numbers are lifted out as run-time constants (every number
but the exponents of powers, which stay structure: ``x**2`` is printed as a product):
``0.1*cos(x1) + 0.8`` becomes ``p[o]*cos(x1) + p[o+1]``. What remains, the *shape*,
is what gets compiled, so

* modes of one shape share one branch of code (a scenario with 50 modes of one form
  compiles one), and
* a new plant or reference that differs only in its numbers never recompiles.

The shapes are printed (SymPy's :class:`~sympy.printing.pycode.PythonCodePrinter`,
after common-subexpression elimination, ``math.`` calls, small integer powers as
products) into one numba ``cfunc`` with the C signature documented in
:mod:`mtnftc.simulation.engines.kernel.law`; the driver calls it through its address. It skips
``y_d`` (and its derivatives) at the time it last evaluated them, kept in the output's
memo slots (``law.model_size``): pure functions of ``t``, so the same bits. No user
text is ever evaluated: the printed code comes from validated SymPy objects.
"""

from __future__ import annotations

import ast
import re
from dataclasses import dataclass

import numpy as np
import sympy as sp
from sympy.printing.pycode import PythonCodePrinter

from mtnftc._base.expr import symbols_for
from mtnftc.scenario.core import Scenario
from mtnftc.system.plant import state_names

__all__ = ["Model", "model_of"]


class _MathPrinter(PythonCodePrinter):
    """``math.`` calls, the run-time constants as ``p[...]``, floats read back bit for bit."""

    def __init__(self, names: dict[sp.Symbol, str]):
        super().__init__({"fully_qualified_modules": True})
        self._names = names

    def _print_Symbol(self, expr) -> str:
        return self._names.get(expr) or super()._print_Symbol(expr)

    def _print_Float(self, expr) -> str:
        return repr(float(expr))

    def _print_Pow(self, expr, rational=False) -> str:
        # Small integer powers as products: a call to pow costs ten multiplications.
        base, exp = expr.as_base_exp()
        if exp.is_Integer and 2 <= abs(int(exp)) <= 4:
            factor = self._print(base) if base.is_Symbol else f"({self._print(base)})"
            product = "*".join([factor] * abs(int(exp)))
            return f"({product})" if exp > 0 else f"(1.0/({product}))"
        return super()._print_Pow(expr, rational=rational)


def _rebuild(func, args):
    try:
        return func(*args, evaluate=False)
    except TypeError:  # containers without an evaluate flag
        return func(*args)


class _Lifter:
    """Replace the numbers of expressions by constant symbols, collecting their values."""

    def __init__(self, prefix: str):
        self.prefix = prefix
        self.values: list[float] = []
        self.symbols: list[sp.Symbol] = []

    def lift(self, expr: sp.Expr) -> sp.Expr:
        if isinstance(expr, (sp.Number, sp.NumberSymbol)):
            return self._constant(float(expr))
        if isinstance(expr, sp.Pow) and expr.exp.is_Rational:
            return _rebuild(sp.Pow, (self.lift(expr.base), expr.exp))
        if not expr.args:
            return expr
        return _rebuild(expr.func, [self.lift(a) for a in expr.args])

    def _constant(self, value: float) -> sp.Symbol:
        symbol = sp.Symbol(f"{self.prefix}{len(self.values)}")
        self.values.append(value)
        self.symbols.append(symbol)
        return symbol


def _lift(exprs, prefix: str) -> tuple[tuple, list[float], list[sp.Symbol]]:
    lifter = _Lifter(prefix)
    for e in exprs:  # validated SymPy objects only: nothing here is ever parsed
        if not isinstance(e, sp.Basic):
            raise TypeError(f"expected a SymPy expression, got {type(e).__name__}")
    shapes = tuple(lifter.lift(e) for e in exprs)
    return shapes, lifter.values, lifter.symbols


@dataclass(frozen=True)
class Model:
    """A scenario's model: the generated source of its shape and its constants.

    Attributes
    ----------
    source
        The body of the generated module (``model`` and its cfunc signature).
    constants
        ``[reference constants, external-fault constants, the switching conditions',
        mode 1's, mode 2's, ...]``.
    groups, offsets
        Per mode (0-based): its shape's branch in the generated code, and where its
        constants start in ``constants``.
    """

    source: str
    constants: np.ndarray
    groups: tuple
    offsets: tuple


def _assignments(printer, exprs, targets, indent: str) -> list[str]:
    """``target = expr`` lines with the common subexpressions hoisted."""
    subs, reduced = sp.cse(list(exprs), symbols=sp.numbered_symbols("_c"))
    lines = [f"{indent}{sym} = {printer.doprint(val)}" for sym, val in subs]
    lines += [
        f"{indent}{tgt} = float({printer.doprint(e)})"
        for tgt, e in zip(targets, reduced, strict=True)
    ]
    return lines


def region_conditions(sc: Scenario) -> tuple:
    """Return the state-dependent switching's ``g_r`` (none for a time-driven signal)."""
    return getattr(sc.switching, "conditions", ())


def model_of(sc: Scenario) -> Model:
    """Return the model of ``sc``: the source of its shape and its constants.

    Raises
    ------
    ValueError, TypeError, NotImplementedError
        If an expression cannot be printed as compiled code.
    """
    n = sc.n
    orders = [sc.reference.expression(k) for k in range(n + 1)]
    ref_shapes, ref_values, ref_syms = _lift(orders, "_r")
    ext = sc.plant.external_fault
    ext_shapes, ext_values, ext_syms = _lift([ext.E if ext is not None else sp.Float(0)], "_e")
    conditions = region_conditions(sc)
    cond_shapes, cond_values, cond_syms = _lift(conditions, "_g")
    names = {s: f"p[{j}]" for j, s in enumerate(ref_syms)}
    names.update({s: f"p[{len(ref_values) + j}]" for j, s in enumerate(ext_syms)})
    first = len(ref_values) + len(ext_values)
    names.update({s: f"p[{first + j}]" for j, s in enumerate(cond_syms)})
    names.update({s: s.name for s in symbols_for(state_names(n)).values()})

    shapes: dict[tuple, int] = {}
    group_code: list[list[str]] = []
    groups, offsets, values = [], [], [*ref_values, *ext_values, *cond_values]
    for mode in sc.plant.modes:
        mode_shapes, mode_values, mode_syms = _lift([*mode.h, *mode.l], "_m")
        key = tuple(sp.srepr(s) for s in mode_shapes)
        if key not in shapes:
            shapes[key] = len(shapes)
            local = {**names, **{s: f"p[offset + {j}]" for j, s in enumerate(mode_syms)}}
            targets = [f"out[{n + 1 + i}]" for i in range(n - 1)]
            targets += [f"out[{2 * n + i}]" for i in range(n)]
            group_code.append(_assignments(_MathPrinter(local), mode_shapes, targets, " " * 12))
        groups.append(shapes[key])
        offsets.append(len(values))
        values.extend(mode_values)

    printer = _MathPrinter(names)
    memo = 3 * n + 1 + len(conditions)  # the times of y_d and its derivatives (law.model_size)
    lines = [
        "def model(t, x, p, group, offset, flags, out):",
        '    """The scenario\'s y_d, plant and external-fault terms (generated)."""',
        *[f"    x{i + 1} = x[{i}]" for i in range(n)],
        "    if flags & 1:",
        f"        if t != out[{memo}] or t != out[{memo + 1}]:",
        *_assignments(printer, ref_shapes, [f"out[{k}]" for k in range(n + 1)], " " * 12),
        f"            out[{memo}] = t",
        f"            out[{memo + 1}] = t",
        f"    elif t != out[{memo}]:",
        *_assignments(printer, ref_shapes[:1], ["out[0]"], " " * 8),
        f"        out[{memo}] = t",
        "    if flags & 2:",
    ]
    for g, code in enumerate(group_code):
        lines.append(f"        {'if' if g == 0 else 'elif'} group == {g}:")
        lines.extend(code)
    lines.append("    if flags & 4:")
    lines.extend(_assignments(printer, ext_shapes, [f"out[{3 * n}]"], " " * 8))
    if cond_shapes:  # the state-dependent switching's g_r (flag 8)
        lines.append("    if flags & 8:")
        targets = [f"out[{3 * n + 1 + r}]" for r in range(len(cond_shapes))]
        lines.extend(_assignments(printer, cond_shapes, targets, " " * 8))
    source = "\n".join(lines) + "\n"
    _check_printed(source)
    return Model(source, np.array(values, dtype=float), tuple(groups), tuple(offsets))


# What the generated model may contain: the printer's output for the parser's functions
# (and their derivatives), nothing else. Checked before the text is ever executed.
_MATH = frozenset(
    ("sin", "cos", "tan", "exp", "log", "sqrt", "tanh", "sinh", "cosh", "atan", "copysign")
)
_NAMES = frozenset(("math", "float", "abs", "t", "x", "p", "group", "offset", "flags", "out"))
_LOCAL = re.compile(r"(x[1-9][0-9]*|_c[0-9]+)")
_NODES = (
    ast.Module, ast.FunctionDef, ast.arguments, ast.arg, ast.Expr, ast.Assign, ast.If,
    ast.IfExp, ast.Compare, ast.Eq, ast.NotEq, ast.BoolOp, ast.Or, ast.BinOp, ast.UnaryOp,
    ast.Add, ast.Sub, ast.Mult, ast.Div, ast.Pow, ast.USub, ast.UAdd, ast.BitAnd, ast.Call,
    ast.Attribute, ast.Name, ast.Subscript, ast.Constant, ast.Load, ast.Store,
)  # fmt: skip


def _check_printed(source: str) -> None:
    """Refuse generated text that is anything but arithmetic on the allowed names.

    The model's source is executed (and compiled by numba): it comes from validated SymPy
    objects, and this allow-list over its syntax tree makes sure that it can only be
    the one function ``model`` of arithmetic, comparisons, ``math`` calls and indexing.
    """
    # SymPy prints what it cannot translate as a comment block ("# Not supported in Python").
    if "Not supported" in source:
        raise NotImplementedError("an expression (or a derivative of y_d) has no compiled form")
    tree = ast.parse(source)  # SyntaxError: a printer bug, refused before anything runs
    if len(tree.body) != 1 or getattr(tree.body[0], "name", None) != "model":
        raise ValueError("the generated model must be the one function 'model'")
    for node in ast.walk(tree):
        if not isinstance(node, _NODES):
            raise ValueError(f"the generated model contains {type(node).__name__}")
        if isinstance(node, ast.Name) and not (node.id in _NAMES or _LOCAL.fullmatch(node.id)):
            raise ValueError(f"the generated model uses the name {node.id!r}")
        if isinstance(node, ast.Attribute) and not (
            isinstance(node.value, ast.Name) and node.value.id == "math" and node.attr in _MATH
        ):
            raise ValueError(f"the generated model uses the attribute {node.attr!r}")
        if isinstance(node, ast.Constant) and not isinstance(node.value, (int, float, str)):
            raise ValueError("the generated model holds a constant of another kind")
