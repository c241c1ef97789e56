"""The reference signal y_d(t) and its time derivatives (Assumption 2)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import sympy as sp

from ._codegen import numpy_function
from .plant import as_expression

__all__ = ["Reference"]

T = sp.Symbol("t", real=True)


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

    def __post_init__(self) -> None:
        object.__setattr__(self, "y_d", as_expression(self.y_d, ["t"], "y_d"))

    def expression(self, order: int = 0) -> sp.Expr:
        """Return the symbolic ``order``-th derivative of y_d."""
        return sp.diff(self.y_d, T, order) if order else self.y_d

    def evaluate(self, t, order: int = 0):
        """Return the ``order``-th derivative of y_d at ``t`` (vectorised)."""
        if order not in self._derivatives:
            self._derivatives[order] = numpy_function([self.expression(order)], ["t"])
        t = np.asarray(t, dtype=float)
        return np.broadcast_to(self._derivatives[order](t)[0], t.shape).astype(float)
