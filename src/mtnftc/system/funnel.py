"""Prescribed performance funnel and its error transform, (9)-(12) and (14).

All functions are vectorised over NumPy arrays of ``gamma`` and ``t``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mtnftc._base import checks as v
from mtnftc.errors import ScenarioError

__all__ = ["Funnel"]


@dataclass(frozen=True)
class Funnel:
    r"""The funnel :math:`-\varsigma_{min}\xi(t) < \gamma(t) < \varsigma_{max}\xi(t)`.

    Parameters
    ----------
    xi_0, xi_inf, a
        :math:`\xi(t) = (\xi_0 - \xi_\infty) e^{-a t} + \xi_\infty`, with
        ``xi_0 > xi_inf > 0`` and ``a > 0``.
    s_min, s_max
        Lower and upper scale factors (the paper's varsigma), both ``> 0``.
    """

    xi_0: float
    xi_inf: float
    a: float
    s_min: float
    s_max: float

    def __post_init__(self) -> None:
        for name in ("a", "s_min", "s_max"):
            object.__setattr__(self, name, v.positive(getattr(self, name), name))
        object.__setattr__(self, "xi_inf", v.divisor(self.xi_inf, "xi_inf", "gamma / xi(t) (11)"))
        object.__setattr__(self, "xi_0", v.positive(self.xi_0, "xi_0"))
        if self.xi_0 <= self.xi_inf:
            raise ScenarioError(
                f"must be > xi_inf ({self.xi_inf:g}), got {self.xi_0:g}", key="xi_0"
            )

    def xi(self, t):
        """Return the performance function, (9)."""
        return (self.xi_0 - self.xi_inf) * np.exp(-self.a * t) + self.xi_inf

    def xi_dot(self, t):
        """Return d xi / d t."""
        return -self.a * (self.xi_0 - self.xi_inf) * np.exp(-self.a * t)

    def lower(self, t):
        """Return the lower edge -s_min xi(t)."""
        return -self.s_min * self.xi(t)

    def upper(self, t):
        """Return the upper edge s_max xi(t)."""
        return self.s_max * self.xi(t)

    def margin(self, gamma, t):
        """Return the distance to the nearer edge over the funnel width (in [0, 1/2] inside).

        Negative outside the funnel.
        """
        lam = gamma / self.xi(t)
        return np.minimum(lam + self.s_min, self.s_max - lam) / (self.s_min + self.s_max)

    def zeta(self, gamma, t):
        """Return the transformed error zeta = H^{-1}(gamma / xi), (11).

        NaN outside the funnel, where the transform is undefined.
        """
        lam = gamma / self.xi(t)
        with np.errstate(invalid="ignore", divide="ignore"):
            return 0.5 * np.log((lam + self.s_min) / (self.s_max - lam))

    def eta(self, gamma, t):
        """Return eta = d zeta / d gamma (> 0 inside the funnel), (12) as corrected."""
        xi = self.xi(t)
        lam = gamma / xi
        with np.errstate(invalid="ignore", divide="ignore"):
            return 0.5 / xi * (1.0 / (lam + self.s_min) + 1.0 / (self.s_max - lam))

    @property
    def z_offset(self) -> float:
        """Return ``1/2 ln(s_min / s_max)``, the value of zeta at gamma = 0, (14)."""
        return float(0.5 * np.log(self.s_min / self.s_max))

    def z1(self, gamma, t):
        """Return the first error coordinate z_1 = zeta - 1/2 ln(s_min/s_max), (14)."""
        return self.zeta(gamma, t) - self.z_offset

    def gamma_of_zeta(self, zeta, t):
        """Return gamma = xi H(zeta), the inverse transform, (10)."""
        # H(zeta) = (s_max e^z - s_min e^-z) / (e^z + e^-z), written with tanh to not overflow.
        h = 0.5 * ((self.s_max - self.s_min) + (self.s_max + self.s_min) * np.tanh(zeta))
        return self.xi(t) * h

    def settle_time(self, fraction: float = 0.01) -> float:
        """Return the time at which xi(t) - xi_inf has decayed to ``fraction`` of xi_0 - xi_inf."""
        return float(np.log(1.0 / fraction) / self.a)
