"""The reference signal y_d(t) and its time derivatives (Assumption 2).

The derivatives are taken symbolically, one order after the other, and each is
bounded in size: every order can multiply the size of an expression (``y_d``
nesting ``sin`` and ``exp`` twelve deep grows about five-fold an order), so a
derivative larger than :data:`MAX_DERIVATIVE_NODES` nodes is refused before the
next order is taken. A derivative that is not a function (``abs`` and ``sign``
differentiate to ``DiracDelta``) is refused too: the controller evaluates them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import sympy as sp

from mtnftc._base.codegen import numpy_function
from mtnftc._base.expr import FUNCTIONS, is_finite_real, numeric_value
from mtnftc.errors import ScenarioError, one_line
from mtnftc.system.plant import as_expression

__all__ = ["MAX_DERIVATIVE_NODES", "Reference"]

T = sp.Symbol("t", real=True)

#: Largest size (nodes of the expression tree) of a derivative of y_d. Differentiating
#: an expression of this size takes about two seconds; the paper's references stay below 20.
MAX_DERIVATIVE_NODES = 4000

# What a derivative may be made of: the parser's functions, and sign (the derivative of abs).
_FUNCTIONS = frozenset({*FUNCTIONS.values(), sp.sign})


def _ordinal(k: int) -> str:
    return {1: "1st", 2: "2nd", 3: "3rd"}.get(k, f"{k}th")


def tree_size(expr: sp.Basic, limit: int) -> int:
    """Return the number of nodes of ``expr``'s tree, counting at most ``limit + 1``."""
    count = 0
    for _ in sp.preorder_traversal(expr):
        count += 1
        if count > limit:
            break
    return count


@dataclass(frozen=True)
class Reference:
    """A reference ``y_d(t)`` given as an expression in ``t``.

    Parameters
    ----------
    y_d
        Text such as ``"0.5*(sin(0.5*t) + sin(0.25*t))"`` or a SymPy expression in ``t``.
    """

    y_d: object
    _derivatives: dict = field(default_factory=dict, init=False, repr=False, compare=False)
    _orders: list = field(default_factory=list, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        expr = as_expression(self.y_d, ["t"], "y_d")
        object.__setattr__(self, "y_d", expr)
        self._orders.append(expr)
        # SymPy-free, warning-free: y_d = exp(exp(exp(t + 5))) overflows at t = 0.
        if not is_finite_real(numeric_value(expr.subs(T, 0))):
            raise ScenarioError("y_d(0) is not finite", key="y_d")

    def derivatives(self, order: int) -> tuple[sp.Expr, ...]:
        """Return ``y_d, y_d', ..., y_d^(order)`` as expressions.

        Raises
        ------
        ScenarioError
            With key ``y_d``, if a derivative up to ``order`` has more than
            :data:`MAX_DERIVATIVE_NODES` nodes or is not a function (``DiracDelta``).
        """
        while len(self._orders) <= order:
            k = len(self._orders)
            expr = sp.diff(self._orders[-1], T)
            if tree_size(expr, MAX_DERIVATIVE_NODES) > MAX_DERIVATIVE_NODES:
                raise ScenarioError(
                    f"the {_ordinal(k)} derivative of y_d, which the controller needs, has "
                    f"more than {MAX_DERIVATIVE_NODES} nodes: simplify y_d",
                    key="y_d",
                )
            other = sorted(
                {str(f.func) for f in expr.atoms(sp.Function) if f.func not in _FUNCTIONS}
            )
            if other or expr.has(sp.Derivative, sp.Subs):
                what = ", ".join(other) or "an unevaluated derivative"
                raise ScenarioError(
                    f"the {_ordinal(k)} derivative of y_d, which the controller needs, is not "
                    f"a function (it contains {one_line(what, 60)}): y_d must be smooth "
                    "(Assumption 2), abs and sign are not",
                    key="y_d",
                )
            self._orders.append(expr)
        return tuple(self._orders[: order + 1])

    def expression(self, order: int = 0) -> sp.Expr:
        """Return the ``order``-th derivative of y_d (bounded: see :meth:`derivatives`)."""
        return self.derivatives(order)[order]

    def evaluate(self, t, order: int = 0):
        """Return the ``order``-th derivative of y_d at ``t`` (vectorised).

        Overflow gives ``inf`` or ``nan`` silently: callers check the values.
        """
        if order not in self._derivatives:
            self._derivatives[order] = numpy_function([self.expression(order)], ["t"])
        t = np.asarray(t, dtype=float)
        with np.errstate(all="ignore"):
            values = self._derivatives[order](t)[0]
            return np.broadcast_to(values, t.shape).astype(float)
