"""Actuator faults, (3)-(8): loss of effectiveness and lock-in-place.

From its fault time on, actuator j either delivers ``v_j = w_j u_j`` (loss of
effectiveness) or ``v_j = vbar_j`` (lock-in-place). With ``u_j = rho_j v0`` (6),
the input term of the last state equation becomes (8)

    sum_j hbar_{n_j,k} v_j = h'_{n,k} v0 + sum_{j locked} hbar_{n_j,k} vbar_j,
    h'_{n,k} = sum_{j not locked} w_j hbar_{n_j,k} rho_j.

A *phase* is an interval between consecutive actuator-fault times; phase 0 is
the healthy one. When one actuator has several faults, the latest in force wins.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import _validate as v
from .errors import ScenarioError

__all__ = ["ActuatorFaults", "LockInPlace", "LossOfEffectiveness", "PhaseInputs"]


@dataclass(frozen=True)
class LossOfEffectiveness:
    """Actuator ``actuator`` (1-based) keeps the fraction ``w`` in (0, 1] from ``time`` on, (3)."""

    actuator: int
    time: float
    w: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "actuator", v.integer(self.actuator, "actuator", low=1))
        object.__setattr__(self, "time", v.nonnegative(self.time, "time"))
        w = v.real(self.w, "w")
        if not 0.0 < w <= 1.0:
            raise ScenarioError(f"must lie in (0, 1], got {w:g}", key="w")
        object.__setattr__(self, "w", w)


@dataclass(frozen=True)
class LockInPlace:
    """Actuator ``actuator`` (1-based) is stuck at ``value`` from ``time`` on, (4)."""

    actuator: int
    time: float
    value: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "actuator", v.integer(self.actuator, "actuator", low=1))
        object.__setattr__(self, "time", v.nonnegative(self.time, "time"))
        object.__setattr__(self, "value", v.real(self.value, "value"))


@dataclass(frozen=True)
class PhaseInputs:
    """What the actuators do during one fault phase."""

    start: float
    w: np.ndarray  # effectiveness, 1 where healthy or locked
    locked: np.ndarray  # bool mask
    vbar: np.ndarray  # lock values, 0 where not locked

    def h_prime(self, hbar, rho) -> float:
        """Return h'_{n,k} = sum over unlocked j of w_j hbar_j rho_j, (8)."""
        hbar = np.asarray(hbar, dtype=float)
        return float(np.sum(np.where(self.locked, 0.0, self.w * hbar * np.asarray(rho))))

    def locked_sum(self, hbar) -> float:
        """Return sum over locked j of hbar_j vbar_j, (8)."""
        return float(np.sum(np.where(self.locked, np.asarray(hbar, dtype=float) * self.vbar, 0.0)))

    def outputs(self, u):
        """Return the actuator outputs v_j given the commands u_j (rows of ``u``), (5)."""
        u = np.asarray(u, dtype=float)
        shape = (-1,) + (1,) * (u.ndim - 1)
        return np.where(
            self.locked.reshape(shape), self.vbar.reshape(shape), self.w.reshape(shape) * u
        )


@dataclass(frozen=True)
class ActuatorFaults:
    """The actuators: gains ``rho_j`` (6) and the faults that strike them.

    Parameters
    ----------
    rho
        The constant command gains ``rho_j > 0``, one per actuator.
    faults
        Any number of :class:`LossOfEffectiveness` and :class:`LockInPlace`.
    """

    rho: tuple
    faults: tuple = ()

    def __post_init__(self) -> None:
        rho = v.vector(self.rho, "rho", check=v.positive)
        if not rho:
            raise ScenarioError("needs at least one actuator", key="rho")
        object.__setattr__(self, "rho", rho)
        faults = tuple(self.faults)
        for i, fault in enumerate(faults):
            if not isinstance(fault, (LossOfEffectiveness, LockInPlace)):
                raise ScenarioError(
                    f"expected a LossOfEffectiveness or LockInPlace, got {type(fault).__name__}",
                    key=f"faults[{i}]",
                )
            if fault.actuator > len(rho):
                raise ScenarioError(
                    f"actuator {fault.actuator} does not exist (there are {len(rho)})",
                    key=f"faults[{i}].actuator",
                )
        object.__setattr__(self, "faults", faults)

    @property
    def p(self) -> int:
        """Number of actuators."""
        return len(self.rho)

    @property
    def times(self) -> list[float]:
        """The distinct fault times, sorted."""
        return sorted({f.time for f in self.faults})

    def phases(self) -> list[PhaseInputs]:
        """Return the fault phases in time order; phase 0 is healthy and starts at 0."""
        p = self.p
        w, locked, vbar = np.ones(p), np.zeros(p, dtype=bool), np.zeros(p)
        phases = [PhaseInputs(0.0, w.copy(), locked.copy(), vbar.copy())]
        ordered = sorted(enumerate(self.faults), key=lambda item: (item[1].time, item[0]))
        for time in self.times:
            for _, fault in ordered:
                if fault.time != time:
                    continue
                j = fault.actuator - 1
                if isinstance(fault, LockInPlace):
                    locked[j], vbar[j], w[j] = True, fault.value, 1.0
                else:
                    locked[j], vbar[j], w[j] = False, 0.0, fault.w
            if time == 0.0:
                phases[0] = PhaseInputs(0.0, w.copy(), locked.copy(), vbar.copy())
            else:
                phases.append(PhaseInputs(time, w.copy(), locked.copy(), vbar.copy()))
        return phases

    def phase_index(self, t: float) -> int:
        """Return the index of the phase in force on the open interval right after ``t``."""
        return sum(1 for time in self.times if 0.0 < time <= t)
