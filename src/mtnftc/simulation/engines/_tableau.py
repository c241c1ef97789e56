"""Explicit Runge-Kutta methods as data: tableau, embedded error estimate, dense output.

One stage loop (:func:`mtnftc.simulation.engines._driver.rk_step`) runs every method here, as
SciPy's ``rk.py`` does. The adaptive pairs take their coefficients from SciPy's own
classes (``scipy.integrate.RK45`` and ``DOP853``), so both engines integrate with the
same numbers; the classic fixed-step RK4 is written out with its cubic Hermite dense
output expressed in the stages.

Dense output comes in two kinds:

* polynomial (``RK45``, ``RK4``): ``y(t_old + x h) = y_old + h sum_k Q[:, k] x^(k+1)``
  with ``Q = K^T P`` over the stages and the FSAL evaluation;
* ``DOP853``: three extra stages (``A_EXTRA``, ``C_EXTRA``) and SciPy's rows
  ``F = [dy, h f_old - dy, 2 dy - h (f_new + f_old), h D K]`` evaluated in its nested form.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
from scipy.integrate import DOP853, RK45

from mtnftc.errors import ScenarioError

__all__ = ["METHODS", "Kind", "Tableau", "tableau"]


class Kind(IntEnum):
    """How a method estimates its error and forms its dense output."""

    RK45 = 0
    DOP853 = 1
    RK4 = 2


@dataclass(frozen=True)
class Tableau:
    """An explicit Runge-Kutta method.

    Attributes
    ----------
    name
        As in the scenario file's ``simulation.method``.
    kind
        Error estimate and dense output family.
    A, B, C
        The Butcher tableau of the ``stages`` stages. ``A`` has one row per stage
        plus the rows of any extra dense-output stages (DOP853).
    E, E3
        Error weights over the stages and the FSAL evaluation (``E3``: DOP853's
        3rd-order estimate; zeros elsewhere). Empty for a fixed-step method.
    P
        Dense-output matrix: ``Q = K^T P`` (polynomial), or ``D`` (DOP853).
    order, error_order
        Order of the step, and of the error estimator (``-1``: none).
    adaptive
        Whether the method controls its step size.
    """

    name: str
    kind: Kind
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    E: np.ndarray
    E3: np.ndarray
    P: np.ndarray
    order: int
    error_order: int
    adaptive: bool
    dense_stages: int = 0
    stages: int = field(init=False)

    def __post_init__(self) -> None:
        stages = self.B.size
        object.__setattr__(self, "stages", stages)
        if self.A.shape[1] != self.A.shape[0] or self.A.shape[0] < stages:
            raise ValueError(f"{self.name}: A must be square with a row per stage")
        if not np.allclose(np.triu(self.A), 0.0):
            raise ValueError(f"{self.name}: A must be strictly lower triangular (explicit)")
        if self.C.size != self.A.shape[0] or not np.allclose(
            self.A[:stages, :stages].sum(axis=1), self.C[:stages]
        ):
            raise ValueError(f"{self.name}: the rows of A must sum to C")
        if not np.isclose(self.B.sum(), 1.0):
            raise ValueError(f"{self.name}: the weights B must sum to 1")
        if self.adaptive and self.E.size != stages + 1:
            raise ValueError(f"{self.name}: E needs a weight per stage and the FSAL evaluation")

    @property
    def error_exponent(self) -> float:
        """SciPy's ``-1 / (error_estimator_order + 1)``."""
        return -1.0 / (self.error_order + 1) if self.adaptive else 0.0


def _rk45() -> Tableau:
    stages = RK45.n_stages
    A = np.zeros((stages, stages))
    A[:, : RK45.A.shape[1]] = RK45.A  # SciPy stores the strictly lower part only
    return Tableau(
        "RK45",
        Kind.RK45,
        A,
        np.asarray(RK45.B, float),
        np.asarray(RK45.C, float),
        np.asarray(RK45.E, float),
        np.zeros(stages + 1),
        np.asarray(RK45.P, float),
        RK45.order,
        RK45.error_estimator_order,
        True,
    )


def _dop853() -> Tableau:
    stages = DOP853.n_stages
    extra = np.asarray(DOP853.A_EXTRA, float)
    size = stages + 1 + extra.shape[0]  # stages, FSAL, extra dense stages
    A = np.zeros((size, size))
    A[:stages, :stages] = np.asarray(DOP853.A, float)[:stages, :stages]
    A[stages + 1 :, : extra.shape[1]] = extra
    C = np.zeros(size)
    C[:stages] = np.asarray(DOP853.C, float)[:stages]
    C[stages] = 1.0  # the FSAL evaluation at t + h
    C[stages + 1 :] = np.asarray(DOP853.C_EXTRA, float)
    # the FSAL row of A is B itself (y_new), so every row sums to its C
    A[stages, :stages] = np.asarray(DOP853.B, float)
    return Tableau(
        "DOP853",
        Kind.DOP853,
        A,
        np.asarray(DOP853.B, float),
        C,
        np.asarray(DOP853.E5, float),
        np.asarray(DOP853.E3, float),
        np.asarray(DOP853.D, float),
        DOP853.order,
        DOP853.error_estimator_order,
        True,
        dense_stages=extra.shape[0],
    )


def _rk4() -> Tableau:
    # Classic RK4; K[4] is f(t + h, y_new). The cubic Hermite interpolant
    # y_old + h (f0 x + (3 d - 2 f0 - f1) x^2 + (f0 + f1 - 2 d) x^3), d = sum_j b_j K_j,
    # written as Q = K^T P.
    b = np.array([1 / 6, 1 / 3, 1 / 3, 1 / 6])
    P = np.zeros((5, 3))
    P[0, 0] = 1.0
    P[:4, 1] = 3.0 * b
    P[0, 1] -= 2.0
    P[4, 1] = -1.0
    P[:4, 2] = -2.0 * b
    P[0, 2] += 1.0
    P[4, 2] = 1.0
    A = np.zeros((4, 4))
    A[1, 0], A[2, 1], A[3, 2] = 0.5, 0.5, 1.0
    return Tableau(
        "RK4",
        Kind.RK4,
        A,
        b,
        np.array([0.0, 0.5, 0.5, 1.0]),
        np.empty(0),
        np.empty(0),
        P,
        4,
        -1,
        False,
    )


_BUILDERS = {"RK45": _rk45, "DOP853": _dop853, "RK4": _rk4}
METHODS = tuple(_BUILDERS)
_CACHE: dict[str, Tableau] = {}


def tableau(name: str) -> Tableau:
    """Return the method called ``name`` (``RK45``, ``DOP853`` or ``RK4``).

    Raises
    ------
    ScenarioError
        If the compiled engine has no such method.
    """
    if name not in _BUILDERS:
        raise ScenarioError(
            f"the compiled engine integrates with {', '.join(METHODS)}, not {name!r}",
            key="simulation.method",
        )
    if name not in _CACHE:
        _CACHE[name] = _BUILDERS[name]()
    return _CACHE[name]
