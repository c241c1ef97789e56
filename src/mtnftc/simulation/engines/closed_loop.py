"""The closed loop as numbers: plant + faults + controller, segment by segment.

The state of the closed loop is ``y = [x_1..x_n, controller states]``: for the paper's
controller its n + 1 estimates ``betahat_1..betahat_n, betahat``; for the PPC baseline
none; for the PID its integral and derivative filter (:mod:`mtnftc.control.baselines`).
Between two breakpoints (switching instants, actuator-fault times, the external-fault
time) the right-hand side is smooth; a :class:`Segment` holds what is constant on one
such open interval.

With a sample time (``implementation.sample_time``) the controller runs in discrete
time and the state ends with what the zero-order hold keeps, ``[v0_held, u1_held ..
up_held]``: the command of the last sample and each actuator's held (rate-limited)
command. Between samples those and the controller's states have zero derivative.

With stuck faults (:class:`~mtnftc.system.faults.Stuck`) the state ends with one entry per
stuck fault, ``v<j>_stuck``: the value the actuator delivered just before the fault's
onset, set at that instant (:meth:`ClosedLoop.capture`) and constant otherwise. A
loss of effectiveness with a ramp makes ``h'`` affine in ``t`` on a segment: a
:class:`Segment` holds its value at the start and its slope.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from mtnftc._base.codegen import broadcast_rows, numpy_function
from mtnftc.control.backstepping import ControlSignals
from mtnftc.scenario.core import Scenario
from mtnftc.system.faults import PhaseInputs
from mtnftc.system.implementation import estimate_updates
from mtnftc.system.plant import state_names
from mtnftc.system.switching import StateSwitching

__all__ = ["ClosedLoop", "Segment", "initial_state"]


def initial_state(sc: Scenario) -> np.ndarray:
    """Return the closed loop's ``y(0) = [x(0), the controller's states at 0]``.

    The paper's: ``betahat_1..n(0), betahat(0)``; the PID: ``I(0) = 0, f(0) = gamma(0)``.
    Sampled, followed by the held command and actuator commands, 0 before the first
    sample (the actuators start at rest); then the stuck faults' values (0 until each
    is captured).
    """
    c, x0 = sc.controller, sc.plant.x0
    held = [0.0] * (1 + sc.p) if sc.implementation.sampled else []
    held += [0.0] * len(sc.actuators.stuck_faults)
    return np.array([*x0, *c.initial_state(sc), *held], dtype=float)


@dataclass(frozen=True)
class Segment:
    """One open interval ``(start, end)`` on which the closed loop is smooth."""

    start: float
    end: float
    mode: int  # 1-based
    phase: int  # actuator-fault phase index
    external: bool  # external fault switched on
    h_prime: float  # the plant's h'_{n,k} (8)
    locked_sum: float  # the plant's locked sum (8)
    ctrl_h_prime: float  # what the controller uses
    ctrl_locked_sum: float
    known: int = 0  # the fault phase the controller knows of (detection delay)
    # A ramp: h'(t) = h_prime + h_prime_rate (t - start), and the controller's alike.
    h_prime_rate: float = 0.0
    ctrl_h_prime_rate: float = 0.0
    # Stuck actuators: the slot per actuator whose value (a state) adds hbar_j v_j to the
    # controller's locked sum where it compensates (-1: none; the plant's come from
    # its phase, PhaseInputs.stuck).
    ctrl_stuck: tuple = ()


def known_phase(ctrl, phase: PhaseInputs, healthy: PhaseInputs) -> tuple[PhaseInputs, bool]:
    """Return the phase the controller uses in fault ``phase``, and if it uses its locked sum.

    Fault aware (the paper's): the phase itself; unaware: the healthy one;
    ``locked_compensation = false``: the phase without its locked sum. The baselines
    use neither: they get the phase's own (unused).
    """
    return ctrl.known_phase(phase, healthy)


def controller_slots(known: PhaseInputs, compensates: bool) -> tuple[int, ...]:
    """Return the stuck slot per actuator the controller adds to its locked sum (-1: none)."""
    return tuple(known.stuck.tolist()) if compensates else (-1,) * len(known.stuck)


def controller_terms(ctrl, phase, healthy, hbar, rho, t=None) -> tuple[float, float]:
    """Return the ``h'`` (at ``t``; default the phase's start) and locked sum (8) it uses."""
    known, compensates = known_phase(ctrl, phase, healthy)
    return known.h_prime(hbar, rho, t), (known.locked_sum(hbar) if compensates else 0.0)


class ClosedLoop:
    """Numerical closed loop of a :class:`~mtnftc.scenario.core.Scenario`."""

    def __init__(self, scenario: Scenario):
        self.scenario = scenario
        sc = scenario
        self.n, self.p = sc.n, sc.p
        self.phases: list[PhaseInputs] = sc.actuators.phases()
        self._term_cache: dict[tuple, dict] = {}
        self._known_cache: dict[int, tuple] = {}
        self.stuck_count = len(sc.actuators.stuck_faults)
        # -- sampling and actuator limits --
        self._saturated = sc.implementation.saturation is not None
        self._on_command = sc.implementation.saturation_on == "command"
        self.sampled = sc.implementation.sampled

    # Made on first use: a batch packs thousands of loops that never ask for them.
    @cached_property
    def _hbar(self) -> list[np.ndarray]:
        return [np.asarray(m.hbar) for m in self.scenario.plant.modes]

    @cached_property
    def _lock_errors(self) -> np.ndarray:
        """The lock estimate errors (one per actuator), asked once per loop."""
        return self.scenario.implementation.lock_errors(self.p)

    @cached_property
    def _rho(self) -> np.ndarray:
        return np.asarray(self.scenario.actuators.rho)

    @cached_property
    def _ref_orders(self) -> int:
        return max(1, self.scenario.controller.reference_orders() + 1)

    @cached_property
    def constants(self) -> tuple:
        """The numbers the controller's law needs, fixed per run (its ``constants``)."""
        return self.scenario.controller.constants(self.scenario)

    @cached_property
    def _limits(self) -> tuple[np.ndarray, np.ndarray]:
        """The actuators' saturation levels and rate limits (``inf``: none)."""
        return self.scenario.implementation.limits(self.p)

    @property
    def _saturation(self) -> np.ndarray:
        return self._limits[0]

    @property
    def _rate_limit(self) -> np.ndarray:
        return self._limits[1]

    # The NumPy functions are generated on first use (about 10 ms): an engine that
    # only needs the segments and, later, the signals does not pay for them twice.
    @cached_property
    def _plant_fns(self) -> list:
        names = state_names(self.n)
        return [numpy_function([*m.h, *m.l], names) for m in self.scenario.plant.modes]

    @cached_property
    def _external_fn(self):
        ext = self.scenario.plant.external_fault
        return numpy_function([ext.E], state_names(self.n)) if ext is not None else None

    @property
    def dim(self) -> int:
        """Dimension of the closed-loop state."""
        return self.held_start + self.held_count + self.stuck_count

    @property
    def held_start(self) -> int:
        """Where the held entries start: after ``x`` and the controller's states."""
        return self.n + len(self.scenario.controller.state_names())

    @property
    def stuck_start(self) -> int:
        """Where the stuck faults' values start (the state's last ``stuck_count`` entries)."""
        return self.held_start + self.held_count

    @property
    def held_count(self) -> int:
        """Entries the zero-order hold keeps at the state's end (0 in continuous time)."""
        return 1 + self.p if self.sampled else 0

    @property
    def state_names(self) -> list[str]:
        """Names of the closed-loop state's entries."""
        held = ["v0_held", *(f"u{j + 1}_held" for j in range(self.p))] if self.sampled else []
        held += self.scenario.actuators.stuck_names()
        return [*state_names(self.n), *self.scenario.controller.state_names(), *held]

    def initial_state(self) -> np.ndarray:
        """Return ``y(0)``."""
        return initial_state(self.scenario)

    def segments(self) -> list[Segment]:
        """Return the smooth segments covering ``[0, t_final]``.

        A segment's ``phase`` is the plant's fault phase; the controller's terms are
        those of the phase it knows of (``implementation.detection_delay`` later), with
        its lock values off by ``implementation.lock_estimate_error``.
        """
        return [
            Segment(start, end, mode, q, external, known=known, **terms)
            for start, end, mode, q, external, known, terms in self.segment_pieces()
        ]

    def segment_pieces(self) -> list[tuple]:
        """Return :meth:`segments` as ``(start, end, mode, phase, external, known, terms)``.

        ``terms`` holds the segment's other fields by name; it is shared by the segments
        of one mode and phases (do not change it).
        """
        starts, ends, external, groups, index = self.segment_groups()
        return [
            (start, end, groups[g][0], groups[g][1], ext, groups[g][2], groups[g][3])
            for start, end, ext, g in zip(starts, ends, external, index, strict=True)
        ]

    def segment_groups(self) -> tuple[list, list, list, list, list]:
        """Return :meth:`segment_pieces` as ``(starts, ends, external, groups, index)``.

        ``groups`` holds ``(mode, phase, known, terms)`` once for the segments that share
        them, ``index`` each segment's group (a batch packs thousands of segment tables
        from these, without a tuple or :class:`Segment` per row).
        """
        sc = self.scenario
        t_final = sc.simulation.t_final
        edges = [0.0, *sc.breakpoints(), t_final]
        ext = sc.plant.external_fault
        # one vectorised look-up of the mode, the plant's and the known phase of every segment
        starts = np.asarray(edges[:-1])
        modes = np.asarray(sc.switching.mode_at(starts, t_final)).reshape(-1)
        change_times = np.array([t for t in sc.actuators.change_times if t > 0.0])
        phase_of = change_times.searchsorted(starts, side="right")
        known_of = (  # without a detection delay the detection times are the change times
            phase_of
            if sc.implementation.detection_delay == 0.0
            else np.searchsorted(np.array(sc.detection_times()), starts, side="right")
        )
        if isinstance(sc.switching, StateSwitching):  # the mode at x(0); later ones at run time
            modes = np.full(len(starts), self.region_mode(self.initial_region()))
        begins = edges[:-1]
        keys = zip(modes.tolist(), phase_of.tolist(), known_of.tolist(), strict=True)
        if sc.actuators.phase_stack().has_ramp:  # some phase ramps: h' depends on the start
            keys = ((*key, start) for key, start in zip(keys, begins, strict=True))
        group_of: dict = {}
        index, groups = [], []
        for key, start in zip(keys, begins, strict=True):
            g = group_of.get(key)
            if g is None:
                g = group_of[key] = len(groups)
                mode, q, known = key[:3]
                groups.append((mode, q, known, self._terms(mode, q, known, start)))
            index.append(g)
        external = (
            [False] * len(begins) if ext is None else [start >= ext.time for start in begins]
        )
        return begins, edges[1:], external, groups, index

    def _terms(self, mode: int, q: int, known: int, start: float) -> dict:
        """Return the plant's and the controller's ``h'`` and locked sums (8), cached.

        ``h'`` at ``start`` and its slope (a ramp), and the stuck slots in force.
        """
        timed = self.phases[q].has_ramp or self.phases[known].has_ramp  # h' depends on t
        key = mode, q, known, start if timed else None
        terms = self._term_cache.get(key)
        if terms is None:
            ctrl, compensates = self._believed(known)
            plant = self._phase_terms(q, mode, start)
            same = ctrl is self.phases[known]  # no lock error: the phase's own terms
            if same or ctrl is self.phases[0]:
                theirs = self._phase_terms(known if same else 0, mode, start)
            else:
                hbar, rho = self._hbar[mode - 1], self._rho
                theirs = ctrl.h_prime(hbar, rho, start), ctrl.locked_sum(hbar)
                theirs += (ctrl.h_prime_rate(hbar, rho, start),)
            terms = self._term_cache[key] = {
                "h_prime": plant[0],
                "locked_sum": plant[1],
                "ctrl_h_prime": theirs[0],
                "ctrl_locked_sum": theirs[1] if compensates else 0.0,
                "h_prime_rate": plant[2],
                "ctrl_h_prime_rate": theirs[2],
                "ctrl_stuck": controller_slots(ctrl, compensates),
            }
        return terms

    def _phase_terms(self, q: int, mode: int, start: float) -> tuple[float, float, float]:
        """Return phase ``q``'s ``h'`` at ``start``, locked sum and ``h'`` rate in ``mode``."""
        phase = self.phases[q]
        if not phase.has_ramp:  # constant on the phase: the scenario's table of them
            h_prime, locked = self._phase_table
            return h_prime[q][mode - 1], locked[q][mode - 1], 0.0
        hbar, rho = self._hbar[mode - 1], self._rho
        return (
            phase.h_prime(hbar, rho, start),
            phase.locked_sum(hbar),
            phase.h_prime_rate(hbar, rho, start),
        )

    @cached_property
    def _phase_table(self) -> tuple[list, list]:
        modes = self.scenario.plant.modes
        return self.scenario.actuators.phase_terms(tuple(m.hbar for m in modes))

    def _believed(self, known: int) -> tuple[PhaseInputs, bool]:
        """Return :func:`known_phase` of phase ``known``, its lock values as believed (cached)."""
        if known not in self._known_cache:
            sc = self.scenario
            believed = self.phases[known].with_lock_error(self._lock_errors)
            self._known_cache[known] = known_phase(sc.controller, believed, self.phases[0])
        return self._known_cache[known]

    def with_mode(self, seg: Segment, mode: int, start: float | None = None) -> Segment:
        """Return ``seg`` in ``mode`` (state-dependent switching), from ``start`` if given.

        A ramp's ``h'`` terms are taken at the segment's own start (so at ``start``).
        """
        begin = seg.start if start is None else start
        terms = self._terms(mode, seg.phase, seg.known, begin)
        return Segment(begin, seg.end, mode, seg.phase, seg.external, known=seg.known, **terms)

    # -- state-dependent switching (StateSwitching) --

    @cached_property
    def _switch_fn(self):
        conditions = self.scenario.switching.conditions
        return numpy_function(list(conditions), state_names(self.n)) if conditions else None

    def switch_values(self, y: np.ndarray) -> np.ndarray:
        """Return the conditions' ``g_r`` at closed-loop state ``y`` (one state)."""
        if self._switch_fn is None:
            return np.empty(0)
        return np.array(self._switch_fn(*y[: self.n]), dtype=float).reshape(-1)

    def initial_region(self) -> int:
        """Return the region in force at ``x(0)`` (the first whose condition holds)."""
        return self.scenario.switching.region_of(self.switch_values(self.initial_state()))

    def region_mode(self, region: int) -> int:
        """Return the mode of a region of the state-dependent switching."""
        return self.scenario.switching.regions[region][0]

    def reference(self, t) -> list[np.ndarray]:
        """Return ``[y_d, y_d', ...]`` at ``t``, as many as the controller needs."""
        ref = self.scenario.reference
        return [ref.evaluate(t, k) for k in range(self._ref_orders)]

    def fault_terms(self, t, y, seg: Segment) -> tuple:
        """Return the ``h'`` and locked sum (8) the controller knows of at ``t`` on ``seg``.

        As its :meth:`~.ControllerKind.known_phase` says: a ramp it knows of moves ``h'``,
        and the stuck actuators it compensates add their states' values to the sum.
        """
        h_prime, locked = seg.ctrl_h_prime, seg.ctrl_locked_sum
        if seg.ctrl_h_prime_rate != 0.0:  # a ramp the controller knows of
            h_prime = h_prime + seg.ctrl_h_prime_rate * (np.asarray(t, dtype=float) - seg.start)
        return h_prime, locked + self._stuck_sum(y, seg.ctrl_stuck, seg)

    def control(self, t, y, seg: Segment) -> ControlSignals:
        """Return the paper's controller's signals at ``t`` for closed-loop states ``y`` (rows)."""
        return self.scenario.controller.signals(self, t, y, seg)

    def _stuck_sum(self, y, slots: tuple, seg: Segment):
        """Return ``sum_j hbar_j v_j`` over the stuck actuators ``slots`` (their states)."""
        total = 0.0
        if self.stuck_count:
            hbar = self._hbar[seg.mode - 1]
            for j, k in enumerate(slots):
                if k >= 0:
                    total = total + hbar[j] * y[self.stuck_start + k]
        return total

    def law(self, t, y, seg: Segment) -> tuple:
        """Return ``(gamma, v0, rates, named)`` of the scenario's controller at ``t``.

        ``rates`` are the derivatives of the controller's states (``y[n:]``), ``named``
        its own signals by name (the estimates' names excluded: they are states).
        """
        return self.scenario.controller.law(self, t, y, seg)

    def inner_ratios(self, t, y) -> np.ndarray:
        """Return the PPC's inner ``e_i / rho_i`` (steps 2..n, one row each) along ``y``.

        ``y`` holds closed-loop states as columns at times ``t``; the other controllers
        have no inner funnels (no rows). The driver's ``ppc_ratios``, in NumPy.
        """
        return self.scenario.controller.inner_ratios(self, t, y)

    def actuator_outputs(self, v0, seg: Segment, t, y) -> tuple[np.ndarray, np.ndarray]:
        """Return the commands ``u_j = rho_j v0`` (6) and the delivered ``v_j`` (5) at ``t``."""
        v0 = np.asarray(v0, dtype=float)
        u = self._rho.reshape((-1,) + (1,) * v0.ndim) * v0
        return u, self.delivered(u, seg, t, y)

    def delivered(self, u, seg: Segment, t, y) -> np.ndarray:
        """Return what the actuators deliver at ``t``, ``v_j`` of (5), with the saturation.

        ``sat(w u + V)``, or with ``implementation.saturation_on = "command"``
        ``w sat(u) + V``. ``y`` (the closed-loop state, or states as columns) holds the
        stuck values.
        """
        phase, stuck = self.phases[seg.phase], y[self.stuck_start :]
        if not self._saturated:
            return phase.outputs(u, t, stuck)
        u = np.asarray(u, dtype=float)
        if self._on_command:
            level = self._saturation.reshape((-1,) + (1,) * (u.ndim - 1))
            return phase.outputs(np.clip(u, -level, level), t, stuck)
        v = phase.outputs(u, t, stuck)
        level = self._saturation.reshape((-1,) + (1,) * (v.ndim - 1))
        return np.clip(v, -level, level)

    def reachable(self, seg: Segment, t: float, y: np.ndarray) -> tuple[list, list]:
        """Return each actuator's commands ``[low, high]`` whose effect its saturation passes.

        From ``v = w u + V`` at ``t`` on ``seg`` (:func:`.engines.kernel.sampling.reachable`,
        the driver's rule): where a rate-limited held command is kept.
        """
        from mtnftc.simulation.engines.kernel.sampling import reachable

        phase = self.phases[seg.phase]
        w = phase.gain_at(t)
        lock = phase.outputs(np.zeros(self.p), t, y[self.stuck_start :])
        pairs = [
            reachable(float(self._saturation[j]), float(w[j]), float(lock[j]), self._on_command)
            for j in range(self.p)
        ]
        return [lo for lo, _ in pairs], [hi for _, hi in pairs]

    def plant_terms(self, x, seg: Segment) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return ``h_{1..n-1,k}(x)``, ``l_{1..n,k}(x)`` and ``K E(x)`` for states ``x`` (rows)."""
        n = self.n
        raw = self._plant_fns[seg.mode - 1](*x)
        if np.ndim(x[0]) == 0:  # one state: the integrator's hot path
            values = np.array(raw, dtype=float)
            external = self._external_fn(*x)[0] if seg.external and self._external_fn else 0.0
            return values[: n - 1], values[n - 1 :], float(external)
        values = broadcast_rows(raw, np.asarray(x[0]))
        external = np.zeros_like(np.asarray(x[0], dtype=float))
        if seg.external and self._external_fn is not None:
            external = external + self._external_fn(*x)[0]
        return values[: n - 1], values[n - 1 :], external

    def rhs(self, t: float, y: np.ndarray, seg: Segment) -> np.ndarray:
        """Return ``dy/dt`` of the closed loop on segment ``seg``, (1), (48), (49)."""
        n = self.n
        x = y[:n]
        _, v0, rates, _ = self.law(t, y, seg)
        _, v = self.actuator_outputs(v0, seg, t, y)
        dx = self._plant_rates(x, seg, self._hbar[seg.mode - 1] @ v, self.dim)
        dx[n : n + len(rates)] = rates
        return dx

    def _plant_rates(self, x, seg: Segment, drive: float, size: int) -> np.ndarray:
        """Return a ``size``-long ``dy/dt`` holding the plant's (1) with input term ``drive``.

        ``drive`` is ``sum_j hbar_{n_j,k} v_j``; the other entries are 0.
        """
        n = self.n
        h, l_, external = self.plant_terms(x, seg)
        dy = np.zeros(size)
        dy[: n - 1] = h * x[1:] + l_[: n - 1]
        dy[n - 1] = drive + l_[n - 1] + external
        return dy

    # -- sampled-data control (the reference engine; the driver's sample_update) --
    def sample(
        self,
        t: float,
        y: np.ndarray,
        seg: Segment,
        readings: dict | None = None,
        held: np.ndarray | None = None,
    ) -> np.ndarray:
        """Return the state after the controller's sample at ``t`` (the discrete update).

        The command ``v0`` of the control law at ``(t, y)`` (``x`` as measured, see
        :meth:`measured`) is held; each controller state jumps by ``gain * rate``
        (:func:`mtnftc.system.implementation.zoh`); each actuator's held command slews towards
        ``rho_j v0`` (the rate limit), within :meth:`reachable`, from 0 or (with
        ``implementation.rate_limit_start = "first_command"``) from the first sample's
        command. ``readings`` keeps a run's recent readings; ``held``, if given, folds
        the held commands and what the actuators deliver
        (:func:`.engines.kernel.metrics.fold_sample`).
        """
        # the driver's rules (engines imports us)
        from mtnftc.simulation.engines.kernel.metrics import fold_sample
        from mtnftc.simulation.engines.kernel.sampling import held_command, sample_index

        n, p, sc = self.n, self.p, self.scenario
        seen = y
        if sc.implementation.measured:
            seen = self.measured(t, y, {} if readings is None else readings)
        _, v0, rates, _ = self.law(t, seen, seg)
        rates = np.asarray(rates, dtype=float)
        out = y.copy()
        out[n : n + rates.size] = y[n : n + rates.size] + self._zoh_gains * rates
        h, T = self.held_start, self._sample_time
        v0 = float(v0)
        out[h] = v0
        first = sc.implementation.rate_limit_start == "first_command" and sample_index(t, T) == 0
        low, high = self.reachable(seg, t, out)
        for j in range(p):
            target = float(self._rho[j] * v0)
            previous = target if first else float(y[h + 1 + j])
            rate = float(self._rate_limit[j])
            out[h + 1 + j] = held_command(previous, target, rate, T, low[j], high[j])
        if held is not None:
            u = out[h + 1 : h + 1 + p]
            fold_sample(t, u, self.delivered(u, seg, t, out), held)
        return out

    def measured(self, t: float, y: np.ndarray, readings: dict) -> np.ndarray:
        """Return ``y`` with ``x`` as the controller sees it at sample ``t``.

        The reading of sample ``k`` (noise, then quantiser: the driver's ``measure``) is
        stored in ``readings``; the controller gets that of sample ``max(k - m, 0)`` for
        a delay of ``m`` samples (older readings are dropped).
        """
        from mtnftc.simulation.engines.kernel.sampling import measure

        imp, n = self.scenario.implementation, self.n
        noise, steps = imp.measurement(n)
        k = math.floor(t / self._sample_time + 0.5)
        seed, m = imp.noise_seed, imp.delay_samples
        readings[k] = [measure(float(y[i]), noise[i], steps[i], seed, k, i) for i in range(n)]
        readings.pop(k - m - 1, None)
        seen = y.copy()
        seen[:n] = readings[max(k - m, 0)]
        return seen

    @property
    def _sample_time(self) -> float:
        return float(self.scenario.implementation.sample_time)

    @cached_property
    def _zoh_gains(self) -> np.ndarray:
        """Each controller state's zero-order-hold gain (:func:`~.implementation.zoh`)."""
        return np.array(
            [g for _, g in estimate_updates(self.scenario.controller, self._sample_time)]
        )

    def first_sample_change(self) -> tuple[float, float, float]:
        """Return ``(v0_0, v0_1, m)``: the first sample's command change and its reach.

        The paper's controller at ``t = 0`` and ``x(0)``: ``v0_0`` is its command with the
        initial estimates ``b_0``; the first sample then updates them to ``b_1 = b_0 +
        gain b'_0`` (:func:`mtnftc.system.implementation.zoh`, the law's rates at ``b_0``), and
        ``v0_1`` is the command with ``b_1`` at the same ``t`` and ``x``. ``m = h' |v0_1 -
        v0_0| T / |z_n|`` is how far that change alone, held for one sample, drives the
        last state, in units of ``z_n`` (the error the command acts on): with ``h'
        |v0_0| ~ k_n |z_n|``, it is the command's relative change times ``k_n T``, the
        initial loop gain over one sample. 0 if the command does not change, ``inf`` if
        it does with ``z_n = 0``. Needs a sample time.
        """
        seg, y0 = self.segments()[0], self.initial_state()
        n, T = self.n, self._sample_time
        with np.errstate(all="ignore"):  # a huge jump may overflow: m is then inf
            sig = self.control(0.0, y0, seg)
            rates = np.array([*sig.betahat_dot, sig.betahat_F_dot], dtype=float)
            y1 = y0.copy()
            y1[n : n + rates.size] = y0[n : n + rates.size] + self._zoh_gains * rates
            v0_0, v0_1 = float(sig.v0), float(self.control(0.0, y1, seg).v0)
            z_n, change = abs(float(sig.z[-1])), abs(v0_1 - v0_0)
            if change == 0.0:
                m = 0.0
            else:
                m = seg.h_prime * change * T / z_n if z_n > 0.0 else math.inf
        return v0_0, v0_1, (float(m) if math.isfinite(m) else math.inf)

    def held_input(self, t: float, y: np.ndarray, seg: Segment) -> float:
        """Return ``sum_j hbar_{n_j,k} v_j`` of the held commands on ``seg`` at ``t`` (5), (8)."""
        h = self.held_start
        v = self.delivered(y[h + 1 : h + 1 + self.p], seg, t, y)
        return float(self._hbar[seg.mode - 1] @ v)

    def held_rhs(
        self, t: float, y: np.ndarray, seg: Segment, held: float | None = None
    ) -> np.ndarray:
        """Return ``dy/dt`` between samples: the plant (1) with the held input.

        ``held`` is :meth:`held_input`, if the caller has it (constant on ``seg`` unless a
        ramp is in force); None: computed at ``t``.
        """
        if held is None:
            held = self.held_input(t, y, seg)
        return self._plant_rates(y[: self.n], seg, held, y.size)

    def held_constant(self, seg: Segment) -> bool:
        """Whether :meth:`held_input` is constant between samples on ``seg`` (no ramp)."""
        return not self.phases[seg.phase].ramping

    # -- stuck faults --
    def capture(self, t: float, y: np.ndarray, before: Segment, seg: Segment) -> np.ndarray:
        """Return ``y`` with the stuck slots that capture at ``seg``'s start set (t = start).

        Each takes what its actuator delivered at ``t^-``: on ``before`` (the segment
        before), with the law's command there, or the held command if sampled.
        """
        if not self.stuck_count or before.phase == seg.phase:
            return y
        capture = self.phases[seg.phase].capture
        if not (capture >= 0).any():
            return y
        if self.sampled:
            h = self.held_start
            u = y[h + 1 : h + 1 + self.p]
        else:
            u, _ = self.actuator_outputs(self.law(t, y, before)[1], before, t, y)
        v = self.delivered(u, before, t, y)
        out = y.copy()
        for j in np.flatnonzero(capture >= 0):
            out[self.stuck_start + capture[j]] = float(v[j])
        return out

    def signals(self, t: np.ndarray, y: np.ndarray, seg: Segment) -> dict[str, np.ndarray]:
        """Return every named signal along states ``y`` (shape ``(dim, len(t))``) on ``seg``."""
        n, p, sc = self.n, self.p, self.scenario
        gamma, v0, _, named = self.law(t, y, seg)
        u, v = self.actuator_outputs(v0, seg, t, y)
        if self.sampled:  # the held command and actuator commands, not the law's now
            h = self.held_start
            v0, u = y[h], y[h + 1 : h + 1 + p]
            v = self.delivered(u, seg, t, y)
        funnel = sc.funnel
        out = {
            "y": y[0],
            "y_d": self.reference(t)[0],
            "gamma": gamma,
            "funnel_lower": funnel.lower(t),
            "funnel_upper": funnel.upper(t),
            "sigma": np.full(t.shape, float(seg.mode)),
        }
        out.update({f"x{i + 1}": y[i] for i in range(n)})
        out.update({f"u{j + 1}": u[j] for j in range(p)})
        out.update({f"v{j + 1}": v[j] for j in range(p)})
        out["v0"] = v0
        out.update(named)
        out.update({name: y[n + i] for i, name in enumerate(sc.controller.state_names())})
        stuck = sc.actuators.stuck_names()
        out.update({name: y[self.stuck_start + k] for k, name in enumerate(stuck)})
        with np.errstate(invalid="ignore", divide="ignore"):
            zeta, eta = funnel.zeta(gamma, t), funnel.eta(gamma, t)
        out.update(
            {
                "xi": funnel.xi(t),
                "zeta": zeta,
                "eta": eta,
                "margin": funnel.margin(gamma, t),
                "phase": np.full(t.shape, float(seg.phase)),
            }
        )
        if sc.implementation.detection_delay > 0.0:  # the phase the controller knows of
            out["known_phase"] = np.full(t.shape, float(seg.known))
        shape = t.shape
        return {k: np.broadcast_to(np.asarray(x, dtype=float), shape) for k, x in out.items()}
