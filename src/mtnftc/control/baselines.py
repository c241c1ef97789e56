"""Baseline controllers from the literature: approximation-free PPC, and a PID.

Both run in the same closed loop as the paper's controller (same plant, faults,
switching, reference and funnel; the command ``v0`` reaches the actuators as
``u_j = rho_j v0``, (6)), in both engines. Neither uses the plant's model, ``h'`` or the
fault phase.

**PPC** (``kind = "ppc"``): the low-complexity, approximation-free prescribed-performance
controller of Bechlioulis and Rovithakis (Automatica 50 (2014) 1217-1226). No
approximator, no adaptation, one funnel per backstepping step:

    e_1 = gamma,  lambda = gamma / xi(t)  in (-s_min, s_max): the scenario's funnel (9)
    alpha_1 = -k_1 T_1,    T_1 = ln((1 + lambda / s_min) / (1 - lambda / s_max))  (= 2 z_1)
    e_i = x_i - alpha_{i-1},   rho_i(t) = (rho0_i - rho_inf_i) exp(-decay_i t) + rho_inf_i
    alpha_i = -k_i ln((1 + e_i / rho_i) / (1 - e_i / rho_i)),   i = 2..n
    v0 = alpha_n

With ``s_min = s_max`` step 1 is their ``T(xi) = ln((1 + xi) / (1 - xi))`` of ``xi = e / rho``; the
asymmetric form is our reading (it is zero at ``gamma = 0`` and blows up at both edges,
as (14)'s ``z_1`` does: ``T_1 = 2 z_1``). Its theorem needs ``|e_i(0)| < rho_i(0)`` and a
known positive control direction (here ``h_{i,k} > 0`` and ``h' > 0`` in every phase).

**PID** (``kind = "pid"``) on the tracking error, with a filtered derivative (the
derivative of ``gamma`` through ``1 / (tf s + 1)``):

    I' = gamma,   f' = (gamma - f) / tf,   v0 = -(kp gamma + ki I + kd (gamma - f) / tf)

``I(0) = 0`` and ``f(0) = gamma(0)``, so the derivative starts at zero (no kick).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import numpy as np

from mtnftc._base import checks as v
from mtnftc.control.base import CompiledNumbers, ControllerKind, LawOutput
from mtnftc.errors import ScenarioError
from mtnftc.system.funnel import Funnel

__all__ = ["PIDController", "PPCController", "pid_law", "ppc_law", "ppc_widths"]


@dataclass(frozen=True)
class PPCController(ControllerKind):
    """Bechlioulis and Rovithakis' approximation-free prescribed-performance controller.

    Parameters
    ----------
    k
        The gains ``k_1..k_n > 0`` (one per step).
    rho0
        ``rho_i(0)`` of steps 2..n (n - 1 numbers), each larger than ``|e_i(0)|``; ``None``
        (the default): ``2 |e_i(0)| + rho_inf_i``, computed from ``x(0)`` (our choice).
    rho_inf
        ``rho_i(oo) > 0`` of steps 2..n (a number or n - 1 numbers).
    decay
        The decay rates of ``rho_i`` of steps 2..n, ``>= 0`` (a number or n - 1 numbers).
    """

    kind: ClassVar[str] = "ppc"
    gains_key: ClassVar[str] = "k"
    k: tuple
    rho0: tuple | None = None
    rho_inf: tuple | float = 2.0
    decay: tuple | float = 0.5

    def __post_init__(self) -> None:
        set_ = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731
        k = v.vector(self.k, "k", check=v.positive)
        if len(k) < 2:
            raise ScenarioError(f"needs one gain per state (n >= 2), got {len(k)}", key="k")
        set_("k", k)
        m = len(k) - 1
        set_("rho_inf", v.vector(self.rho_inf, "rho_inf", m, check=v.positive, broadcast=True))
        set_("decay", v.vector(self.decay, "decay", m, check=v.nonnegative, broadcast=True))
        if self.rho0 is not None:
            rho0 = v.vector(self.rho0, "rho0", m, check=v.positive, broadcast=True)
            for i, (r0, ri) in enumerate(zip(rho0, self.rho_inf, strict=True)):
                if r0 < ri:
                    raise ScenarioError(
                        f"rho0 {r0:g} is below rho_inf {ri:g}: the funnel of step {i + 2} "
                        "would widen",
                        key=f"rho0[{i}]",
                    )
            set_("rho0", rho0)

    @property
    def n(self) -> int:
        """Number of steps (states)."""
        return len(self.k)

    def reference_orders(self) -> int:
        """Return how many derivatives of y_d the law needs: none."""
        return 0

    def state_names(self) -> list[str]:
        """Return the names of the controller's own states: none."""
        return []

    def inner_funnels(self) -> int:
        """Return n - 1: steps 2..n each keep ``|e_i| < rho_i``."""
        return self.n - 1

    def summary(self) -> str:
        """Return its gains in one line."""
        return f"ppc k={list(self.k)}, rho_inf={list(self.rho_inf)}, decay={list(self.decay)}"

    def check_initial(self, sc, y_d0: float) -> None:
        """Check that each inner funnel starts wider than its error (:func:`ppc_widths`)."""
        ppc_widths(self, sc.funnel, sc.plant.x0, y_d0)

    def constants(self, sc) -> tuple:
        """Return ``rho_i(0)`` of steps 2..n (:func:`ppc_widths`)."""
        y_d0 = float(sc.reference.evaluate(0.0))
        return ppc_widths(self, sc.funnel, sc.plant.x0, y_d0)

    def law(self, loop, t, y, seg) -> LawOutput:
        """Evaluate the PPC (:func:`ppc_law`)."""
        n = loop.n
        out = ppc_law(self, loop.scenario.funnel, t, y[:n], loop.reference(t), loop.constants)
        named = {"v_F": np.zeros_like(np.asarray(out.v0, dtype=float)), **out.named}
        return LawOutput(out.gamma, out.v0, out.rates, named)

    def inner_ratios(self, loop, t, y) -> np.ndarray:
        """Return ``e_i / rho_i`` of steps 2..n (one row each) along ``y``."""
        n = loop.n
        t = np.atleast_1d(np.asarray(t, dtype=float))
        sig = ppc_law(self, loop.scenario.funnel, t, y[:n], loop.reference(t), loop.constants)
        with np.errstate(all="ignore"):
            rows = [sig.named[f"e{i}"] / sig.named[f"rho{i}"] for i in range(2, n + 1)]
        return np.array(rows, dtype=float).reshape(n - 1, t.size)

    def table(self) -> dict:
        """Return the ``[controller]`` table."""
        out = {"kind": "ppc", "k": list(self.k), "rho_inf": list(self.rho_inf)}
        out["decay"] = list(self.decay)
        return out if self.rho0 is None else {**out, "rho0": list(self.rho0)}

    @classmethod
    def from_table(cls, tab, n: int) -> PPCController:
        """Build it from ``[controller]``: ``k`` (one or n), ``rho0``, ``rho_inf``, ``decay``."""
        k = tab.get("k")
        if isinstance(k, list) and len(k) != n:
            raise ScenarioError(
                f"expected {n} gains (one per state), got {len(k)}", key=tab.key("k")
            )
        return tab.build(
            cls,
            k=[k] * n if not isinstance(k, list) else k,
            rho0=tab.get("rho0", None),
            rho_inf=tab.get("rho_inf", 2.0),
            decay=tab.get("decay", 0.5),
        )

    def compiled_numbers(self, sc, constants: tuple) -> CompiledNumbers:
        """Return the gains ``k``, and ``rho_i(0)``, ``rho_i(oo)``, decays from step 2."""
        steps = {"K": self.k}
        inner = {"RHO0": constants, "RHO_INF": self.rho_inf, "DECAY": self.decay}
        return CompiledNumbers({}, steps, (), inner)


@dataclass(frozen=True)
class PIDController(ControllerKind):
    """A PID on the tracking error with a filtered derivative.

    Parameters
    ----------
    kp
        Proportional gain, ``> 0``.
    ki, kd
        Integral and derivative gains, ``>= 0``.
    tf
        The derivative filter's time constant, ``> 0`` s.
    """

    kind: ClassVar[str] = "pid"
    kp: float
    ki: float = 0.0
    kd: float = 0.0
    tf: float = 0.01

    def __post_init__(self) -> None:
        set_ = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731
        set_("kp", v.positive(self.kp, "kp"))
        set_("ki", v.nonnegative(self.ki, "ki"))
        set_("kd", v.nonnegative(self.kd, "kd"))
        set_("tf", v.divisor(self.tf, "tf", "the filtered derivative (gamma - filtered) / tf"))

    def reference_orders(self) -> int:
        """Return how many derivatives of y_d the law needs: none."""
        return 0

    def state_names(self) -> list[str]:
        """Return the names of the controller's own states."""
        return ["pid_integral", "pid_filter"]

    def state_decays(self) -> list[float | None]:
        """Return 0 for the integral, ``1 / tf`` for the derivative's filter."""
        return [0.0, 1.0 / self.tf]

    def summary(self) -> str:
        """Return its gains in one line."""
        return f"pid kp={self.kp:g}, ki={self.ki:g}, kd={self.kd:g}, tf={self.tf:g}"

    def initial_state(self, sc) -> list[float]:
        """Return ``I(0) = 0`` and ``f(0) = gamma(0)`` (no derivative kick)."""
        return [0.0, sc.plant.x0[0] - float(sc.reference.evaluate(0.0))]

    def law(self, loop, t, y, seg) -> LawOutput:
        """Evaluate the PID (:func:`pid_law`)."""
        n = loop.n
        out = pid_law(self, t, y[:n], y[n:], loop.reference(t))
        named = {"v_F": np.zeros_like(np.asarray(out.v0, dtype=float)), **out.named}
        return LawOutput(out.gamma, out.v0, out.rates, named)

    def table(self) -> dict:
        """Return the ``[controller]`` table."""
        return {"kind": "pid", "kp": self.kp, "ki": self.ki, "kd": self.kd, "tf": self.tf}

    @classmethod
    def from_table(cls, tab, n: int) -> PIDController:
        """Build it from ``[controller]``: ``kp`` (required), ``ki``, ``kd``, ``tf``."""
        kwargs = {"kp": tab.get("kp"), "ki": tab.get("ki", 0.0), "kd": tab.get("kd", 0.0)}
        return tab.build(cls, **kwargs, tf=tab.get("tf", 0.01))

    def compiled_numbers(self, sc, constants: tuple) -> CompiledNumbers:
        """Return the gains and the derivative filter's time constant."""
        scalars = {"KP": self.kp, "KI": self.ki, "KD": self.kd, "TF": self.tf}
        return CompiledNumbers(scalars, {})


class BaselineSignals(NamedTuple):
    """A baseline's command, its states' derivatives and its own named signals."""

    gamma: np.ndarray
    v0: np.ndarray
    rates: list  # d/dt of the controller's states
    named: dict


def _ppc_step(k: float, e, rho):
    """Return ``alpha = -k ln((1 + e / rho) / (1 - e / rho))`` (NaN outside the funnel)."""
    ratio = e / rho
    with np.errstate(invalid="ignore", divide="ignore"):
        return -k * np.log((1.0 + ratio) / (1.0 - ratio))


def ppc_law(ctrl: PPCController, funnel: Funnel, t, x, y_d, rho0) -> BaselineSignals:
    """Evaluate the PPC law at ``t`` for states ``x`` (rows); ``rho0`` as :func:`ppc_widths`."""
    x = np.asarray(x, dtype=float)
    gamma = x[0] - y_d[0]
    alpha = -ctrl.k[0] * (2.0 * funnel.z1(gamma, t))
    named = {"e1": gamma, "alpha1": alpha}
    for i in range(1, ctrl.n):
        r0, ri, lam = rho0[i - 1], ctrl.rho_inf[i - 1], ctrl.decay[i - 1]
        rho = (r0 - ri) * np.exp(-lam * np.asarray(t, dtype=float)) + ri
        e = x[i] - alpha
        alpha = _ppc_step(ctrl.k[i], e, rho)
        named.update({f"e{i + 1}": e, f"rho{i + 1}": rho, f"alpha{i + 1}": alpha})
    return BaselineSignals(gamma, alpha, [], named)


def ppc_widths(ctrl: PPCController, funnel: Funnel, x0, y_d0: float) -> tuple:
    """Return ``rho_i(0)`` of steps 2..n: as given, or ``2 |e_i(0)| + rho_inf_i``.

    Raises
    ------
    ScenarioError
        If a given ``rho_i(0)`` does not contain ``e_i(0)`` (the theorem's condition).
    """
    x0 = np.asarray(x0, dtype=float)
    alpha = -ctrl.k[0] * (2.0 * float(funnel.z1(x0[0] - y_d0, 0.0)))
    out = []
    for i in range(1, ctrl.n):
        e = float(x0[i] - alpha)
        r0 = 2.0 * abs(e) + ctrl.rho_inf[i - 1] if ctrl.rho0 is None else ctrl.rho0[i - 1]
        if not abs(e) < r0:
            raise ScenarioError(
                f"rho0 {r0:g} does not contain e_{i + 1}(0) = {e:.6g}: the funnel of step "
                f"{i + 1} must start wider than its error (|e_i(0)| < rho_i(0))",
                key=f"controller.rho0[{i - 1}]",
            )
        out.append(r0)
        alpha = float(_ppc_step(ctrl.k[i], e, r0))
    return tuple(out)


def pid_law(ctrl: PIDController, t, x, states, y_d) -> BaselineSignals:
    """Evaluate the PID at ``t`` for states ``x`` and ``states = [I, f]`` (rows)."""
    x = np.asarray(x, dtype=float)
    gamma = x[0] - y_d[0]
    integral, filtered = states[0], states[1]
    derivative = (gamma - filtered) / ctrl.tf
    v0 = -(ctrl.kp * gamma + ctrl.ki * integral + ctrl.kd * derivative)
    named = {"pid_p": -ctrl.kp * gamma, "pid_i": -ctrl.ki * integral}
    named["pid_d"] = -ctrl.kd * derivative
    return BaselineSignals(gamma, v0, [gamma, derivative], named)
