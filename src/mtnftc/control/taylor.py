"""The multi-dimensional Taylor network (MTN) middle layer, Lemma 1 (13).

Two bases are offered:

``"pure"``
    The paper's middle layer: pure powers only,
    ``S_m(chi) = [chi_1..chi_q, chi_1^2..chi_q^2, ..., chi_1^m..chi_q^m]`` (q m terms).
``"full"``
    Yan's original MTN: every monomial of total degree 1..m in the q inputs
    (``C(q + m, m) - 1`` terms).

The controller only ever needs ``S^T S``, but the features themselves are
available for inspection and tests.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from functools import lru_cache
from math import comb

import numpy as np

from mtnftc._base import checks as v
from mtnftc.errors import ScenarioError

__all__ = ["BASES", "MTNBasis"]

BASES = ("pure", "full")
MAX_ORDER = 12
MAX_TERMS = 100_000


@lru_cache(maxsize=256)
def _full_exponents(q: int, m: int) -> np.ndarray:
    rows = []
    for degree in range(1, m + 1):
        for combo in itertools.combinations_with_replacement(range(q), degree):
            row = [0] * q
            for index in combo:
                row[index] += 1
            rows.append(row)
    return np.asarray(rows, dtype=np.int64).reshape(-1, q)


@dataclass(frozen=True)
class MTNBasis:
    """An MTN middle layer of order ``order`` (``m`` in the paper).

    Parameters
    ----------
    kind
        ``"pure"`` (the paper's) or ``"full"`` (every monomial).
    order
        Highest power m, ``1 <= m <= 12``.
    """

    kind: str = "pure"
    order: int = 2

    def __post_init__(self) -> None:
        if self.kind not in BASES:
            raise ScenarioError(
                f"must be one of {', '.join(BASES)}, got {self.kind!r}", key="basis"
            )
        object.__setattr__(self, "order", v.integer(self.order, "order", low=1, high=MAX_ORDER))

    def size(self, q: int) -> int:
        """Return the number of middle-layer terms for ``q`` inputs."""
        if self.kind == "pure":
            return q * self.order
        return comb(q + self.order, self.order) - 1

    def exponents(self, q: int) -> np.ndarray:
        """Return the exponent matrix, one row per term, one column per input."""
        if self.size(q) > MAX_TERMS:
            raise ScenarioError(
                f"{self.size(q)} terms for {q} inputs exceeds {MAX_TERMS}", key="order"
            )
        if self.kind == "pure":
            return np.kron(np.arange(1, self.order + 1)[:, None], np.eye(q, dtype=np.int64))
        return _full_exponents(q, self.order)

    def features(self, chi) -> np.ndarray:
        """Return ``S_m(chi)``; ``chi`` has the inputs as rows (extra axes broadcast)."""
        chi = np.asarray(chi, dtype=float)
        exps = self.exponents(chi.shape[0])
        shape = exps.shape + (1,) * (chi.ndim - 1)
        return np.prod(chi[None, ...] ** exps.reshape(shape), axis=1)

    def norm_sq(self, chi) -> np.ndarray:
        """Return ``S_m(chi)^T S_m(chi)``."""
        chi = np.asarray(chi, dtype=float)
        if self.kind == "pure":
            c2 = chi * chi
            power, total = np.ones_like(c2), np.zeros_like(c2)
            for _ in range(self.order):
                power = power * c2
                total = total + power
            return np.sum(total, axis=0)
        return np.sum(self.features(chi) ** 2, axis=0)
