"""The backstepping controller and adaptive laws, (14), (20), (28), (36), (45)-(49).

With ``g_i = mu_i z_i + z_i betahat_i S_i^T S_i / (2 c_i^2)``:

    alpha_1 = -g_1 / (q_m eta)                     (20)
    alpha_i = -g_i / q_m,          1 < i < n       (28), (36)
    v_n     = -g_n / h' - (sum_locked hbar vbar) / h'                      (45)
    v_F     = -(z_n + z_n betahat S_n^T S_n / c^2) / (2 h')                (46)
    v0      = v_n + v_F,   u_j = rho_j v0                                  (6)
    betahat_j' = -Lambda_j betahat_j + z_j^2 S_j^T S_j / (2 c_j^2)         (49)
    betahat'   = -Lambda betahat + z_n^2 S_n^T S_n / (2 c^2)               (48)

(20) and (28) print q_M; the proof needs the lower bound, so q_m is used
throughout (NOTES.md erratum 3). All functions are vectorised: states are rows.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar, NamedTuple

import numpy as np

from mtnftc._base import checks as v
from mtnftc.control.approximators import FuzzyBasis, RBFNetwork
from mtnftc.control.taylor import MTNBasis
from mtnftc.errors import ScenarioError
from mtnftc.system.funnel import Funnel

__all__ = ["INPUTS", "ControlSignals", "Controller", "control_law"]

INPUTS = ("errors", "states", "errors+reference", "states+reference")


@dataclass(frozen=True)
class Controller:
    """Gains and structure of the MTN-based fault-tolerant controller.

    Parameters
    ----------
    q_m
        Lower bound of ``h_{i,k}`` (Assumption 1), ``> 0``.
    mu, c, Lambda
        Per-step gains ``mu_i, c_i, Lambda_i > 0`` (one per state).
    c_F, Lambda_F
        The external-fault estimator's ``c`` and ``Lambda`` of (46) and (48).
    basis
        The approximator: an MTN middle layer (:class:`~mtnftc.control.taylor.MTNBasis`, the
        paper's), or a grid network (:class:`~mtnftc.control.approximators.RBFNetwork`,
        :class:`~mtnftc.control.approximators.FuzzyBasis`); only ``S_i^T S_i`` changes.
    inputs
        What feeds step i's approximator: ``"errors"`` (z_1..z_i), ``"states"`` (x_1..x_i),
        or either with the reference y_d, y_d', ..., y_d^(i) appended.
    fault_aware
        ``True`` (the paper's setting): the controller knows the mode's ``h'`` and the
        locked sum of the fault phase in force. ``False``: it keeps the healthy
        ``h'`` and assumes nothing is locked.
    external_fault_term
        ``True`` (the paper's): the external-fault term ``v_F`` (46) and its estimate's
        law (48). ``False`` (an ablation): ``v_F = 0`` and ``betahat`` stays at ``betahat_F0``.
    locked_compensation
        ``True`` (the paper's): (45) cancels the locked actuators' sum. ``False`` (an
        ablation): the controller knows ``h'`` of the fault phase but leaves the sum out.
    betahat0, betahat_F0
        Initial estimates (the paper does not give them; zero by default).
    """

    kind: ClassVar[str] = "mtn-ftc"
    q_m: float
    mu: tuple
    c: tuple
    Lambda: tuple
    c_F: float = 1.0
    Lambda_F: float = 1.0
    basis: MTNBasis | RBFNetwork | FuzzyBasis = field(default_factory=MTNBasis)
    inputs: str = "errors"
    fault_aware: bool = True
    betahat0: tuple | None = None
    betahat_F0: float = 0.0
    external_fault_term: bool = True
    locked_compensation: bool = True

    def __post_init__(self) -> None:
        set_ = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731
        set_("q_m", v.divisor(self.q_m, "q_m", "alpha_i = -g_i / q_m (20), (28)"))
        mu = v.vector(self.mu, "mu", check=v.positive)
        if len(mu) < 2:
            raise ScenarioError(f"needs one gain per state (n >= 2), got {len(mu)}", key="mu")
        set_("mu", mu)
        n = len(mu)
        set_("c", v.vector(self.c, "c", n, check=_check_c, broadcast=True))
        set_("Lambda", v.vector(self.Lambda, "Lambda", n, check=v.positive, broadcast=True))
        set_("c_F", _check_c_F(self.c_F, "c_F"))
        set_("Lambda_F", v.positive(self.Lambda_F, "Lambda_F"))
        if not isinstance(self.basis, (MTNBasis, RBFNetwork, FuzzyBasis)):
            raise ScenarioError(
                "expected an MTNBasis, RBFNetwork or FuzzyBasis", key="approximator"
            )
        if self.inputs not in INPUTS:
            raise ScenarioError(
                f"must be one of {', '.join(INPUTS)}, got {self.inputs!r}", key="mtn.inputs"
            )
        for name in ("fault_aware", "external_fault_term", "locked_compensation"):
            if not isinstance(getattr(self, name), bool):
                raise ScenarioError("expected true or false", key=name)
        b0 = (0.0,) * n if self.betahat0 is None else self.betahat0
        set_("betahat0", v.vector(b0, "betahat0", n, check=v.nonnegative, broadcast=True))
        set_("betahat_F0", v.nonnegative(self.betahat_F0, "betahat_F0"))

    @property
    def n(self) -> int:
        """Number of backstepping steps (states)."""
        return len(self.mu)

    def reference_orders(self) -> int:
        """Return how many derivatives of y_d the MTN inputs need (0 if none)."""
        return self.n if self.inputs.endswith("+reference") else 0

    def state_names(self) -> list[str]:
        """Return the names of the controller's own states: its estimates."""
        return [*(f"betahat_{i + 1}" for i in range(self.n)), "betahat"]


def _gain_divisor(value: object, key: str, factors: tuple[float, ...], law: str) -> float:
    """Return ``c > 0`` if each ``f c^2`` (``f`` in ``factors``) the laws divide by is usable.

    Each ``f c^2`` and its reciprocal must be normal doubles, within ``[TINY, 1 / TINY]``
    (2.2e-308 to 4.5e307): ``c = 1e-200`` makes ``2 c^2`` underflow to 0, and a
    ``z^2 S^T S / (2 c^2)`` that divides by 0 is no law.
    """
    c = v.positive(value, key)
    for f in factors:
        d = f * c * c
        if not v.TINY <= d <= 1.0 / v.TINY:
            lo = max(np.sqrt(v.TINY / f) for f in factors)
            hi = min(np.sqrt(1.0 / (v.TINY * f)) for f in factors)
            name = "c^2" if f == 1.0 else f"{f:g} c^2"
            raise ScenarioError(
                f"{c:g} makes {name} = {d:g}, and {law} divide by it: {name} and its "
                f"reciprocal must be normal doubles (>= {v.TINY:.3g}), so {key.split('[')[0]} "
                f"must lie in [{lo:.4g}, {hi:.4g}]",
                key=key,
            )
    return c


def _check_c(value: object, key: str) -> float:
    return _gain_divisor(value, key, (2.0,), "g_i of (20)-(45) and the law (49)")


def _check_c_F(value: object, key: str) -> float:
    return _gain_divisor(value, key, (1.0, 2.0), "v_F (46) and the law (48)")


class ControlSignals(NamedTuple):
    """Everything the control law computes at one instant (or along a trajectory)."""

    gamma: np.ndarray
    zeta: np.ndarray
    eta: np.ndarray
    z: np.ndarray  # (n, ...)
    alpha: np.ndarray  # (n - 1, ...)
    norm_sq: np.ndarray  # S_i^T S_i, (n, ...)
    v_n: np.ndarray
    v_F: np.ndarray
    v0: np.ndarray
    betahat_dot: np.ndarray  # (n, ...)
    betahat_F_dot: np.ndarray


def _mtn_inputs(ctrl: Controller, i: int, x, z, y_d) -> np.ndarray:
    base = z[: i + 1] if ctrl.inputs.startswith("errors") else x[: i + 1]
    if ctrl.inputs.endswith("+reference"):
        return np.concatenate([np.asarray(base), np.asarray(y_d[: i + 2])])
    return np.asarray(base)


def control_law(
    ctrl: Controller,
    funnel: Funnel,
    t,
    x,
    betahat,
    betahat_F,
    y_d,
    h_prime: float,
    locked_sum: float,
) -> ControlSignals:
    """Evaluate the control law and the adaptive laws.

    Parameters
    ----------
    ctrl, funnel
        The controller and the funnel.
    t
        Time(s).
    x, betahat
        States and step estimates, shape ``(n, ...)``.
    betahat_F
        The external-fault estimate.
    y_d
        ``[y_d, y_d', ...]``: at least the value; as many derivatives as the MTN inputs need.
    h_prime, locked_sum
        The ``h'_{n,k}`` and locked sum the controller uses (8).

    Returns
    -------
    ControlSignals
    """
    n = ctrl.n
    x = np.asarray(x, dtype=float)
    gamma = x[0] - y_d[0]
    zeta = funnel.zeta(gamma, t)
    eta = funnel.eta(gamma, t)
    z = [zeta - funnel.z_offset]  # (14)
    alpha, norm_sq = [], []
    for i in range(n):
        ss = ctrl.basis.norm_sq(_mtn_inputs(ctrl, i, x, z, y_d))
        norm_sq.append(ss)
        g = ctrl.mu[i] * z[i] + z[i] * betahat[i] * ss / (2.0 * ctrl.c[i] ** 2)
        if i == n - 1:
            v_n = -(g + locked_sum) / h_prime  # (45)
        else:
            a_i = -g / (ctrl.q_m * eta) if i == 0 else -g / ctrl.q_m  # (20), (28), (36)
            alpha.append(a_i)
            z.append(x[i + 1] - a_i)  # (14)
    z_n, ss_n = z[-1], norm_sq[-1]
    v_F = -(z_n + z_n * betahat_F * ss_n / ctrl.c_F**2) / (2.0 * h_prime)  # (46)
    betahat_F_dot = -ctrl.Lambda_F * betahat_F + z_n**2 * ss_n / (2.0 * ctrl.c_F**2)  # (48)
    if not ctrl.external_fault_term:  # the ablation without (46) and (48)
        v_F, betahat_F_dot = 0.0 * v_F, 0.0 * betahat_F_dot
    z_arr, ss_arr = np.asarray(z), np.asarray(norm_sq)
    lam = np.asarray(ctrl.Lambda).reshape((-1,) + (1,) * (z_arr.ndim - 1))
    c = np.asarray(ctrl.c).reshape(lam.shape)
    betahat_dot = -lam * np.asarray(betahat) + z_arr**2 * ss_arr / (2.0 * c**2)  # (49)
    return ControlSignals(
        gamma,
        zeta,
        eta,
        z_arr,
        np.asarray(alpha),
        ss_arr,
        v_n,
        v_F,
        v_n + v_F,
        betahat_dot,
        betahat_F_dot,
    )
