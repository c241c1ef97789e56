"""Actuator faults, (3)-(8), and the kinds beyond the paper: float, bias, stuck, ramps.

From its fault time on, actuator j either delivers ``v_j = w_j u_j`` (loss of
effectiveness, (3)) or ``v_j = vbar_j`` (lock-in-place, (4)). Beyond the paper, it may
*float* (``v_j = 0``), be *biased* (``v_j = w_j u_j + b_j``), be *stuck* (locked at the
value it delivered just before the fault, known only at run time), or lose its
effectiveness gradually (``ramp``: ``w_j`` goes linearly from 1 to its final value over
``ramp`` seconds; the ramp's end is a change time, so ``w_j`` is affine in ``t`` on
every phase). Any fault may end:
with ``until`` it is in force on ``[time, until)`` only (an intermittent fault), and
with ``period`` and ``repeat`` as well on ``[time + k period, until + k period)``,
``k = 0 .. repeat - 1`` (a periodic on/off pattern; a listed one is several faults). Every
kind is affine in the command, ``v_j = W_j u_j + V_j``; with ``u_j = rho_j v0`` (6) the
input term of the last state equation becomes (8), extended by the biases,

    sum_j hbar_{n_j,k} v_j = h'_{n,k} v0 + sum_{j locked} hbar_{n_j,k} vbar_j
                                          + sum_{j biased} hbar_{n_j,k} b_j,
    h'_{n,k} = sum_{j not locked} w_j hbar_{n_j,k} rho_j     (w_j = 0 where floating).

A *phase* is an interval between consecutive change times (a fault's onset or end, a
ramp's end);
phase 0 is the one from t = 0. When several faults are in force on one actuator, the
latest (by onset; at equal onsets the later in the list) wins; when it ends, the
latest of those still in force takes over, or the actuator is healthy again.
"""

from __future__ import annotations

import math
import operator
import struct
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import NamedTuple

import numpy as np

from mtnftc._base import checks as v
from mtnftc.errors import ScenarioError

__all__ = [
    "FAULT_KINDS",
    "ActuatorFaults",
    "Bias",
    "Floating",
    "LockInPlace",
    "LossOfEffectiveness",
    "PhaseInputs",
    "PhaseStack",
    "Stuck",
]


MAX_REPEAT = 1000
"""Most occurrences of one periodic fault (each adds two phases, each phase is checked)."""


def _check_common(fault) -> None:
    """Check ``actuator``, ``time``, ``until`` and a periodic pattern's ``period``, ``repeat``."""
    set_ = lambda name, value: object.__setattr__(fault, name, value)  # noqa: E731
    set_("actuator", v.integer(fault.actuator, "actuator", low=1))
    set_("time", v.nonnegative(fault.time, "time"))
    if fault.until is not None:
        until = v.real(fault.until, "until")
        if until <= fault.time:
            raise ScenarioError(
                f"must be after the fault's time {fault.time:g}, got {until:g}", key="until"
            )
        set_("until", until)
    set_("repeat", v.integer(fault.repeat, "repeat", low=1, high=MAX_REPEAT))
    if fault.period is None:
        if fault.repeat > 1:
            raise ScenarioError("a repeated fault needs a period", key="repeat")
        return
    if fault.until is None:
        raise ScenarioError(
            "a periodic fault needs until (the end of its first on-time)", key="period"
        )
    period, on = v.positive(fault.period, "period"), fault.until - fault.time
    if period <= on:
        raise ScenarioError(
            f"must exceed the on-time until - time = {on:g}, got {period:g}", key="period"
        )
    set_("period", period)


def _occurrences(fault) -> list[tuple[float, float]]:
    """Return the intervals ``[start, end)`` on which ``fault`` is in force."""
    end = math.inf if fault.until is None else fault.until
    if fault.period is None:
        return [(fault.time, end)]
    return [(fault.time + k * fault.period, end + k * fault.period) for k in range(fault.repeat)]


def _check_w(w: object) -> float:
    w = v.real(w, "w")
    if not 0.0 < w <= 1.0:
        raise ScenarioError(f"must lie in (0, 1], got {w:g}", key="w")
    return w


@dataclass(frozen=True)
class LossOfEffectiveness:
    """Actuator ``actuator`` (1-based) keeps the fraction ``w`` in (0, 1] from ``time`` on, (3).

    Every kind takes ``until`` (the fault ends then: in force on ``[time, until)``; None:
    it never does) and ``period``, ``repeat`` (it recurs ``repeat`` times, every
    ``period`` s, each time for ``until - time`` s; ``period`` None: once).

    ``ramp`` (seconds, None: at once) makes the loss gradual: the effectiveness goes
    linearly from 1 at the onset to ``w`` at ``onset + ramp`` and stays there (each
    occurrence of a periodic fault ramps again; one that ends first is cut short).
    """

    actuator: int
    time: float
    w: float
    until: float | None = None
    period: float | None = None
    repeat: int = 1
    ramp: float | None = None
    kind = "loss_of_effectiveness"

    def __post_init__(self) -> None:
        _check_common(self)
        object.__setattr__(self, "w", _check_w(self.w))
        if self.ramp is not None:
            object.__setattr__(self, "ramp", v.positive(self.ramp, "ramp"))

    def action(self) -> tuple[bool, float, float, float]:
        """Return ``(locked, vbar, w, bias)`` of the actuator while the fault is in force."""
        return False, 0.0, self.w, 0.0


@dataclass(frozen=True)
class LockInPlace:
    """Actuator ``actuator`` (1-based) is stuck at ``value`` from ``time`` on, (4)."""

    actuator: int
    time: float
    value: float
    until: float | None = None
    period: float | None = None
    repeat: int = 1
    kind = "lock_in_place"

    def __post_init__(self) -> None:
        _check_common(self)
        object.__setattr__(self, "value", v.real(self.value, "value"))

    def action(self) -> tuple[bool, float, float, float]:
        """Return ``(locked, vbar, w, bias)`` of the actuator while the fault is in force."""
        return True, self.value, 1.0, 0.0


@dataclass(frozen=True)
class Stuck:
    """Actuator ``actuator`` (1-based) is stuck from ``time`` on at the value it delivered.

    A lock-in-place (4) whose ``vbar_j = v_j(time^-)``, what the actuator delivered just
    before the fault (saturated, if it saturates), known only at run time: the closed
    loop keeps it as a state of its own (``v<j>_stuck``). ``time`` must be positive (at
    ``t = 0`` the actuator has delivered nothing yet).
    """

    actuator: int
    time: float
    until: float | None = None
    period: float | None = None
    repeat: int = 1
    kind = "stuck"

    def __post_init__(self) -> None:
        _check_common(self)
        if self.time <= 0.0:
            raise ScenarioError(
                "must be positive: a stuck actuator keeps what it delivered before the fault",
                key="time",
            )

    def action(self) -> tuple[bool, float, float, float]:
        """Return ``(locked, vbar, w, bias)``: locked, its value taken at run time (0 here)."""
        return True, 0.0, 1.0, 0.0


@dataclass(frozen=True)
class Floating:
    """Actuator ``actuator`` (1-based) floats from ``time`` on: it delivers ``v_j = 0``.

    In (8) it is an actuator of effectiveness 0: it leaves ``h'`` and adds nothing.
    """

    actuator: int
    time: float
    until: float | None = None
    period: float | None = None
    repeat: int = 1
    kind = "float"

    def __post_init__(self) -> None:
        _check_common(self)

    def action(self) -> tuple[bool, float, float, float]:
        """Return ``(locked, vbar, w, bias)`` of the actuator while the fault is in force."""
        return False, 0.0, 0.0, 0.0


@dataclass(frozen=True)
class Bias:
    """Actuator ``actuator`` (1-based) delivers ``v_j = w u_j + value`` from ``time`` on.

    ``w`` (default 1, a pure bias) in (0, 1] is its remaining effectiveness. The
    fault-aware controller cancels ``hbar_j value`` in (45) as it cancels a lock value.
    """

    actuator: int
    time: float
    value: float
    w: float = 1.0
    until: float | None = None
    period: float | None = None
    repeat: int = 1
    kind = "bias"

    def __post_init__(self) -> None:
        _check_common(self)
        object.__setattr__(self, "value", v.real(self.value, "value"))
        object.__setattr__(self, "w", _check_w(self.w))

    def action(self) -> tuple[bool, float, float, float]:
        """Return ``(locked, vbar, w, bias)`` of the actuator while the fault is in force."""
        return False, 0.0, self.w, self.value


FAULT_KINDS = {k.kind: k for k in (LossOfEffectiveness, LockInPlace, Stuck, Floating, Bias)}
"""The fault classes by their scenario-file ``kind``."""


@dataclass(frozen=True)
class PhaseInputs:
    """What the actuators do during one fault phase: ``v_j = W_j(t) u_j + V_j``.

    ``W_j(t)`` is constant but where a ramp is in force (``ramp_start_j <= t <
    ramp_end_j``): there ``w_j(t) = 1 + (w_j - 1) (t - ramp_start_j) / (ramp_end_j -
    ramp_start_j)``, and ``w_j`` after it. A stuck actuator's ``V_j`` is the run-time
    value of its slot ``stuck_j`` (the closed loop's stuck state; -1: not stuck);
    ``capture_j`` is the slot that takes ``v_j(start^-)`` at the phase's start (-1: none).
    """

    start: float
    w: np.ndarray  # effectiveness (a ramp's final one), 1 where healthy or locked, 0 floating
    locked: np.ndarray  # bool mask (stuck actuators included)
    vbar: np.ndarray  # lock values, 0 where not locked (and where stuck)
    bias: np.ndarray = field(default=None)  # biases b_j, 0 where not biased (None: all 0)
    ramp_start: np.ndarray = field(default=None)  # NaN where no ramp (None: none)
    ramp_end: np.ndarray = field(default=None)
    stuck: np.ndarray = field(default=None)  # slot per actuator, -1 where not stuck
    capture: np.ndarray = field(default=None)  # slot captured at the start, -1: none

    def __post_init__(self) -> None:
        given = (self.bias, self.ramp_start, self.ramp_end, self.stuck, self.capture)
        if all(x is not None for x in given):
            return  # every field given (as ActuatorFaults gives them)
        p = np.asarray(self.w).shape
        for name, fill in (("bias", 0.0), ("ramp_start", np.nan), ("ramp_end", np.nan)):
            if getattr(self, name) is None:
                object.__setattr__(self, name, np.full(p, fill))
        for name in ("stuck", "capture"):
            if getattr(self, name) is None:
                object.__setattr__(self, name, np.full(p, -1, dtype=int))

    # Cached (the fields are frozen): segments and checks ask them many times per run.
    @cached_property
    def gain(self) -> np.ndarray:
        """Return ``W_j`` after any ramp: ``w_j``, 0 where locked."""
        return np.where(self.locked, 0.0, self.w)

    @cached_property
    def has_ramp(self) -> bool:
        """Whether some actuator's fault in this phase has a ramp (in force or ended)."""
        return bool(np.isfinite(self.ramp_start).any())

    @cached_property
    def ramping(self) -> bool:
        """Whether a ramp is in force on some actuator in this phase."""
        if not self.has_ramp:
            return False
        with np.errstate(invalid="ignore"):
            return bool(((self.ramp_start <= self.start) & (self.start < self.ramp_end)).any())

    def gain_at(self, t) -> np.ndarray:
        """Return ``W_j(t)``: rows per actuator (a second axis for an array ``t``)."""
        if not self.ramping:
            if isinstance(t, float) or np.ndim(t) == 0:
                return self.gain
            return self.gain[:, None] * np.ones(np.shape(t))
        t = np.asarray(t, dtype=float)
        a, b = self.ramp_start, self.ramp_end
        if t.ndim:
            a, b = a[:, None], b[:, None]
        with np.errstate(invalid="ignore"):
            frac = np.clip((t - a) / (b - a), 0.0, 1.0)
        w = self.w if t.ndim == 0 else self.w[:, None]
        ramped = np.where(np.isnan(a), w, 1.0 + (w - 1.0) * frac)
        locked = self.locked if t.ndim == 0 else self.locked[:, None]
        return np.where(locked, 0.0, ramped)

    def gain_rate(self, t: float) -> np.ndarray:
        """Return ``dW_j/dt`` on the open interval right after ``t`` (0 off a ramp)."""
        if not self.has_ramp:
            return np.zeros(self.w.shape)
        a, b = self.ramp_start, self.ramp_end
        with np.errstate(invalid="ignore"):
            on = (a <= t) & (t < b) & ~self.locked
            rate = (self.w - 1.0) / (b - a)
        return np.where(on, rate, 0.0)

    @cached_property
    def offset(self) -> np.ndarray:
        """Return ``V_j``: the lock value where locked, else the bias (0 if none)."""
        return np.where(self.locked, self.vbar, self.bias)

    # The sums below are np.sum's (np.add.reduce over every axis, without its wrapper):
    # a batch forms them thousands of times, on a few actuators each.
    def h_prime(self, hbar, rho, t: float | None = None) -> float:
        """Return h'_{n,k} = sum over unlocked j of w_j(t) hbar_j rho_j, (8) (t: the start)."""
        hbar = np.asarray(hbar, dtype=float)
        gain = self.gain_at(self.start if t is None else t)
        return float(_sum(gain * hbar * np.asarray(rho)))

    def h_prime_rate(self, hbar, rho, t: float) -> float:
        """Return ``d h'_{n,k} / dt`` right after ``t`` (nonzero only on a ramp)."""
        if not self.has_ramp:
            return 0.0
        hbar = np.asarray(hbar, dtype=float)
        return float(_sum(self.gain_rate(t) * hbar * np.asarray(rho)))

    def locked_sum(self, hbar) -> float:
        """Return sum over locked j of hbar_j vbar_j plus sum over biased j of hbar_j b_j, (8).

        A stuck actuator's value is not in it (it is a state of the run: :meth:`outputs`).
        """
        return float(_sum(np.asarray(hbar, dtype=float) * self.offset))

    def outputs(self, u, t=None, stuck_values=None):
        """Return the actuator outputs v_j given the commands u_j (rows of ``u``), (5).

        ``t`` (default the phase's start) sets a ramp's ``W_j(t)``; ``stuck_values`` are
        the stuck slots' values (rows, as ``u``), needed if an actuator is stuck.
        """
        u = np.asarray(u, dtype=float)
        shape = (-1,) + (1,) * (u.ndim - 1)
        gain = self.gain.reshape(shape)
        if self.ramping:
            gain = self.gain_at(self.start if t is None else t)
            if u.ndim > 1 and np.ndim(t) == 0:
                gain = gain.reshape(shape)
        out = gain * u + self.offset.reshape(shape)
        slots = self.stuck
        if (slots >= 0).any():
            values = np.asarray(stuck_values, dtype=float)
            for j in np.flatnonzero(slots >= 0):
                out[j] = out[j] + values[slots[j]]
        return out

    def with_lock_error(self, error) -> PhaseInputs:
        """Return the phase as believed with lock values ``vbar_j + error_j`` (locked j only).

        The phase itself where that changes no bit of ``vbar`` (no error where locked).
        """
        error = np.asarray(error, dtype=float)
        if error.shape != self.vbar.shape:
            error = np.broadcast_to(error, self.vbar.shape)
        # np.where(locked, vbar + error, 0.0), in plain floats (a few actuators, thousands
        # of phases in a batch): the same additions
        zipped = zip(self.vbar.tolist(), error.tolist(), self.locked.tolist(), strict=True)
        vbar = [v + e if on else 0.0 for v, e, on in zipped]
        if struct.pack(f"{len(vbar)}d", *vbar) == self.vbar.tobytes():
            return self
        return replace(self, vbar=np.array(vbar, dtype=float))


_START_THEN_INDEX = operator.itemgetter(0, 2)  # of an occurrence (start, end, fault index)


class PhaseStack(NamedTuple):
    """Every fault phase's numbers, one row per phase (:meth:`ActuatorFaults.phase_stack`).

    The arrays the phases' fields are views of: not to be written to.
    """

    start: np.ndarray  # (phases,)
    gain: np.ndarray  # (phases, p): W_j after any ramp, 0 where locked
    offset: np.ndarray  # (phases, p): V_j
    stuck: np.ndarray  # (phases, p): slot per actuator, -1 where not stuck
    capture: np.ndarray  # (phases, p)
    has_ramp: bool  # whether some phase has a ramp (in force or ended)


def _stacked(starts: list, rows: list) -> tuple[tuple[PhaseInputs, ...], PhaseStack]:
    """Return the :class:`PhaseInputs` of these phases, their cached properties filled in.

    ``rows`` holds each phase's lists ``(w, locked, vbar, bias, ramp_start, ramp_end,
    stuck, capture)``. The phases' float fields are views of one array, their slots of
    another (a batch builds thousands of phases): ``gain``, ``offset`` and ``has_ramp``
    are what the properties compute, here from the lists.
    """
    p = len(rows[0][0])
    floats, slots, lockeds, ramps = [], [], [], []
    for w, locked, vbar, bias, ramp_start, ramp_end, stuck, capture in rows:
        gain = [0.0 if off else x for off, x in zip(locked, w, strict=True)]
        offset = [v if off else b for off, v, b in zip(locked, vbar, bias, strict=True)]
        floats.append(w + vbar + bias + ramp_start + ramp_end + gain + offset)
        slots.append(stuck + capture)
        lockeds.append(locked)
        ramps.append(any(map(math.isfinite, ramp_start)))
    count = len(rows)
    table = np.array(floats, dtype=float).reshape(count, 7, p)
    slot_table = np.array(slots).reshape(count, 2, p)
    locked_table = np.array(lockeds, dtype=bool)
    # every row's view at once (iterating an array makes them in C)
    float_rows, slot_rows = list(table.reshape(7 * count, p)), list(slot_table.reshape(-1, p))
    phases = []
    for q, (t, locked, ramp) in enumerate(zip(starts, locked_table, ramps, strict=True)):
        w, vbar, bias, ramp_start, ramp_end, gain, offset = float_rows[7 * q : 7 * q + 7]
        phase = object.__new__(PhaseInputs)  # every field given: nothing to fill in
        fields = {
            "start": t, "w": w, "locked": locked, "vbar": vbar, "bias": bias,
            "ramp_start": ramp_start, "ramp_end": ramp_end, "stuck": slot_rows[2 * q],
            "capture": slot_rows[2 * q + 1], "gain": gain, "offset": offset, "has_ramp": ramp,
        }  # fmt: skip
        if not ramp:
            fields["ramping"] = False
        object.__setattr__(phase, "__dict__", fields)
        phases.append(phase)
    stack = PhaseStack(
        np.array(starts, dtype=float),
        table[:, 5],
        table[:, 6],
        slot_table[:, 0],
        slot_table[:, 1],
        any(ramps),
    )
    return tuple(phases), stack


def _sum(values: np.ndarray):
    """Return ``np.sum(values)``: the same reduction, without np.sum's Python wrapper."""
    return np.add.reduce(values, axis=None)


def _sum_rows(values: np.ndarray) -> np.ndarray:
    """Return :func:`_sum` of each row (the last axis) of a C-contiguous array, in one call.

    NumPy sums along the fast axis row by row as it sums one row (tests/test_faults.py
    checks that every bit agrees).
    """
    return np.add.reduce(np.ascontiguousarray(values), axis=-1)


_KINDS = tuple(FAULT_KINDS.values())


@dataclass(frozen=True)
class ActuatorFaults:
    """The actuators: gains ``rho_j`` (6) and the faults that strike them.

    Parameters
    ----------
    rho
        The constant command gains ``rho_j > 0``, one per actuator.
    faults
        Any number of :class:`LossOfEffectiveness`, :class:`LockInPlace`,
        :class:`Stuck`, :class:`Floating` and :class:`Bias`.
    """

    rho: tuple
    faults: tuple = ()

    def __post_init__(self) -> None:
        rho = self.rho
        if type(rho) is not tuple or not all(
            type(x) is float and 0.0 < x <= v.HUGE for x in rho
        ):  # what v.vector returns as it is (a batch's copies keep a checked rho)
            rho = v.vector(rho, "rho", check=v.positive)
        if not rho:
            raise ScenarioError("needs at least one actuator", key="rho")
        object.__setattr__(self, "rho", rho)
        faults = tuple(self.faults)
        for i, fault in enumerate(faults):
            if not isinstance(fault, _KINDS):
                names = ", ".join(k.__name__ for k in _KINDS)
                raise ScenarioError(
                    f"expected one of {names}, got {type(fault).__name__}", key=f"faults[{i}]"
                )
            if fault.actuator > len(rho):
                raise ScenarioError(
                    f"actuator {fault.actuator} does not exist (there are {len(rho)})",
                    key=f"faults[{i}].actuator",
                )
        object.__setattr__(self, "faults", faults)
        onsets: dict[tuple[int, float], int] = {}
        stuck = any(isinstance(f, Stuck) for f in faults)
        for a, _, i in self._occurrences() if stuck else ():
            if isinstance(faults[i], Stuck):
                key = (faults[i].actuator, a)
                if key in onsets:
                    first, second = sorted((onsets[key], i))
                    raise ScenarioError(
                        f"faults[{first}] and this one are both stuck faults of actuator "
                        f"{key[0]} starting at t = {a:g}: one is enough",
                        key=f"faults[{second}].time",
                    )
                onsets[key] = i

    @property
    def stuck_faults(self) -> list[int]:
        """Return the indices of the stuck faults: slot ``k`` is ``faults[stuck_faults[k]]``."""
        return list(self._stuck)

    @cached_property
    def _stuck(self) -> tuple[int, ...]:
        return tuple(i for i, f in enumerate(self.faults) if isinstance(f, Stuck))

    def stuck_names(self) -> list[str]:
        """Return the stuck slots' state names: ``v<j>_stuck`` (``_2``, ... for a second)."""
        names, seen = [], {}
        for i in self.stuck_faults:
            j = self.faults[i].actuator
            seen[j] = seen.get(j, 0) + 1
            names.append(f"v{j}_stuck" + (f"_{seen[j]}" if seen[j] > 1 else ""))
        return names

    @property
    def p(self) -> int:
        """Number of actuators."""
        return len(self.rho)

    @property
    def times(self) -> list[float]:
        """The distinct fault onset times, sorted."""
        return sorted({f.time for f in self.faults})

    def _occurrences(self) -> list[tuple[float, float, int]]:
        """Return every ``(start, end, fault index)`` on which a fault is in force, by start."""
        return list(self._sorted_occurrences)

    @cached_property
    def _sorted_occurrences(self) -> tuple[tuple[float, float, int], ...]:
        out = [(a, b, i) for i, f in enumerate(self.faults) for a, b in _occurrences(f)]
        return tuple(sorted(out))

    @property
    def change_times(self) -> list[float]:
        """The distinct times at which the actuators change (onsets, ends, ramps' ends), sorted."""
        return list(self._change_times)

    @cached_property
    def _change_times(self) -> tuple[float, ...]:
        # Cached (the faults are frozen): the checks, breakpoints and segments all ask.
        bounds = {t for a, b, _ in self._sorted_occurrences for t in (a, b)}
        for a, b, i in self._sorted_occurrences:
            ramp = getattr(self.faults[i], "ramp", None)
            if ramp is not None and a + ramp < b:
                bounds.add(a + ramp)
        return tuple(sorted(t for t in bounds if t != math.inf))

    def phases(self) -> list[PhaseInputs]:
        """Return the fault phases in time order; phase 0 starts at 0.

        Computed once per instance (the phases are frozen); each call returns a new list.
        """
        return list(self._phases)

    @property
    def _phases(self) -> tuple[PhaseInputs, ...]:
        return self._phase_rows[0]

    def phase_stack(self) -> PhaseStack:
        """Return the numbers of every phase as arrays, one row per phase (not to be written)."""
        return self._phase_rows[1]

    @cached_property
    def _phase_rows(self) -> tuple[tuple[PhaseInputs, ...], PhaseStack]:
        """The fault phases (:meth:`phases`) and their :class:`PhaseStack`.

        A sweep over the change times: the occurrences begun and not yet ended are in
        force; on each actuator the one of the latest start (then list order) wins. A
        stuck fault's slot captures at each of its onsets, in force there or not.
        """
        p, occurrences = self.p, self._sorted_occurrences
        slot_of = {i: k for k, i in enumerate(self._stuck)}
        active: list[tuple[float, float, int]] = []
        rows, nxt = [], 0
        starts = [0.0, *(t for t in self._change_times if t > 0.0)]
        for t in starts:
            while nxt < len(occurrences) and occurrences[nxt][0] <= t:
                active.append(occurrences[nxt])
                nxt += 1
            active = [occ for occ in active if t < occ[1]]
            w, locked, vbar, bias = [1.0] * p, [False] * p, [0.0] * p, [0.0] * p
            ramp_start, ramp_end = [math.nan] * p, [math.nan] * p
            stuck, capture = [-1] * p, [-1] * p
            in_force = sorted(active, key=_START_THEN_INDEX) if len(active) > 1 else active
            for a, _, i in in_force:  # latest last
                fault = self.faults[i]
                j = fault.actuator - 1
                locked[j], vbar[j], w[j], bias[j] = fault.action()
                ramp = getattr(fault, "ramp", None)
                ramp_start[j], ramp_end[j] = (a, a + ramp) if ramp is not None else (math.nan,) * 2
                if slot_of:  # stuck faults
                    stuck[j] = slot_of.get(i, -1)
                    if i in slot_of and a == t:
                        capture[j] = slot_of[i]
            rows.append((w, locked, vbar, bias, ramp_start, ramp_end, stuck, capture))
        return _stacked(starts, rows)

    def phase_terms(self, hbars) -> tuple[list, list]:
        """Return ``h'_{n,k}`` and the locked sum (8) of every phase ``q`` and mode ``k``.

        Two nested lists ``[q][k - 1]``; ``hbars`` holds each mode's ``hbar_{n_j,k}``.
        ``h'`` is at each phase's start. The values of :meth:`PhaseInputs.h_prime` and
        :meth:`PhaseInputs.locked_sum`: the same products, summed along the actuators
        in one call. Kept per ``hbars``: a scenario's checks and its segments both ask.
        """
        hbar = np.asarray(hbars, dtype=float)  # (modes, p)
        key = hbar.tobytes()
        memo = self._terms_memo
        if key not in memo:
            stack = self.phase_stack()
            gains = (  # W_j at each phase's start
                np.array([ph.gain_at(ph.start) for ph in self._phases])
                if stack.has_ramp
                else stack.gain
            )[:, None, :]
            offsets = stack.offset[:, None, :]
            # the products in the order of PhaseInputs.h_prime and locked_sum
            h_prime = _sum_rows(gains * hbar[None] * np.asarray(self.rho))
            locked = _sum_rows(hbar[None] * offsets)
            memo[key] = h_prime.tolist(), locked.tolist()
        return memo[key]

    @cached_property
    def _terms_memo(self) -> dict:
        return {}

    def phase_index(self, t: float) -> int:
        """Return the index of the phase in force on the open interval right after ``t``."""
        return sum(1 for time in self._change_times if 0.0 < time <= t)
