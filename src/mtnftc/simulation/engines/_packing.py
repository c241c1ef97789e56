"""A scenario's numbers as the arrays the compiled driver takes (layouts: :mod:`._layout`).

Everything here is a *number* of the run, never part of the compiled code: the
funnel, the gains, the MTN basis kind, order and inputs, the initial state, the
segment table (mode and its expression group, external fault on, the plant's and the
controller's ``h'`` and locked sum, fault phase), the actuators per fault phase, the
model's constants, the tolerances, the method's tableau and the output grid.

:func:`segment_table` is :meth:`mtnftc.closed_loop.ClosedLoop.segments` in array form,
so the segments of a run are derived in one place for both engines.
"""

from __future__ import annotations

import operator
from dataclasses import dataclass

import numpy as np

from mtnftc.control.base import CompiledNumbers
from mtnftc.errors import ScenarioError
from mtnftc.scenario.core import Scenario
from mtnftc.simulation.engines._layout import CONTROLLER_CODES, Act, Fpar, Gain, Ipar, Opt, Seg
from mtnftc.simulation.engines._model import Model
from mtnftc.simulation.engines._tableau import Kind, Tableau, tableau
from mtnftc.simulation.engines.closed_loop import ClosedLoop, Segment, initial_state
from mtnftc.system.implementation import estimate_updates
from mtnftc.system.switching import StateSwitching

__all__ = ["Packed", "pack", "resolve_method", "segment_table", "settle_time", "windows_of"]


# The approximator's kind as the driver's Ipar.BASIS: the MTN's two bases, then the grid networks.


def resolve_method(sc: Scenario) -> tuple[Tableau, float]:
    """Return the compiled method of ``simulation.method`` and its fixed step (0.0: adaptive).

    Raises
    ------
    ScenarioError
        If the compiled engine has no such method.
    """
    tab = tableau(sc.simulation.method)
    dt = sc.simulation.dt
    if dt is None and not tab.adaptive:
        raise ScenarioError(f"fixed-step {tab.name} needs simulation.dt", key="simulation.dt")
    return tab, 0.0 if dt is None else float(dt)


def settle_time(sc: Scenario) -> float:
    """Return the time after which steady-state metrics are taken (one definition)."""
    opt = sc.simulation.settle_time
    return sc.funnel.settle_time() if opt is None else opt


def windows_of(sc: Scenario) -> list[float]:
    """Return the fault times inside the horizon (actuator and external), sorted."""
    times = {f.time for f in sc.actuators.faults}  # the onsets (ActuatorFaults.times)
    if sc.plant.external_fault is not None:
        times.add(sc.plant.external_fault.time)
    return sorted(t for t in times if t < sc.simulation.t_final)


def segment_rows(loop: ClosedLoop, segments: list[Segment]) -> list[Segment]:
    """Return the segment table's rows: ``segments``, or each in each mode.

    With state-dependent switching the mode of a piece is known only at run time, so
    the table holds every segment in every mode of the plant (row ``s * modes + mode - 1``).
    """
    if not isinstance(loop.scenario.switching, StateSwitching):
        return segments
    modes = range(1, loop.scenario.s + 1)
    return [loop.with_mode(seg, mode) for seg in segments for mode in modes]


def segment_table(
    segments: list[Segment], model: Model, hbar: tuple = (), stuck_at: int = 0
) -> np.ndarray:
    """Return the segment table (columns :class:`~._layout.Seg`) of ``segments``.

    ``hbar`` holds each mode's ``hbar_{n_j,k}`` (the columns from ``Seg.HBAR`` on, which
    saturation, sampling and stuck faults read), then the controller's stuck slots;
    without it the table ends at ``Seg.HBAR``. ``stuck_at`` is where the stuck values
    start in the state (0: no stuck fault).
    """
    pieces = [(g.start, g.end, g.mode, g.phase, g.external, g.known, vars(g)) for g in segments]
    return pieces_table(pieces, model, hbar, stuck_at)


def pieces_table(pieces: list[tuple], model: Model, hbar: tuple = (), stuck_at: int = 0):
    """Return :func:`segment_table` of :meth:`~mtnftc.closed_loop.ClosedLoop.segment_pieces`."""
    group_of: dict = {}  # one group per terms dict
    groups, index = [], []
    for _, _, mode, phase, _, known, terms in pieces:
        g = group_of.get(id(terms))
        if g is None:
            g = group_of[id(terms)] = len(groups)
            groups.append((mode, phase, known, terms))
        index.append(g)
    starts, ends, external = ([piece[k] for piece in pieces] for k in (0, 1, 4))
    return groups_table(starts, ends, external, groups, index, model, hbar, stuck_at)


def groups_table(
    starts: list,
    ends: list,
    external: list,
    groups: list,
    index: list,
    model: Model,
    hbar: tuple = (),
    stuck_at: int = 0,
) -> np.ndarray:
    """Return :func:`segment_table` of :meth:`~mtnftc.closed_loop.ClosedLoop.segment_groups`.

    The columns a segment's mode and phases set are made once per group, then gathered
    for every segment (a batch packs thousands of tables, a few groups each).
    """
    p = len(hbar[0]) if hbar else 0
    if not starts:
        return np.zeros((0, Seg.HBAR + 2 * p))
    rows = []  # a group's row, columns in the order of Seg (its segments' own: 0)
    for mode, phase, _, terms in groups:
        row = [
            0.0,  # START
            0.0,  # END
            mode,
            model.groups[mode - 1],
            model.offsets[mode - 1],
            0.0,  # EXTERNAL
            terms["h_prime"],
            terms["locked_sum"],
            terms["ctrl_h_prime"],
            terms["ctrl_locked_sum"],
            phase,
            terms["h_prime_rate"],
            terms["ctrl_h_prime_rate"],
            stuck_at,
        ]
        if p:
            row += hbar[mode - 1]
            row += terms["ctrl_stuck"] or (-1.0,) * p
        rows.append(row)
    table = np.array(rows, dtype=float)[index]
    table[:, Seg.START], table[:, Seg.END], table[:, Seg.EXTERNAL] = starts, ends, external
    return table


def actuator_table(sc: Scenario) -> np.ndarray:
    """Return ``act[phase, j]``: ``rho_j``, ``W_j`` (0 if locked or floating), ``V_j``, ...

    ``V_j`` is the lock value where locked, else the bias (0 if none): ``v = W u + V``.
    Then the saturation level and rate limit (``inf``: none) of each actuator, a ramp's
    ``dW_j/dt`` from the phase's start ``T0`` (``W_j`` is the value there), the
    stuck slots delivered and captured (-1: none), and where the saturation acts (1: on
    the command, ``implementation.saturation_on``).
    """
    stack = sc.actuators.phase_stack()  # every phase's numbers, a row each
    act = np.zeros((len(stack.start), sc.p, len(Act)))
    saturation, rate_limit = sc.implementation.limits(sc.p)
    act[:, :, Act.RHO] = sc.actuators.rho  # each column for every phase at once
    if stack.has_ramp:  # W_j and its slope at each phase's start
        phases = sc.actuators.phases()
        act[:, :, Act.W] = [ph.gain_at(ph.start) for ph in phases]
        act[:, :, Act.W_RATE] = [ph.gain_rate(ph.start) for ph in phases]
    else:  # constant on every phase: the gains, no slope
        act[:, :, Act.W] = stack.gain
    act[:, :, Act.LOCK] = stack.offset
    act[:, :, Act.SAT], act[:, :, Act.RATE] = saturation, rate_limit
    act[:, :, Act.T0] = stack.start[:, None]
    act[:, :, Act.SLOT] = stack.stuck
    act[:, :, Act.CAPTURE] = stack.capture
    act[:, :, Act.SAT_ON_COMMAND] = float(sc.implementation.saturation_on == "command")
    return act


@dataclass(frozen=True)
class Packed:
    """The run-time arrays of one scenario (one variant of a batch)."""

    y0: np.ndarray
    fpar: np.ndarray
    gains: np.ndarray
    ipar: np.ndarray
    segs: np.ndarray
    act: np.ndarray
    mpar: np.ndarray
    opt: np.ndarray
    windows: np.ndarray
    nseg: int  # time segments (the table has nseg * ipar[MODES] rows)


def _ipar(sc: Scenario, tab: Tableau, dt: float, initial_region: int = 0) -> np.ndarray:
    return _variant_ipar(_method_ipar(sc, tab, dt), sc, initial_region)


def _method_ipar(sc: Scenario, tab: Tableau, dt: float) -> np.ndarray:
    """Return :func:`_ipar` of the controller, plant and method (a batch shares these)."""
    c = sc.controller
    ipar = np.zeros(len(Ipar), dtype=np.int64)
    ipar[Ipar.N], ipar[Ipar.P] = sc.n, sc.p
    ipar[Ipar.CONTROLLER], ipar[Ipar.STATES] = CONTROLLER_CODES[c.kind], len(c.state_names())
    for name, value in c.compiled_ints().items():  # its basis, its inputs...
        ipar[Ipar[name]] = value
    ipar[Ipar.METHOD], ipar[Ipar.STAGES] = tab.kind, tab.stages
    ipar[Ipar.ERROR_KIND] = 0 if not tab.adaptive else (2 if tab.kind == Kind.DOP853 else 1)
    ipar[Ipar.DENSE_KIND] = 1 if tab.kind == Kind.DOP853 else 0
    ipar[Ipar.DENSE_STAGES] = tab.dense_stages
    ipar[Ipar.DENSE_ORDER] = tab.P.shape[0] + 3 if tab.kind == Kind.DOP853 else tab.P.shape[1]
    ipar[Ipar.FIXED] = int(dt > 0.0)
    ipar[Ipar.MODES] = 1
    return ipar


def _variant_ipar(ipar: np.ndarray, sc: Scenario, initial_region: int) -> np.ndarray:
    """Return a copy of ``ipar`` with the stuck faults and a state-dependent switching."""
    sw = sc.switching
    if not isinstance(sw, StateSwitching):
        ipar = ipar.copy()
    else:
        regions = len(sw.conditions)
        ipar = np.concatenate([ipar, np.zeros(regions, dtype=np.int64)])
        ipar[Ipar.REGIONS], ipar[Ipar.MODES], ipar[Ipar.MAX_SWITCHES] = (
            regions,
            sc.s,
            sw.max_switches,
        )
        ipar[Ipar.INITIAL_REGION] = initial_region
        ipar[Ipar.REGION_MODE :] = [mode for mode, _ in sw.regions]
    ipar[Ipar.STUCK] = len(sc.actuators.stuck_faults)
    return ipar


def _opt(sc: Scenario, tab: Tableau, dt: float) -> np.ndarray:
    return _switching_options(_options(sc, tab, dt), sc)


def _options(sc: Scenario, tab: Tableau, dt: float) -> np.ndarray:
    """Return :func:`_opt` but for the switching's (a batch shares these over its variants)."""
    o, imp = sc.simulation, sc.implementation
    T = imp.sample_time or 0.0
    updates = estimate_updates(sc.controller, T or 1.0)  # one per controller state
    opt = np.zeros(Opt.TAIL + len(updates) + 2 * sc.n)
    opt[Opt.RTOL], opt[Opt.ATOL], opt[Opt.MAX_STEP] = o.rtol, o.atol, o.max_step
    opt[Opt.MAX_STEPS], opt[Opt.DIVERGENCE_BOUND] = o.max_steps, o.divergence_bound
    opt[Opt.DT] = dt
    opt[Opt.GRID_COUNT] = max(1, round(o.t_final / o.output_dt))  # as reference.output_grid
    opt[Opt.T_FINAL], opt[Opt.SETTLE_TIME] = o.t_final, settle_time(sc)
    opt[Opt.ERROR_EXPONENT], opt[Opt.ERROR_ORDER] = tab.error_exponent, max(tab.error_order, 0)
    # -- sampled-data control and actuator limits --
    opt[Opt.SAMPLE_TIME], opt[Opt.SATURATED] = T, float(imp.saturation is not None)
    opt[Opt.MEASURED], opt[Opt.NOISE_SEED] = float(imp.measured), imp.noise_seed
    opt[Opt.DELAY] = imp.delay_samples
    opt[Opt.RATE_FROM_COMMAND] = float(imp.rate_limit_start == "first_command")
    zoh_end = Opt.TAIL + len(updates)
    opt[Opt.TAIL : zoh_end] = [gain if T else 0.0 for _, gain in updates]
    noise, steps = imp.measurement(sc.n)
    opt[zoh_end : zoh_end + sc.n], opt[zoh_end + sc.n :] = noise, steps
    return opt


def _switching_options(opt: np.ndarray, sc: Scenario) -> np.ndarray:
    """Return ``opt`` with a state-dependent switching's settings (a copy, if any)."""
    if isinstance(sc.switching, StateSwitching):
        opt = opt.copy()
        opt[Opt.HYSTERESIS], opt[Opt.MIN_DWELL] = sc.switching.hysteresis, sc.switching.min_dwell
    return opt


def _controller_numbers(sc: Scenario, numbers: CompiledNumbers) -> tuple[np.ndarray, np.ndarray]:
    """Return ``fpar`` (the funnel, scalar gains, a grid's centres) and the step ``gains``.

    ``numbers``: what the controller says the driver reads, by the layouts' names
    (:meth:`~mtnftc.control.base.ControllerKind.compiled_numbers`).
    """
    f = sc.funnel
    fpar = np.zeros(Fpar.CENTRES + len(numbers.centres))
    fpar[Fpar.XI_0], fpar[Fpar.XI_INF], fpar[Fpar.A] = f.xi_0, f.xi_inf, f.a
    fpar[Fpar.S_MIN], fpar[Fpar.S_MAX] = f.s_min, f.s_max
    fpar[Fpar.Z_OFFSET] = f.z_offset
    for name, value in numbers.scalars.items():
        fpar[Fpar[name]] = value
    fpar[Fpar.CENTRES :] = numbers.centres
    gains = np.zeros((sc.n, len(Gain)))
    for name, column in numbers.steps.items():
        gains[:, Gain[name]] = column
    for name, column in numbers.inner.items():
        gains[1:, Gain[name]] = column
    return fpar, gains


def pack(
    sc: Scenario,
    tab: Tableau,
    dt: float,
    model: Model,
    segments: list[Segment] | None = None,
    loop: ClosedLoop | None = None,
    shared: dict | None = None,
) -> Packed:
    """Return ``sc``'s numbers as driver arrays for method ``tab`` (fixed step ``dt`` or 0).

    ``segments`` and ``loop`` (``sc``'s :class:`ClosedLoop`) if the caller has them already.
    ``shared``, a dict kept over the scenarios of one batch (one ``tab``, ``dt``), gives
    a piece the arrays of an earlier scenario that has the same parts it reads
    (:data:`READS`); they are not to be written to.
    """
    if loop is None:
        loop = ClosedLoop(sc)
    fpar, gains = _shared(
        shared,
        "numbers",
        sc,
        lambda: _controller_numbers(sc, sc.controller.compiled_numbers(sc, loop.constants)),
    )
    state = isinstance(sc.switching, StateSwitching)
    hbar = tuple(m.hbar for m in sc.plant.modes)
    stuck_at = loop.stuck_start if loop.stuck_count else 0
    if segments is None and not state:  # no Segment objects (a batch packs thousands)
        groups = loop.segment_groups()
        nseg, table = len(groups[0]), groups_table(*groups, model, hbar, stuck_at)
    else:
        segments = loop.segments() if segments is None else segments
        nseg = len(segments)
        table = segment_table(segment_rows(loop, segments), model, hbar, stuck_at)
    y0 = initial_state(sc)
    return Packed(
        y0,
        fpar,
        gains,
        _variant_ipar(
            _shared(shared, "ipar", sc, lambda: _method_ipar(sc, tab, dt)),
            sc,
            loop.initial_region() if state else 0,
        ),
        table,
        actuator_table(sc),
        np.ascontiguousarray(model.constants, dtype=float),
        _switching_options(_shared(shared, "options", sc, lambda: _options(sc, tab, dt)), sc),
        np.array(windows_of(sc), dtype=float),
        nseg,
    )


READS = {
    "numbers": ("controller", "funnel", "plant", "reference"),  # _controller_numbers
    "options": ("simulation", "implementation", "controller", "funnel", "plant"),  # _options
    "ipar": ("controller", "plant"),  # _method_ipar
}
"""The parts of a scenario each piece of :func:`pack` that a batch shares reads."""
_READERS = {piece: operator.attrgetter(*names) for piece, names in READS.items()}  # tuples


def _shared(shared: dict | None, piece: str, sc: Scenario, make):
    """Return ``make()``, or what it gave for an earlier scenario with the same parts.

    The same parts are the same objects (a batch's variants share every part their
    parameters leave alone); ``shared`` keeps them, so no id in a key is used again.
    """
    if shared is None:
        return make()
    parts = _READERS[piece](sc)
    key = (piece, *map(id, parts))
    if key not in shared:
        shared[key] = (parts, make())
    return shared[key][1]


def method_arrays(tab: Tableau) -> tuple:
    """Return the tableau as the driver's ``A, B, C, E, E3, P`` (contiguous float arrays)."""
    arrays = (tab.A, tab.B, tab.C, tab.E, tab.E3, tab.P)
    return tuple(np.ascontiguousarray(a, dtype=float) for a in arrays)
