"""Approximators other than the MTN, for the same adaptive backstepping skeleton.

The controller of the paper uses its approximator only through ``S_i^T S_i``, the
squared norm of step i's basis vector at that step's inputs ``Z_i`` (q of them): the
adaptive laws (48), (49) estimate one number per step, the bound on the squared norm
of the ideal weights, as in the single-parameter neural-network and fuzzy controllers
the paper builds on. Changing the approximator changes only ``S_i``:

``RBFNetwork``
    A Gaussian radial basis function network,
    ``s_l(Z) = exp(-||Z - c_l||^2 / w^2)``, with a common width ``w``.
``FuzzyBasis``
    Fuzzy basis functions: Gaussian memberships ``mu_m(z) = exp(-(z - c_m)^2 / w^2)``
    on every input, one rule per combination, normalised,
    ``phi_l(Z) = prod_d mu_{l_d}(z_d) / sum_{l'} prod_d mu_{l'_d}(z_d)``.

In both, the centres lie on a grid: the same one-dimensional centres ``c_1..c_M``
(evenly spaced over ``[low, high]``, or listed) on every input, so step i's network
has ``M^q`` nodes. On a grid both norms factorise over the inputs, and the controller
never forms the ``M^q`` features:

    RBF:    S^T S = prod_d sum_m exp(-2 (z_d - c_m)^2 / w^2)
    fuzzy:  S^T S = prod_d sum_m mu_m(z_d)^2 / (prod_d sum_m mu_m(z_d))^2

The fuzzy ratio does not change when every ``mu_m(z_d)`` of one input is scaled by
one factor, so each input's memberships are computed relative to its nearest centre
(``exp(-(q_m - min q))``, ``q_m = (z_d - c_m)^2 / w^2``): the norm stays finite however
far an input is from the grid. Both engines compute it so. :meth:`features` gives
the nodes themselves, for inspection and tests.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from mtnftc._base import checks as v
from mtnftc.errors import ScenarioError

__all__ = ["APPROXIMATORS", "FuzzyBasis", "RBFNetwork", "grid_centres"]

APPROXIMATORS = ("mtn", "rbf", "fuzzy")
MAX_CENTRES = 64  # per input: the norm costs M exponentials per input and evaluation
MAX_FEATURES = 100_000  # nodes :meth:`features` will form


def grid_centres(low: float, high: float, num: int) -> tuple:
    """Return ``num`` centres evenly spaced from ``low`` to ``high`` (both included)."""
    low, high = v.real(low, "centres.low"), v.real(high, "centres.high")
    num = v.integer(num, "centres.num", low=1, high=MAX_CENTRES)
    if num > 1 and not high > low:
        raise ScenarioError(f"must be > low = {low:g}, got {high:g}", key="centres.high")
    return tuple(float(c) for c in np.linspace(low, high, num))


@dataclass(frozen=True)
class _GridNetwork:
    """Centres on a grid and a common width (see the module docstring).

    Parameters
    ----------
    centres
        The one-dimensional centres ``c_1..c_M`` used on every input (at most 64, distinct).
    width
        The common width ``w > 0``. Default: the mean spacing of the centres.
    """

    centres: tuple
    width: float | None = None

    kind = ""

    def __post_init__(self) -> None:
        centres = v.vector(self.centres, "centres")
        if not 1 <= len(centres) <= MAX_CENTRES:
            raise ScenarioError(
                f"expected 1 to {MAX_CENTRES} centres, got {len(centres)}", key="centres"
            )
        if len(set(centres)) != len(centres):
            raise ScenarioError("the centres must be distinct", key="centres")
        object.__setattr__(self, "centres", centres)
        width = self.width
        if width is None:
            if len(centres) < 2:
                raise ScenarioError("one centre has no spacing: give the width", key="width")
            width = (max(centres) - min(centres)) / (len(centres) - 1)
        object.__setattr__(self, "width", v.positive(width, "width"))

    @property
    def order(self) -> int:
        """The number of centres per input, M."""
        return len(self.centres)

    def size(self, q: int) -> int:
        """Return the number of nodes for ``q`` inputs, ``M^q``."""
        return self.order**q

    def _grid(self, chi) -> tuple[np.ndarray, np.ndarray]:
        chi = np.asarray(chi, dtype=float)
        c = np.asarray(self.centres)
        shape = (1,) * chi.ndim + (-1,)
        d = chi[..., None] - c.reshape(shape)  # (q, ..., M)
        return chi, d * d / (self.width * self.width)

    def _nodes(self, chi, member) -> np.ndarray:
        """Return ``prod_d member[d, m_d]`` for every node ``(m_1..m_q)``, nodes first."""
        q = chi.shape[0]
        if self.size(q) > MAX_FEATURES:
            raise ScenarioError(
                f"{self.size(q)} nodes for {q} inputs exceeds {MAX_FEATURES}", key="centres"
            )
        rows = []
        for combo in itertools.product(range(self.order), repeat=q):
            node = np.ones(chi.shape[1:])
            for d, m in enumerate(combo):
                node = node * member[d, ..., m]
            rows.append(node)
        return np.asarray(rows)


@dataclass(frozen=True)
class RBFNetwork(_GridNetwork):
    """A Gaussian RBF network with centres on a grid (see the module docstring)."""

    kind = "rbf"

    def features(self, chi) -> np.ndarray:
        """Return ``S(chi)``, one row per node; ``chi`` has the inputs as rows."""
        chi, q2 = self._grid(chi)
        return self._nodes(chi, np.exp(-q2))

    def norm_sq(self, chi) -> np.ndarray:
        """Return ``S(chi)^T S(chi) = prod_d sum_m exp(-2 (z_d - c_m)^2 / w^2)``."""
        _, q2 = self._grid(chi)
        return np.prod(np.sum(np.exp(-2.0 * q2), axis=-1), axis=0)


@dataclass(frozen=True)
class FuzzyBasis(_GridNetwork):
    """Normalised Gaussian fuzzy basis functions on a grid (see the module docstring)."""

    kind = "fuzzy"

    def _memberships(self, chi) -> np.ndarray:
        """Each input's memberships relative to its nearest centre (the ratio is unchanged)."""
        _, q2 = self._grid(chi)
        return np.exp(-(q2 - np.min(q2, axis=-1, keepdims=True)))

    def features(self, chi) -> np.ndarray:
        """Return ``S(chi)``, one row per rule (they sum to 1); inputs as rows."""
        chi = np.asarray(chi, dtype=float)
        nodes = self._nodes(chi, self._memberships(chi))
        return nodes / np.sum(nodes, axis=0)

    def norm_sq(self, chi) -> np.ndarray:
        """Return ``S^T S = prod_d sum_m mu_m^2 / (prod_d sum_m mu_m)^2``."""
        mu = self._memberships(chi)
        den = np.prod(np.sum(mu, axis=-1), axis=0)
        return np.prod(np.sum(mu * mu, axis=-1), axis=0) / (den * den)
