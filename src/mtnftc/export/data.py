"""What the exported code is made of: a scenario's controller as numbers and formulas.

:func:`controller_data` reads the validated scenario into :class:`ControllerData` (the
funnel, gains, basis, ``y_d``, ``h'`` and locked sums per mode and fault phase, ``rho``,
:class:`Ramps`); the C and Python emitters (:mod:`.c`, :mod:`.python`) print it.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import sympy as sp

from mtnftc._base import checks as v
from mtnftc.errors import ScenarioError
from mtnftc.scenario.core import Scenario
from mtnftc.simulation.engines.closed_loop import controller_slots, controller_terms, known_phase
from mtnftc.system.implementation import estimate_updates

__all__ = ["ControllerData", "Ramps", "controller_data"]


@dataclass(frozen=True)
class Ramps:
    """The effectiveness the controller uses, per fault phase and actuator (``[phase][j]``).

    As :meth:`mtnftc.system.faults.PhaseInputs.gain_at` of the phase the controller knows of:
    ``w_j(t) = w[q][j]``, but where ``end[q][j] > start[q][j]`` (a ramp in force in
    phase q) ``w_j(t) = 1 + (w[q][j] - 1) clip((t - start) / (end - start), 0, 1)``;
    ``start = end = 0`` where there is none. ``w`` is 0 where the actuator is locked.
    Then ``h'_{n,k}(t) = sum_j w_j(t) hbar_{n_j,k} rho_j`` (8).
    """

    w: tuple[tuple[float, ...], ...]
    start: tuple[tuple[float, ...], ...]
    end: tuple[tuple[float, ...], ...]


@dataclass(frozen=True)
class ControllerData:
    """Everything the exported controller holds, read from a scenario.

    Attributes
    ----------
    name
        The scenario's name, made safe to print in a comment (letters, digits and
        ``._+-`` kept, anything else ``_``): no user text reaches the code as it is.
    n, p, s, phases
        States, actuators, modes, fault phases (phase 0 is the healthy one).
    funnel
        ``xi_0, xi_inf, a, s_min, s_max`` of (9)-(11).
    z_offset
        ``1/2 ln(s_min / s_max)`` (14).
    q_m, mu, c, Lambda, c_F, Lambda_F, betahat0, betahat_F0
        The controller's gains and initial estimates (``Lambda_F`` 0 without the
        external-fault term).
    external_fault_term
        Whether ``v_F`` (46) and the estimate's law (48) are in the law (the ablation
        ``controller.external_fault_term = false``: ``v_F = 0``, ``betahat`` constant).
    basis, order, inputs
        The approximator (the MTN's basis and order (13), or ``"rbf"``/``"fuzzy"`` and
        its number of centres) and what feeds it.
    network
        A grid network's centres and width (``None`` for the MTN).
    reference
        ``y_d, y_d', ...``: as many derivatives as the MTN inputs need (SymPy).
    h_prime, locked_sum
        The controller's ``h'`` (at each phase's start) and locked sum (8) without the
        stuck values, ``[mode - 1][phase]``.
    phase_starts, phase_notes
        When each fault phase begins, and what the actuators do in it.
    rho
        The command gains (6).
    x0
        The scenario's initial state (the C example program's fixed state).
    fault_aware, locked_compensation
        Whether the tables hold each phase's values (``True``) or the healthy ones, and
        whether the locked sums are in them.
    sample_time
        ``T`` of the zero-order-hold update.
    decay, gain
        ``e^{-Lambda T}`` and ``(1 - e^{-Lambda T}) / Lambda`` for ``betahat_1..n`` and,
        last, ``betahat_F``.
    hbar
        ``hbar_{n_j,k}``, ``[mode - 1][j]`` (the export holds it with a ramp or a stuck slot).
    ramps
        The controller's ``w_j(t)`` per phase, if it uses a ramp in some phase (else
        ``None``, and ``h_prime`` is exact).
    stuck_slot
        ``[phase][j]``: the stuck slot whose value adds ``hbar_{n_j,k} value`` to the
        controller's locked sum in that phase, ``-1`` for none (``None`` without stuck
        faults).
    stuck_notes
        Each stuck slot's actuator and onsets, in the order of
        :attr:`~mtnftc.system.faults.ActuatorFaults.stuck_faults`.
    """

    name: str
    n: int
    p: int
    s: int
    phases: int
    funnel: tuple[float, float, float, float, float]
    z_offset: float
    q_m: float
    mu: tuple[float, ...]
    c: tuple[float, ...]
    Lambda: tuple[float, ...]
    c_F: float
    Lambda_F: float
    external_fault_term: bool
    betahat0: tuple[float, ...]
    betahat_F0: float
    basis: str
    order: int
    network: tuple[tuple[float, ...], float] | None
    inputs: str
    reference: tuple[sp.Expr, ...]
    h_prime: tuple[tuple[float, ...], ...]
    locked_sum: tuple[tuple[float, ...], ...]
    phase_starts: tuple[float, ...]
    phase_notes: tuple[str, ...]
    rho: tuple[float, ...]
    x0: tuple[float, ...]
    fault_aware: bool
    locked_compensation: bool
    sample_time: float
    decay: tuple[float, ...]
    gain: tuple[float, ...]
    hbar: tuple[tuple[float, ...], ...] = ()
    ramps: Ramps | None = None
    stuck_slot: tuple[tuple[int, ...], ...] | None = None
    stuck_notes: tuple[str, ...] = ()

    @property
    def stuck(self) -> int:
        """Number of stuck slots (the host sets their values: ``set_stuck``)."""
        return len(self.stuck_notes)

    @property
    def knowledge(self) -> str:
        """Say in words what the tables hold (the controller's knowledge of the faults)."""
        if not self.fault_aware:
            return "the healthy h' and no locked actuator in every phase (fault_aware = false)"
        if not self.locked_compensation:
            return "each phase's h' and no locked sum (locked_compensation = false)"
        return "each phase's h' and locked sum (fault_aware = true)"

    @property
    def max_inputs(self) -> int:
        """Inputs of the last step's MTN (the most of any step)."""
        return self.n + (self.n + 1 if self.inputs.endswith("+reference") else 0)


def _phase_note(phase) -> str:
    """Return what the actuators do in a fault phase, e.g. ``actuator 2 locked at 10``."""
    notes = []
    for j, (w, locked, vbar) in enumerate(zip(phase.w, phase.locked, phase.vbar, strict=True)):
        a, b = phase.ramp_start[j], phase.ramp_end[j]
        if phase.stuck[j] >= 0:
            notes.append(f"actuator {j + 1} stuck (slot {phase.stuck[j]})")
        elif locked:
            notes.append(f"actuator {j + 1} locked at {vbar:g}")
        elif a <= phase.start < b:
            notes.append(f"actuator {j + 1} ramping to w = {w:g} ({a:g} to {b:g} s)")
        elif w != 1.0:
            notes.append(f"actuator {j + 1} at w = {w:g}")
    return ", ".join(notes) or "healthy"


def _stuck_note(fault, name: str) -> str:
    """Return a stuck slot's actuator and onsets, e.g. ``actuator 2 (v2_stuck), from t = 15 s``."""
    text = f"actuator {fault.actuator} ({name}), from t = {fault.time:g} s"
    if fault.until is not None:
        text += f" until {fault.until:g} s"
    if fault.period is not None:
        text += f", every {fault.period:g} s, {fault.repeat} times"
    return text


def _ramps(knowns: list) -> Ramps | None:
    """Return the controller's ramps per phase (``knowns``: the phase it uses in each).

    Where a phase's ramp is not in force at its start, ``gain_at`` is constant: no ramp.
    """
    if not any(k.ramping for k in knowns):
        return None
    w, start, end = [], [], []
    for k in knowns:
        on = [
            k.ramping and not locked and not math.isnan(a)
            for a, locked in zip(k.ramp_start, k.locked, strict=True)
        ]
        w.append(tuple(float(x) for x in k.gain))
        start.append(tuple(float(a) if r else 0.0 for a, r in zip(k.ramp_start, on, strict=True)))
        end.append(tuple(float(b) if r else 0.0 for b, r in zip(k.ramp_end, on, strict=True)))
    return Ramps(tuple(w), tuple(start), tuple(end))


def _check_sample_time(sample_time: object, t_final: float) -> float:
    T = v.positive(sample_time, "sample_time")
    if T > t_final:
        raise ScenarioError(
            f"{T:g} s is longer than the scenario's horizon t_final = {t_final:g} s",
            key="sample_time",
        )
    return T


def controller_data(sc: Scenario, sample_time: float | None = None) -> ControllerData:
    """Return what the exported controller of ``sc`` holds.

    Parameters
    ----------
    sc
        The scenario.
    sample_time
        ``T`` of the estimates' update; default the scenario's
        ``implementation.sample_time``, or without one its ``simulation.output_dt``.

    Raises
    ------
    ScenarioError
        With key ``sample_time`` if it is not a finite number in ``(0, t_final]``; with
        key ``controller.kind`` for a baseline controller (not exported).
    """
    if not isinstance(sc, Scenario):
        raise TypeError(f"scenario must be a Scenario, got {type(sc).__name__}")
    ctrl, f = sc.controller, sc.funnel
    if ctrl.kind != "mtn-ftc":
        raise ScenarioError(
            f"export writes the paper's controller (mtn-ftc); this scenario's is the "
            f"{ctrl.kind} baseline",
            key="controller.kind",
        )
    if sample_time is None:
        sample_time = sc.implementation.sample_time or sc.simulation.output_dt
    T = sample_time
    T = _check_sample_time(T, sc.simulation.t_final)
    phases = sc.actuators.phases()
    rho = sc.actuators.rho
    healthy = phases[0]
    h_prime, locked = [], []
    for mode in sc.plant.modes:  # as ClosedLoop.segments: ctrl_h_prime, ctrl_locked_sum
        known = [controller_terms(ctrl, ph, healthy, mode.hbar, rho) for ph in phases]
        h_prime.append(tuple(h for h, _ in known))
        locked.append(tuple(ls for _, ls in known))
    external = ctrl.external_fault_term
    zoh = estimate_updates(ctrl, T)  # the simulator's sampled mode uses the same
    grid = ctrl.basis.kind in ("rbf", "fuzzy")
    return ControllerData(
        name=re.sub(r"[^A-Za-z0-9._+-]", "_", sc.name)[:80],
        n=sc.n,
        p=sc.p,
        s=sc.s,
        phases=len(phases),
        funnel=(f.xi_0, f.xi_inf, f.a, f.s_min, f.s_max),
        z_offset=f.z_offset,
        q_m=ctrl.q_m,
        mu=tuple(ctrl.mu),
        c=tuple(ctrl.c),
        Lambda=tuple(ctrl.Lambda),
        c_F=ctrl.c_F,
        Lambda_F=ctrl.Lambda_F if external else 0.0,
        external_fault_term=external,
        betahat0=tuple(ctrl.betahat0),
        betahat_F0=ctrl.betahat_F0,
        basis=ctrl.basis.kind,
        order=ctrl.basis.order,
        network=(tuple(ctrl.basis.centres), ctrl.basis.width) if grid else None,
        inputs=ctrl.inputs,
        reference=sc.reference.derivatives(ctrl.reference_orders()),
        h_prime=tuple(h_prime),
        locked_sum=tuple(locked),
        phase_starts=tuple(ph.start for ph in phases),
        phase_notes=tuple(_phase_note(ph) for ph in phases),
        rho=tuple(rho),
        x0=tuple(sc.plant.x0),
        fault_aware=ctrl.fault_aware,
        locked_compensation=ctrl.locked_compensation,
        sample_time=T,
        decay=tuple(d for d, _ in zoh),
        gain=tuple(g for _, g in zoh),
        **_time_varying_terms(sc, phases),
    )


def _time_varying_terms(sc: Scenario, phases: list) -> dict:
    """Return ``hbar``, ``ramps``, ``stuck_slot`` and ``stuck_notes`` of :class:`ControllerData`.

    As :meth:`mtnftc.simulation.engines.closed_loop.ClosedLoop.control` adds them: the ramps of the
    phase the controller uses (:func:`~mtnftc.simulation.engines.closed_loop.known_phase`) and,
    where it compensates, the stuck slots of that phase.
    """
    ctrl, act = sc.controller, sc.actuators
    uses = [known_phase(ctrl, ph, phases[0]) for ph in phases]
    slots = None
    if act.stuck_faults:
        slots = tuple(controller_slots(known, compensates) for known, compensates in uses)
    names = act.stuck_names()
    return {
        "hbar": tuple(tuple(float(h) for h in mode.hbar) for mode in sc.plant.modes),
        "ramps": _ramps([known for known, _ in uses]),
        "stuck_slot": slots,
        "stuck_notes": tuple(
            _stuck_note(act.faults[i], name)
            for i, name in zip(act.stuck_faults, names, strict=True)
        ),
    }
