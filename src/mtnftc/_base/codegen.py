"""Generated NumPy code for SymPy expressions.

SymPy expressions are printed to NumPy source by :func:`sympy.lambdify`; the
numerical path never calls SymPy at run time.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import sympy as sp

from mtnftc._base.expr import symbols_for

__all__ = ["numpy_function"]


def numpy_function(exprs: Sequence[sp.Expr], names: Sequence[str]):
    """Return ``f(*args) -> list`` evaluating ``exprs`` with NumPy, one argument per name.

    Constant expressions come back as scalars; callers broadcast as needed.
    """
    symbols = list(symbols_for(names).values())
    return sp.lambdify(symbols, list(exprs), modules="numpy", cse=True)


def broadcast_rows(values: Sequence, like: np.ndarray) -> np.ndarray:
    """Stack ``values`` (scalars or arrays shaped like ``like``) into rows of a float array."""
    return np.stack([np.broadcast_to(np.asarray(x, dtype=float), like.shape) for x in values])
