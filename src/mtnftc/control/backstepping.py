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

import warnings
from dataclasses import dataclass, field
from typing import ClassVar, NamedTuple

import numpy as np

from mtnftc._base import checks as v
from mtnftc._base.expr import is_finite_real
from mtnftc.control.approximators import APPROXIMATORS, FuzzyBasis, RBFNetwork, grid_centres
from mtnftc.control.base import CompiledNumbers, ControllerKind, LawOutput, exact_inverse
from mtnftc.control.taylor import MAX_TERMS, MTNBasis
from mtnftc.errors import ScenarioError
from mtnftc.system.funnel import Funnel
from mtnftc.system.plant import value_at

__all__ = ["INPUTS", "ControlSignals", "Controller", "control_law"]

INPUTS = ("errors", "states", "errors+reference", "states+reference")


@dataclass(frozen=True)
class Controller(ControllerKind):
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
    gains_key: ClassVar[str] = "mu"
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

    def adapted_parameters(self) -> int:
        """Return how many estimates it adapts: betahat_1..n, and betahat (with v_F)."""
        return self.n + (1 if self.external_fault_term else 0)

    def basis_terms(self) -> int:
        """Return the approximators' nodes summed over the n steps (step i: q_i inputs)."""
        extra = 1 if self.reference_orders() else 0
        return sum(self.basis.size((i + 1) * (1 + extra) + extra) for i in range(self.n))

    def estimate_count(self) -> int:
        """Return n + 1: all its states are estimates."""
        return self.n + 1

    def state_decays(self) -> list[float | None]:
        """Return ``Lambda_1..n`` (49), then ``Lambda_F`` (48) or None without ``v_F``."""
        return [*self.Lambda, self.Lambda_F if self.external_fault_term else None]

    def has_assumption_1(self) -> bool:
        """Return True: Theorem 1 assumes ``0 < q_m <= h_{i,k}``."""
        return True

    def summary(self) -> str:
        """Return its ``q_m``, ``mu``, approximator and inputs in one line."""
        basis = _approximator_line(self.basis)
        return f"q_m={self.q_m:g}, mu={list(self.mu)}, {basis} on {self.inputs}"

    def initial_state(self, sc) -> list[float]:
        """Return ``betahat_1..n(0), betahat(0)``."""
        return [*self.betahat0, self.betahat_F0]

    def known_phase(self, phase, healthy) -> tuple:
        """Fault aware (the paper's): the phase itself; unaware: the healthy one.

        With ``locked_compensation = false`` the phase is used without its locked sum.
        """
        known = phase if self.fault_aware else healthy
        return known, self.fault_aware and self.locked_compensation

    def uses_fault_terms(self) -> bool:
        """Return True: the law (45), (46) divides by ``h'`` and cancels the locked sum (8)."""
        return True

    def check(self, sc) -> None:
        """Check the gains' number, and the size of the last step's MTN."""
        super().check(sc)
        n = sc.n
        q = n + (n + 1 if self.reference_orders() else 0)  # inputs of the last MTN
        # A grid network's norm factorises (approximators): only the MTN's terms are formed.
        if isinstance(self.basis, MTNBasis) and self.basis.size(q) > MAX_TERMS:
            raise ScenarioError(
                f"the MTN of step {n} would have {self.basis.size(q)} terms ({q} inputs), "
                f"more than {MAX_TERMS}",
                key="controller.mtn.order",
            )

    def warn_assumptions(self, sc) -> None:
        """Check Assumption 1, ``0 < q_m <= h_{i,k}``: where h is constant, and at x(0).

        A constant ``h_{i,k} < q_m`` is an error; a non-constant one below ``q_m`` at
        ``x(0)`` a warning (the claims check tests it along the computed trajectory).
        """
        below = []  # warned only if no constant h is below q_m (that is an error)
        for k, mode in enumerate(sc.plant.modes, start=1):
            for i, h in enumerate(mode.h, start=1):
                constant = not h.free_symbols
                number = value_at(h, sc.plant.x0)
                if not is_finite_real(number) or self.q_m <= number.real:
                    continue
                where = f"h_{{{i},{k}}}" + ("" if constant else "(x(0))")
                text = f"{self.q_m:g} exceeds {where} = {number.real:g} " + ASSUMPTION_1
                if constant:
                    raise ScenarioError(text, key="controller.q_m")
                below.append(f"controller.q_m: {text}")
        for text in below:  # at the line that made the Scenario
            warnings.warn(text, UserWarning, stacklevel=5)

    def signals(self, loop, t, y, seg) -> ControlSignals:
        """Evaluate (14)-(49) with the segment's ``h'`` and locked sum as the loop knows them."""
        n = loop.n
        h_prime, locked = loop.fault_terms(t, y, seg)
        return control_law(
            self,
            loop.scenario.funnel,
            t,
            y[:n],
            y[n : 2 * n],
            y[2 * n],
            loop.reference(t),
            h_prime,
            locked,
        )

    def law(self, loop, t, y, seg) -> LawOutput:
        """Evaluate the law (:meth:`signals`): the command, the estimates' rates, z and v_F."""
        sig = self.signals(loop, t, y, seg)
        named = {"v_F": sig.v_F, **{f"z{i + 1}": sig.z[i] for i in range(loop.n)}}
        return LawOutput(sig.gamma, sig.v0, [*sig.betahat_dot, sig.betahat_F_dot], named)

    def table(self) -> dict:
        """Return the ``[controller]`` table (no ``kind``: the paper's is the default)."""
        return {
            "q_m": self.q_m,
            "mu": list(self.mu),
            "c": list(self.c),
            "Lambda": list(self.Lambda),
            "c_F": self.c_F,
            "Lambda_F": self.Lambda_F,
            "fault_aware": self.fault_aware,
            "betahat0": list(self.betahat0),
            "betahat_F0": self.betahat_F0,
            "external_fault_term": self.external_fault_term,
            "locked_compensation": self.locked_compensation,
            **_approximator_table(self),
        }

    @classmethod
    def from_table(cls, tab, n: int) -> Controller:
        """Build it from ``[controller]``, with ``[controller.mtn]`` or ``.approximator``."""
        mu = tab.get("mu")
        if isinstance(mu, list) and len(mu) != n:
            # Checked first: otherwise c or Lambda (n values) would be blamed for it.
            raise ScenarioError(
                f"expected {n} gains (one per state), got {len(mu)}", key=tab.key("mu")
            )
        basis, inputs = _approximator_from_table(tab)
        kwargs = {k: tab.get(k, d) if d is not _REQUIRED else tab.get(k) for k, d in _KEYS}
        return tab.build(cls, basis=basis, inputs=inputs, **kwargs)

    def compiled_numbers(self, sc, constants: tuple) -> CompiledNumbers:
        """Return the gains, ``c_F``, ``Lambda_F``, the basis and its inputs."""
        grid = self.basis.kind in ("rbf", "fuzzy")
        scalars = {"Q_M": self.q_m, "C_F": self.c_F, "LAMBDA_F": self.Lambda_F}
        # as the law forms them: c_F c_F, 2 c_F c_F and 2 c_i c_i
        scalars["INV_CF2"] = exact_inverse(self.c_F * self.c_F)
        scalars["INV_2CF2"] = exact_inverse(2.0 * self.c_F * self.c_F)
        if grid:
            scalars["WIDTH"] = self.basis.width
        steps = {"MU": self.mu, "C": self.c, "LAMBDA": self.Lambda}
        steps["INV_2C2"] = [exact_inverse(2.0 * ci * ci) for ci in self.c]
        return CompiledNumbers(scalars, steps, self.basis.centres if grid else ())

    def compiled_ints(self) -> dict:
        """Return the basis, its order, what feeds it, and whether ``v_F`` is on."""
        return {
            "BASIS": BASIS_CODES[self.basis.kind],
            "ORDER": self.basis.order,
            "ON_STATES": int(self.inputs.startswith("states")),
            "WITH_REF": int(self.inputs.endswith("+reference")),
            "EXTERNAL_TERM": int(self.external_fault_term),
        }


ASSUMPTION_1 = "(Assumption 1: 0 < q_m <= h_{i,k})"
# The driver's number of each basis (Ipar.BASIS).
BASIS_CODES = {"pure": 0, "full": 1, "rbf": 2, "fuzzy": 3}
_REQUIRED = object()
# [controller]'s own keys, and their defaults (_REQUIRED: none)
_KEYS = (
    ("q_m", _REQUIRED),
    ("mu", _REQUIRED),
    ("c", 1.0),
    ("Lambda", 1.0),
    ("c_F", 1.0),
    ("Lambda_F", 1.0),
    ("fault_aware", True),
    ("betahat0", 0.0),
    ("betahat_F0", 0.0),
    ("external_fault_term", True),
    ("locked_compensation", True),
)


def _approximator_line(basis) -> str:
    """Return the approximator in a few words: ``MTN pure m=2``, ``RBF 9 centres, w=1.5``."""
    if basis.kind in ("pure", "full"):
        return f"MTN {basis.kind} m={basis.order}"
    name = "RBF" if basis.kind == "rbf" else "fuzzy"
    return f"{name} {basis.order} centres, w={basis.width:g},"


def _approximator_table(c: Controller) -> dict:
    """Return the approximator's table: ``mtn`` for the MTN (as before), else ``approximator``."""
    if isinstance(c.basis, MTNBasis):
        return {"mtn": {"basis": c.basis.kind, "order": c.basis.order, "inputs": c.inputs}}
    table = {"kind": c.basis.kind, "centres": list(c.basis.centres), "width": c.basis.width}
    return {"approximator": {**table, "inputs": c.inputs}}


def _centres(tab) -> tuple:
    """Return a grid network's centres: a list, or ``{low, high, num}`` evenly spaced."""
    value = tab.get("centres")
    if isinstance(value, dict):
        grid = type(tab)(value, tab.key("centres"))
        low, high, num = grid.get("low"), grid.get("high"), grid.get("num")
        grid.done()
        return tab.build(grid_centres, low=low, high=high, num=num)
    return value


def _approximator_from_table(tab):
    """Return ``(basis, inputs)`` of ``[controller.approximator]`` or ``[controller.mtn]``."""
    if "approximator" in tab.data and "mtn" in tab.data:
        raise ScenarioError(
            "give [controller.approximator] or [controller.mtn], not both",
            key=tab.key("approximator"),
        )
    ap = tab.table("approximator", required=False)
    if ap is None:  # [controller.mtn], the table of the paper's MTN (as before)
        mt = tab.table("mtn", required=False) or type(tab)({}, "controller.mtn")
        basis = mt.build(MTNBasis, kind=mt.string("basis", "pure"), order=mt.get("order", 2))
        inputs = mt.string("inputs", "errors")
        mt.done()
        return basis, inputs
    kind = ap.string("kind", "mtn")
    if kind not in APPROXIMATORS:
        raise ScenarioError(
            f"must be one of {', '.join(APPROXIMATORS)}, got {kind!r}", key=ap.key("kind")
        )
    if kind == "mtn":
        basis = ap.build(MTNBasis, kind=ap.string("basis", "pure"), order=ap.get("order", 2))
    else:
        network = RBFNetwork if kind == "rbf" else FuzzyBasis
        basis = ap.build(network, centres=_centres(ap), width=ap.get("width", None))
    inputs = ap.string("inputs", "errors")
    ap.done()
    return basis, inputs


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
