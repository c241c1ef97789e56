"""A scenario: everything needed to simulate one closed loop.

A :class:`Scenario` is built from its parts (in code) or loaded from a TOML file
(:func:`mtnftc.load_scenario`). Building one checks every part and every
cross-reference between the parts, so an invalid scenario cannot exist.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field, fields, replace

import numpy as np

from mtnftc._base import checks as v
from mtnftc.control.base import ControllerKind
from mtnftc.control.kinds import KINDS
from mtnftc.errors import ScenarioError
from mtnftc.system.faults import ActuatorFaults
from mtnftc.system.funnel import Funnel
from mtnftc.system.implementation import Implementation
from mtnftc.system.plant import Plant, value_at
from mtnftc.system.reference_signal import Reference
from mtnftc.system.switching import AbstractSwitching, RandomSwitching, StateSwitching

__all__ = ["METHODS", "Scenario", "SimulationOptions"]

# SciPy's methods (the reference engine) and the compiled engine's (RK45, DOP853, RK4).
METHODS = ("RK45", "DOP853", "RK23", "Radau", "BDF", "LSODA", "RK4")
MAX_OUTPUT_POINTS = 1_000_000
"""Most output-grid points a run may ask for (``t_final / output_dt``): a run keeps some
30 series of this length, plus its integrator steps, and writes them as CSV."""
MAX_STEPS = 10**12
"""Largest ``simulation.max_steps``: a run of that many step attempts would take days
(some 100 ns per right-hand side); the engines count attempts in 64-bit integers, and a
budget at or past 2^63 would wrap."""


@dataclass(frozen=True)
class SimulationOptions:
    """How to integrate.

    Parameters
    ----------
    t_final
        Horizon in seconds (``> 0``).
    rtol, atol
        Integrator tolerances.
    method
        The integration method: ``RK45`` and ``DOP853`` (both engines, step for step
        as SciPy's), ``RK4`` (compiled engine, fixed step), ``RK23``, ``Radau``, ``BDF``,
        ``LSODA`` (reference engine).
    output_dt
        Spacing of the output grid (integrator steps are kept too); ``t_final /
        output_dt`` may not exceed :data:`MAX_OUTPUT_POINTS`.
    max_step
        Largest step the integrator may take (``inf``: no limit).
    max_steps
        Step attempts (accepted and rejected) after which the run stops as
        ``solver_failed``; at most :data:`MAX_STEPS`.
    divergence_bound
        ``|state|`` beyond which the run stops as ``diverged``.
    settle_time
        Time after which the steady-state metrics are taken (default ``5 / a``, when
        the funnel has shrunk to within 1 % of ``xi_inf``).
    dt
        A fixed step (compiled engine): each segment is cut into equal steps of at
        most ``dt``. ``None`` (default): adaptive steps. ``RK4`` needs one.
    """

    t_final: float = 50.0
    rtol: float = 1e-6
    atol: float = 1e-9
    method: str = "RK45"
    output_dt: float = 0.01
    max_step: float = float("inf")
    max_steps: int = 500_000
    divergence_bound: float = 1e8
    settle_time: float | None = None
    dt: float | None = None

    def __post_init__(self) -> None:
        set_ = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731
        set_("t_final", v.positive(self.t_final, "t_final"))
        for name in ("rtol", "atol"):
            value = v.positive(getattr(self, name), name)
            if value >= 1:
                raise ScenarioError(f"must be < 1, got {value:g}", key=name)
            set_(name, value)
        if self.rtol < 1e-13:
            raise ScenarioError(f"must be >= 1e-13, got {self.rtol:g}", key="rtol")
        if self.method not in METHODS:
            raise ScenarioError(
                f"must be one of {', '.join(METHODS)}, got {self.method!r}", key="method"
            )
        set_("output_dt", v.positive(self.output_dt, "output_dt"))
        points = self.t_final / self.output_dt
        if points > MAX_OUTPUT_POINTS:
            raise ScenarioError(
                f"t_final / output_dt = {points:.3g} output points, more than "
                f"{MAX_OUTPUT_POINTS:.0e} (the series would need gigabytes): raise "
                "simulation.output_dt or lower simulation.t_final",
                key="output_dt",
            )
        if self.max_step != float("inf"):
            set_("max_step", v.positive(self.max_step, "max_step"))
        set_("max_steps", v.integer(self.max_steps, "max_steps", low=1, high=MAX_STEPS))
        set_("divergence_bound", v.positive(self.divergence_bound, "divergence_bound"))
        if self.settle_time is not None:
            set_("settle_time", v.nonnegative(self.settle_time, "settle_time"))
        if self.dt is not None:
            set_("dt", v.positive(self.dt, "dt"))
        elif self.method == "RK4":
            raise ScenarioError("RK4 takes fixed steps: give simulation.dt too", key="method")


@dataclass(frozen=True)
class Scenario:
    """One closed loop: plant, actuators and faults, reference, funnel, controller, switching.

    Parameters
    ----------
    name
        A short name.
    plant, actuators, reference, funnel, controller, switching
        The parts.
    simulation
        Integration settings.
    description
        Free text.
    implementation
        The effects of a real implementation (all off by default).
    """

    name: str
    plant: Plant
    actuators: ActuatorFaults
    reference: Reference
    funnel: Funnel
    controller: ControllerKind
    switching: AbstractSwitching
    simulation: SimulationOptions = field(default_factory=SimulationOptions)
    description: str = ""
    implementation: Implementation = field(default_factory=Implementation)

    def __post_init__(self) -> None:
        self._check(_KINDS.keys())

    def _check(self, parts) -> None:
        """Check the kind of each part in ``parts``, then the cross-checks that read one.

        All parts when built; :func:`replace_parts` names the replaced ones (the other
        checks passed on the scenario it copies).
        """
        for key, kind in _KINDS.items():
            if key in parts and not isinstance(getattr(self, key), kind):
                got = type(getattr(self, key)).__name__
                names = " or ".join(
                    k.__name__ for k in (kind if isinstance(kind, tuple) else (kind,))
                )
                raise ScenarioError(f"expected a {names}, got {got}", key=key)
        for check, reads in _CROSS_CHECKS:
            if not reads.isdisjoint(parts):
                getattr(self, check)()

    def _check_dimensions(self) -> None:
        n, p, s = self.plant.n, self.plant.p, self.plant.s
        if self.actuators.p != p:
            raise ScenarioError(
                f"has {self.actuators.p} actuators, the plant's modes have {p} gains",
                key="actuators.rho",
            )
        self.controller.check(self)  # its gains' number (and the MTN's size)
        for mode in sorted(self.switching.modes_used()):
            if mode > s:
                raise ScenarioError(f"names mode {mode}, the plant has {s}", key="switching")
        if isinstance(self.switching, RandomSwitching) and self.switching.s != s:
            raise ScenarioError(
                f"s = {self.switching.s}, the plant has {s} modes", key="switching"
            )
        if isinstance(self.switching, StateSwitching):
            for i, g in enumerate(self.switching.conditions):
                bad = sorted(x.name for x in g.free_symbols if int(x.name[1:]) > n)
                if bad:
                    raise ScenarioError(
                        f"names the state {bad[0]}; the plant has x1..x{n}",
                        key=f"switching.regions[{i}].when",
                    )
        try:  # too many switches up to t_final
            self.switching.segments(self.simulation.t_final)
        except ScenarioError as exc:
            raise exc.at("switching") from None

    def _check_faults(self) -> None:
        try:  # one lock error per actuator, if a list
            errors = self.implementation.lock_errors(self.p)
        except ScenarioError as exc:
            raise exc.at("implementation") from None
        self._check_offsets(errors)
        with np.errstate(over="ignore"):  # an overflowing h' is refused below
            at_start, _ = self.actuators.phase_terms(tuple(m.hbar for m in self.plant.modes))
        # Without a ramp h' is constant on each phase; if every one is a positive finite
        # number (so some W_j is not 0), the loop below finds nothing: it names the
        # first failure.
        ramps = self.actuators.phase_stack().has_ramp
        if not ramps and all(0.0 < hp <= v.HUGE for row in at_start for hp in row):
            return
        phases = self.actuators.phases()
        for q, phase in enumerate(phases):
            if not np.count_nonzero(phase.gain):  # every W_j is 0
                raise ScenarioError(
                    f"every actuator is locked or floating from t = {phase.start:g}: the plant "
                    "is not controllable",
                    key="actuators.faults",
                )
            # h' is affine in t on a phase (a ramp): its ends bound it
            ends = [phase.start] + ([phases[q + 1].start] if phase.ramping else [])
            for k, mode in enumerate(self.plant.modes, start=1):
                for t in ends:
                    hp = (
                        at_start[q][k - 1]
                        if t == phase.start
                        else _h_prime_at(phase, mode.hbar, self.actuators.rho, t)
                    )
                    if not np.isfinite(hp):
                        raise ScenarioError(
                            f"h'_(n,{k}) = sum_j w_j hbar_(n_j,{k}) rho_j (8) overflows in fault "
                            f"phase {q}: hbar and rho must keep it below the largest double "
                            f"({v.HUGE:.4g})",
                            key=f"plant.modes[{k - 1}].hbar",
                        )
                    if hp <= 0:
                        raise ScenarioError(
                            f"h'_(n,{k}) = {hp:g} <= 0 in fault phase {q} (from t = "
                            f"{phase.start:g}, at t = {t:g}): the input cannot act on the plant",
                            key="actuators.faults" if q else f"plant.modes[{k - 1}].hbar",
                        )

    def _check_offsets(self, errors: np.ndarray) -> None:
        """Check that the locked sum (8) of every phase and mode is a finite number.

        It sums ``hbar_(n_j,k) V_j`` over the p actuators (``V_j`` a lock value or a
        bias, and the controller's ``vbar_j + e_j`` with a lock estimate error): each
        term below the largest double over p keeps every sum finite.
        """
        p = self.p
        faults = self.actuators.faults
        if not faults:
            return
        hbars = (m.hbar for m in self.plant.modes)  # each actuator's largest |hbar_(n_j,k)|
        largests = [max(map(abs, column)) for column in zip(*hbars, strict=True)]
        for i, fault in enumerate(faults):
            locked, vbar, _, bias = fault.action()
            j = fault.actuator - 1
            largest = largests[j]
            if largest == 0.0:
                continue
            limit = v.HUGE / (p * largest)
            if abs(vbar if locked else bias) <= limit and not (locked and errors[j] != 0.0):
                continue  # the one check below, passed
            where = f"hbar_(n_{j + 1},k) up to {largest:g}, p = {p}"
            checks = [(vbar if locked else bias, "", f"actuators.faults[{i}].value")]
            if locked and errors[j] != 0.0:
                what = f"the controller's lock value vbar_{j + 1} + e_{j + 1} = "
                checks.append((vbar + errors[j], what, "implementation.lock_estimate_error"))
            for value, what, key in checks:
                if not abs(value) <= limit:
                    raise ScenarioError(
                        f"{what}{value:g} times hbar, summed over the actuators in the locked "
                        f"sum (8), would overflow ({where}): |value| must stay below the "
                        f"largest double / (p max_k hbar) = {limit:.4g}",
                        key=key,
                    )

    def _check_implementation(self) -> None:
        try:  # sampling and actuator limits against the actuators, locks and horizon
            self.implementation.check(self)
        except ScenarioError as exc:
            raise exc.at("implementation") from None

    def _check_reference(self) -> None:
        try:  # the derivatives of y_d the controller needs, bounded in size (reference.py)
            self.reference.derivatives(self.n)
        except ScenarioError as exc:
            raise exc.at("reference") from None

    def _check_assumption_1(self) -> None:
        """Check the assumptions the controller needs (the paper's: Assumption 1)."""
        self.controller.warn_assumptions(self)  # the baselines have no q_m

    def _check_initial_error(self) -> None:
        # The safe evaluator, not the generated NumPy code: lambdify's first call imports
        # NumPy's whole namespace (about 0.17 s of every `mtnftc validate`).
        y_d0 = value_at(self.reference.y_d, (0.0,), ("t",))
        gamma0 = self.plant.x0[0] - (y_d0.real if y_d0.imag == 0 else float("nan"))
        if not np.isfinite(gamma0):
            raise ScenarioError("y_d(0) is not finite", key="reference.y_d")
        lo, hi = float(self.funnel.lower(0.0)), float(self.funnel.upper(0.0))
        if not lo < gamma0 < hi:
            raise ScenarioError(
                f"initial tracking error x1(0) - y_d(0) = {gamma0:g} is outside the funnel "
                f"({lo:g}, {hi:g})",
                key="plant.x0[0]",
            )
        self.controller.check_initial(self, y_d0.real)

    @property
    def n(self) -> int:
        """Number of states."""
        return self.plant.n

    @property
    def p(self) -> int:
        """Number of actuators."""
        return self.plant.p

    @property
    def s(self) -> int:
        """Number of modes."""
        return self.plant.s

    def breakpoints(self) -> list[float]:
        """Return the instants at which the right-hand side jumps, inside ``(0, t_final)``.

        Those of the switching signal, the actuators' changes (fault onsets and ends),
        the external fault, and the controller's learning of each actuator change
        (:meth:`detection_times`).
        """
        t_final = self.simulation.t_final
        times = {t for t, _ in self.switching.segments(t_final)}
        times.update(self.actuators.change_times)
        times.update(self.detection_times())
        if self.plant.external_fault is not None:
            times.add(self.plant.external_fault.time)
        return sorted(t for t in times if 0.0 < t < t_final)

    def detection_times(self) -> list[float]:
        """Return when the controller learns of each actuator change after t = 0, sorted.

        Change ``t_q`` is known from ``t_q + implementation.detection_delay`` on (the same
        float the segments are cut at); one list index per phase after phase 0.
        """
        delay = self.implementation.detection_delay
        return [t + delay for t in self.actuators.change_times if t > 0.0]

    def derived(self) -> list[dict]:
        """Return h'_{n,k} and the locked sum for every mode and fault phase (8).

        Each row: ``phase``, ``start``, ``mode``, ``h_prime``, ``locked_sum``.
        """
        rows = []
        for q, phase in enumerate(self.actuators.phases()):
            for k, mode in enumerate(self.plant.modes, start=1):
                rows.append(
                    {
                        "phase": q,
                        "start": phase.start,
                        "mode": k,
                        "h_prime": phase.h_prime(mode.hbar, self.actuators.rho),
                        "locked_sum": phase.locked_sum(mode.hbar),
                    }
                )
        return rows

    def __repr__(self) -> str:
        from mtnftc.scenario.text import scenario_repr

        return scenario_repr(self)

    def _repr_html_(self) -> str:
        from mtnftc.scenario.text import scenario_html

        return scenario_html(self)

    def with_options(self, **changes) -> Scenario:
        """Return a copy with some :class:`SimulationOptions` changed."""
        return replace_parts(self, simulation=replace(self.simulation, **changes))


_KINDS = {
    "plant": Plant,
    "actuators": ActuatorFaults,
    "reference": Reference,
    "funnel": Funnel,
    "controller": tuple(KINDS.values()),
    "switching": AbstractSwitching,
    "simulation": SimulationOptions,
    "implementation": Implementation,
}
"""The kind of each part of a :class:`Scenario`."""

_CROSS_CHECKS = (
    (
        "_check_dimensions",
        frozenset({"plant", "actuators", "controller", "switching", "simulation"}),
    ),
    ("_check_faults", frozenset({"plant", "actuators", "implementation"})),
    ("_check_initial_error", frozenset({"plant", "reference", "funnel", "controller"})),
    ("_check_assumption_1", frozenset({"plant", "controller"})),
    ("_check_implementation", frozenset({"plant", "actuators", "simulation", "implementation"})),
    ("_check_reference", frozenset({"plant", "reference"})),
)
"""The checks across parts that building a :class:`Scenario` runs, in order, and the parts
each reads (tests/test_scenario_checks.py traces them)."""


def _h_prime_at(phase, hbar, rho, t: float) -> float:
    """Return ``phase.h_prime(hbar, rho, t)``, inf or nan if it overflows (no warning)."""
    with np.errstate(over="ignore"):
        return phase.h_prime(hbar, rho, t)


def replace_parts(sc: Scenario, **parts) -> Scenario:
    """Return ``sc`` with some parts replaced, as :func:`dataclasses.replace` does.

    Only the checks that read a replaced part run: the others passed on ``sc``, whose
    other parts the copy shares, and would again, so the copy is valid exactly when
    ``replace`` would build it, and fails with the same first message. A batch builds
    thousands of variants that change a fault or a seed; re-checking the reference,
    the funnel and Assumption 1 for each would be most of their cost.

    Raises
    ------
    ScenarioError
        As building the copy would.
    """
    names = _field_names(type(sc))
    if not parts.keys() <= _field_set(type(sc)):
        unknown = sorted(set(parts) - set(names))
        raise TypeError(f"{type(sc).__name__} has no field {unknown[0]!r}")
    out = object.__new__(type(sc))
    fields = {name: getattr(sc, name) for name in names}
    fields.update(parts)
    object.__setattr__(out, "__dict__", fields)  # a frozen dataclass's fields, set at once
    out._check(parts.keys())
    return out


@functools.cache
def _field_names(cls: type) -> tuple[str, ...]:
    return tuple(f.name for f in fields(cls))


@functools.cache
def _field_set(cls: type) -> frozenset:
    return frozenset(_field_names(cls))
