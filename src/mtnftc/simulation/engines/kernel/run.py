"""The driver: segments, steps, checks, the funnel event, recording, metrics, batches.

:func:`run_one` mirrors :mod:`mtnftc.simulation.engines.reference`: it restarts the integrator
(a fresh first step) at every segment boundary, so no step straddles a switching
instant or fault time (sampled, it also stops at every sample instant, where the
state jumps, and goes on with the step size it had, clipped to the next piece); a
segment whose right-hand side is not finite at its start stops the run as
``diverged``; after each accepted step a non-finite state stops it as ``diverged``,
a funnel margin at or below ``FUNNEL_EVENT_MARGIN`` as ``funnel_violated`` at the
crossing located by Brent's method on the step's interpolant, then the divergence
bound and ``max_steps`` (step attempts, rejected ones included) apply. Every loop
has a bound.

Records: accepted steps go to ``step_buf`` (``t, y``), ``step_seg`` and ``step_mg``
(their funnel margin: the FSAL evaluation's where it was taken at the step's end);
output points (each segment's start, the grid points, each segment's end or the
event) to ``out_buf`` and ``out_seg``. A buffer that fills up ends the run with
``Status.FULL`` and the caller runs it again with larger buffers.

Integer constants passed to a called (not inlined) function are written
``np.int64(k)``: numba types a bare ``0`` as ``Literal[int](0)`` and compiles the callee
once for the literal and once more for the ``int64`` of its other call sites (and a
loop-carried ``gk = 0`` did so for the whole segment loop, ``run_segment``).
"""

import math

import numpy as np
from numba import prange

from mtnftc.simulation.engines._layout import (
    BRENT_MAXITER,
    BRENT_RTOL,
    BRENT_XTOL,
    BUFFER_STEPS,
    FUNNEL_EVENT_MARGIN,
    INNER_EDGE_CODES,
    MAX_FACTOR,
    MIN_FACTOR,
    SAFETY,
    STALL_MARGIN,
    Act,
    Counter,
    Drive,
    Info,
    Ipar,
    Metric,
    Opt,
    Seg,
    Status,
)
from mtnftc.simulation.engines._tableau import Kind
from mtnftc.simulation.engines.kernel.law import (
    bare,
    closed_loop_rhs,
    control_law,
    controller_terms,
    delivered,
    effect,
    evaluate_model,
    evaluate_regions,
    event_margin,
    law_call,
    margin_of,
    new_output,
    next_region,
    ppc_ratios,
    rhs_call,
    stay_of,
    xi_of,
)
from mtnftc.simulation.engines.kernel.metrics import (
    end_held,
    fold_inner,
    fold_margin,
    fold_point,
    fold_sample,
    inner_edge,
    start_metrics,
)
from mtnftc.simulation.engines.kernel.rk import (
    dense_coefficients,
    dense_eval,
    error_norm,
    initial_step,
    py_max,
    py_min,
    rk45_dense,
    rk45_dense_eval,
    rk_step,
    spacing,
)
from mtnftc.simulation.engines.kernel.sampling import (
    held_command,
    measure,
    next_stop,
    reachable,
    sample_index,
    take_sample,
)


def set_status(counters, code):
    """Record how the run ended; the first reason (or a full buffer) wins."""
    if counters[Counter.STATUS] == Status.COMPLETED:
        counters[Counter.STATUS] = code


def grid_time(k, opt):
    """Point ``k`` of the output grid ``np.linspace(0, t_final, count + 1)``."""
    count, t_final = int(opt[Opt.GRID_COUNT]), opt[Opt.T_FINAL]
    if k >= count:
        return t_final
    return k * (t_final / count)


def store_row(tt, y, s, buf, owner, counters, slot):
    """Append ``(tt, y)`` of segment ``s`` to ``buf`` (its count in ``counters[slot]``).

    Returns False, with the status ``Status.FULL``, if the buffer is full.
    """
    k = counters[slot]
    if k >= buf.shape[0]:
        counters[Counter.STATUS] = Status.FULL
        return False
    buf[k, 0] = tt
    for i in range(y.size):
        buf[k, 1 + i] = y[i]
    owner[k] = s
    counters[slot] = k + 1
    return True


def emit_point(tt, y, s, out_buf, out_seg, counters, info):
    """Store one output point (a piece's start, a grid point, a segment end, the event)."""
    if store_row(tt, y, s, out_buf, out_seg, counters, Counter.OUT):
        info[Info.T_END] = tt


def record_step(tt, y, s, margin, step_buf, step_seg, step_mg, counters):
    """Store one accepted step (or the located event) and its funnel ``margin``."""
    k = counters[Counter.STORED]
    if store_row(tt, y, s, step_buf, step_seg, counters, Counter.STORED):
        step_mg[k] = margin


def step_margin(t, y, n, law, sg, fpar, mpar, mo, model):
    """Return the funnel margin of a stored step ``(t, y)`` (NaN stays NaN)."""
    evaluate_model(t, y, n, law, sg, mpar, mo, model, False)
    return margin_of((y[0] - mo[0]) / xi_of(t, fpar), fpar)


def segment_scalars(segs, act, s):
    """Return segment ``s`` as the right-hand side's ``sg`` tuple (see ``law``), drive (8)."""
    row = segs[s]
    return (
        row[Seg.GROUP],
        row[Seg.OFFSET],
        row[Seg.EXTERNAL],
        row[Seg.H_PRIME],
        row[Seg.LOCKED_SUM],
        row[Seg.CTRL_H_PRIME],
        row[Seg.CTRL_LOCKED_SUM],
        Drive.PLAIN,
        -1.0,
        row,
        act[int(row[Seg.PHASE])],
    )


def drive_scalars(segs, act, s, ipar, opt):
    """Return segment ``s``'s ``sg`` tuple with its drive (:class:`Drive`).

    ``segment_scalars`` with the drive kind and, sampled, where the held commands start.
    """
    g = segment_scalars(segs, act, s)
    kind, held = Drive.PLAIN, -1.0
    if opt[Opt.SAMPLE_TIME] > 0.0:
        kind, held = Drive.HELD, float(held_start(ipar))
    elif opt[Opt.SATURATED] != 0.0:
        kind = Drive.SATURATED
    return (g[0], g[1], g[2], g[3], g[4], g[5], g[6], kind, held, g[9], g[10])


def measured_state(t, y, n, h, opt, ring, out):
    """Fill ``out`` with what the controller sees at sample ``t``: ``y``, ``x`` measured.

    The reading of sample ``k`` (:func:`measure`) goes into ``ring[k mod rows]``; the
    controller gets the reading of sample ``max(k - delay, 0)``, ``rows = delay + 1``:
    ``x`` with noise, quantised, and delayed.
    """
    for i in range(y.size):
        out[i] = y[i]
    k = math.floor(t / opt[Opt.SAMPLE_TIME] + 0.5)
    noise = Opt.TAIL + (h - n)  # after the zero-order-hold gains (one per controller state)
    seed, rows = int(opt[Opt.NOISE_SEED]), ring.shape[0]
    for i in range(n):
        ring[k % rows, i] = measure(y[i], opt[noise + i], opt[noise + n + i], seed, k, i)
    j = k - (rows - 1)
    if j < 0:
        j = 0
    for i in range(n):
        out[i] = ring[j % rows, i]


def sample_update(
    t, y, n, p, law, sg, fpar, gains, mpar, mo, hd, model, opt, scratch, ring, held, v
):  # fmt: skip
    """Sample the controller at ``t``: hold its command, jump its states (in place).

    Each controller state ``y[i]`` jumps by ``zoh gain * rate``, the exact zero-order-hold
    solution of its law with the forcing held (``implementation.zoh``); the command
    ``v0`` is held in ``y[h]``, and each actuator's command ``u_j`` in ``y[h + 1 + j]``
    slews towards ``rho_j v0`` at most ``rate limit * T`` per sample, within the commands
    its saturation lets through (``held_command``, ``reachable``), from 0 or, with
    ``opt[RATE_FROM_COMMAND]``, from the first sample's command. The law sees the
    measured state (:func:`measured_state`, in ``scratch[1]``) if ``opt[MEASURED]``.
    ``scratch`` is a ``(rows, dim)`` work array (its row 0 takes the rates); the held
    commands and what the actuators deliver (into ``v``) fold into ``held``
    (``metrics.fold_sample``).
    """
    h = int(sg[8])  # the held entries' start
    seen = y
    if opt[Opt.MEASURED] != 0.0:
        seen = scratch[1]
        measured_state(t, y, n, h, opt, ring, seen)
    evaluate_model(t, seen, n, law, sg, mpar, mo, model, False)
    chp, cls = controller_terms(t, seen, sg)
    _, _, v0 = law_call(t, seen, n, law, chp, cls, fpar, gains, mo, hd, scratch, 0)
    T = opt[Opt.SAMPLE_TIME]
    for i in range(n, h):
        y[i] += opt[Opt.TAIL + i - n] * scratch[0, i]
    y[h] = v0
    act_q = sg[10]
    base = int(sg[9][Seg.STUCK_AT])
    first = opt[Opt.RATE_FROM_COMMAND] != 0.0 and sample_index(t, T) == 0
    for j in range(p):
        target = act_q[j, Act.RHO] * v0
        previous = target if first else y[h + 1 + j]
        w, lock = effect(act_q, j, t, y, base)
        low, high = reachable(act_q[j, Act.SAT], w, lock, act_q[j, Act.SAT_ON_COMMAND] != 0.0)
        y[h + 1 + j] = held_command(previous, target, act_q[j, Act.RATE], T, low, high)
        v[j] = delivered(y[h + 1 + j], act_q, j, t, y, base)
    fold_sample(t, y[h + 1 : h + 1 + p], v, held)


def law_of(ipar):
    """Return the control law's integer settings (``law`` of :mod:`.law`)."""
    return (
        ipar[Ipar.BASIS],
        ipar[Ipar.ORDER],
        ipar[Ipar.ON_STATES],
        ipar[Ipar.WITH_REF],
        ipar[Ipar.EXTERNAL_TERM],
        ipar[Ipar.CONTROLLER],
    )


def held_start(ipar):
    """Return where a sampled run's held entries start: after ``x`` and the controller's."""
    return ipar[Ipar.N] + ipar[Ipar.STATES]


def state_size(ipar, opt):
    """Return the state size: ``x``, the controller's states, what is held, the stuck values."""
    held = ipar[Ipar.P] + 1 if opt[Opt.SAMPLE_TIME] > 0.0 else 0
    return held_start(ipar) + held + ipar[Ipar.STUCK]


def estimates_of(ipar):
    """Return how many of the controller's states are estimates (the paper's: all)."""
    return ipar[Ipar.STATES] if ipar[Ipar.CONTROLLER] == 0 else 0


def margin_at(t, y, n, law, sg, fpar, mpar, mo, model):
    """Return the funnel margin of state ``y`` at ``t`` (-1 where not finite)."""
    evaluate_model(t, y, n, law, sg, mpar, mo, model, False)
    return event_margin((y[0] - mo[0]) / xi_of(t, fpar), fpar)


def event_value(t, y, ipar, bundle, region, hyst):
    """Return the event function: the funnel margin less its threshold, or a switch's ``e``.

    ``region < 0``: the funnel; else the state-dependent switching's ``e`` of ``region``
    (``stay_of``).
    """
    n, law, sg, fpar, _, mpar, mo, _, model = bundle
    if region < 0:
        return margin_at(t, y, n, law, sg, fpar, mpar, mo, model) - FUNNEL_EVENT_MARGIN
    evaluate_regions(t, y, sg, mpar, mo, model)
    return stay_of(mo, n, region, ipar[Ipar.REGIONS], hyst)[0]


def locate_event(t_old, t_new, y_old, Q, tmp, ipar, bundle, region, hyst):
    """Where the event function (``event_value``) reaches zero in the step: SciPy's ``brentq``."""
    kind, order = ipar[Ipar.DENSE_KIND], ipar[Ipar.DENSE_ORDER]
    h = t_new - t_old
    xpre, xcur = t_old, t_new
    dense_eval(kind, order, xpre, t_old, h, y_old, Q, tmp)
    fpre = event_value(xpre, tmp, ipar, bundle, region, hyst)
    if fpre <= 0.0:
        return t_old
    dense_eval(kind, order, xcur, t_old, h, y_old, Q, tmp)
    fcur = event_value(xcur, tmp, ipar, bundle, region, hyst)
    if fcur >= 0.0:  # the interpolant ends a hair above the threshold: the step's end
        return t_new
    xblk, fblk, spre, scur = 0.0, 0.0, 0.0, 0.0
    for _ in range(BRENT_MAXITER):
        if fpre != 0.0 and fcur != 0.0 and (fpre < 0.0) != (fcur < 0.0):
            xblk, fblk = xpre, fpre
            spre = scur = xcur - xpre
        if abs(fblk) < abs(fcur):
            xpre, xcur, xblk = xcur, xblk, xcur
            fpre, fcur, fblk = fcur, fblk, fcur
        delta = (BRENT_XTOL + BRENT_RTOL * abs(xcur)) / 2
        sbis = (xblk - xcur) / 2
        if fcur == 0.0 or abs(sbis) < delta:
            return xcur
        if abs(spre) > delta and abs(fcur) < abs(fpre):
            if xpre == xblk:
                stry = -fcur * (xcur - xpre) / (fcur - fpre)
            else:
                dpre = (fpre - fcur) / (xpre - xcur)
                dblk = (fblk - fcur) / (xblk - xcur)
                stry = -fcur * (fblk * dblk - fpre * dpre) / (dblk * dpre * (fblk - fpre))
            if 2 * abs(stry) < min(abs(spre), 3 * abs(sbis) - delta):
                spre, scur = scur, stry
            else:
                spre, scur = sbis, sbis
        else:
            spre, scur = sbis, sbis
        xpre, fpre = xcur, fcur
        xcur += scur if abs(scur) > delta else (delta if sbis > 0 else -delta)
        dense_eval(kind, order, xcur, t_old, h, y_old, Q, tmp)
        fcur = event_value(xcur, tmp, ipar, bundle, region, hyst)
    return xcur


def emit_grid(
    t_old, t_stop, h, gk, y_old, Q, tmp, s, end, ipar, opt, out_buf, out_seg, counters, info
):
    """Output-grid points inside ``(t_old, t_stop]`` and before the segment end ``end``.

    ``h`` is the step's own length (the interpolant's scale), also where the step is
    cut short at the funnel event (``t_stop < t_old + h``).
    """
    kind, order = ipar[Ipar.DENSE_KIND], ipar[Ipar.DENSE_ORDER]
    rk45 = ipar[Ipar.METHOD] == Kind.RK45
    count = int(opt[Opt.GRID_COUNT])
    while gk <= count:
        tg = grid_time(gk, opt)
        if tg > t_stop or tg >= end:
            break
        if tg > t_old:
            if rk45:
                rk45_dense_eval(tg, t_old, h, y_old, Q, tmp)
            else:
                dense_eval(kind, order, tg, t_old, h, y_old, Q, tmp)
            emit_point(tg, tmp, s, out_buf, out_seg, counters, info)
        gk += 1
    return gk


def first_bad(v):
    """Return the index of the first non-finite entry of ``v`` (-1 if all are finite)."""
    for i in range(v.size):
        if not math.isfinite(v[i]):
            return i
    return -1


def adaptive_step(  # noqa: C901 - SciPy's step, and the fixed step's branches
    t, y, h_abs, end, K, tmp, y_new, A, B, C, E, E3, ipar, opt, counters, bundle, t_fixed
):  # fmt: skip
    """SciPy's ``RungeKutta._step_impl``: return ``(t_new, next h_abs, lambda)``.

    ``t_new`` is NaN when the step size underflows, ``-inf`` when ``max_steps`` attempts
    are spent. A fixed-step method's step (``t_fixed``, its end; NaN for the adaptive
    ones) goes through the same call of :func:`rk_step`, taken as it is: the segment
    loop then holds one inlined copy of the step and its right-hand side, since each
    copy is compiled again (the driver's build time).
    """
    stages, rk45 = ipar[Ipar.STAGES], ipar[Ipar.METHOD] == Kind.RK45
    fixed = t_fixed == t_fixed
    rtol, atol, max_step = opt[Opt.RTOL], opt[Opt.ATOL], opt[Opt.MAX_STEP]
    err_kind, exponent = ipar[Ipar.ERROR_KIND], opt[Opt.ERROR_EXPONENT]
    min_step = 10 * spacing(t)
    if fixed:
        pass
    elif h_abs > max_step:
        h_abs = max_step
    elif h_abs < min_step:
        h_abs = min_step
    rejected = False
    while True:
        if fixed:
            t_new = t_fixed
        else:
            if not h_abs >= min_step:  # NaN too
                return math.nan, h_abs, 0.0
            if counters[Counter.ATTEMPTS] >= opt[Opt.MAX_STEPS]:
                return -math.inf, h_abs, 0.0
            t_new = t + h_abs
            if t_new - end > 0:
                t_new = end
        h = t_new - t
        if not fixed:
            h_abs = abs(h)
        lam = rk_step(t, y, h, K, tmp, y_new, A, B, C, stages, bundle, rk45)
        counters[Counter.RHS] += stages
        counters[Counter.ATTEMPTS] += 1
        if fixed:
            return t_new, h_abs, lam
        err = error_norm(err_kind, y, y_new, h, K, E, E3, stages + 1, rtol, atol, tmp, rk45)
        if err < 1:
            factor = MAX_FACTOR if err == 0 else min(MAX_FACTOR, SAFETY * err**exponent)
            if rejected:
                factor = min(1.0, factor)
            return t_new, h_abs * factor, lam
        # A NaN error (a stage left the funnel) shrinks by MIN_FACTOR, as in SciPy.
        h_abs *= py_max(MIN_FACTOR, SAFETY * err**exponent)
        rejected = True
        counters[Counter.REJECTED] += 1


def fixed_steps(start, end, dt):
    """Return the number of equal steps of at most ``dt`` (up to rounding) over a segment."""
    return max(1, math.ceil((end - start) / dt - 1e-9))


def limits(peak, t, opt, counters, info):
    """Apply the divergence bound to ``peak`` and max_steps; return True if the run stops.

    ``peak`` is the largest ``|y_i|`` of the entries the bound applies to: a sampled
    run's held commands (the state's last entries) are left out of it, as the
    continuous law's command is: saturation bounds what the plant gets.
    """
    if peak > opt[Opt.DIVERGENCE_BOUND]:
        set_status(counters, Status.BOUND)
    elif counters[Counter.ATTEMPTS] >= opt[Opt.MAX_STEPS]:
        set_status(counters, Status.MAX_STEPS)
    else:
        return False
    info[Info.EVENT] = t
    return True


def work_arrays(ipar, opt, A, dim):
    """Return a run's work arrays ``(mo, hd, K, Q, tmp, y_new, y_old, ring, taken, held, v)``.

    ``mo`` the model output, ``hd`` the MTN sums, ``K`` the stages, ``Q`` the step's
    interpolant, ``tmp`` a ``(1, dim)`` stage state, ``y_new`` and ``y_old`` the step's
    ends, ``ring`` the last ``delay + 1`` readings of a sampled run's measured ``x``,
    ``taken[0]`` the index of its last sample taken (``take_sample``; -1: none yet),
    ``held`` its samples' metrics (``metrics.fold_sample``), ``v`` a sample's outputs.
    """
    rows = max(ipar[Ipar.STAGES] + 1 + ipar[Ipar.DENSE_STAGES], A.shape[0])
    return (
        new_output(ipar[Ipar.N], ipar[Ipar.REGIONS]),
        np.empty(ipar[Ipar.ORDER] + 1),
        np.empty((rows, dim)),
        np.empty((dim, 7)),
        np.empty((1, dim)),
        np.empty(dim),
        np.empty(dim),
        np.zeros((int(opt[Opt.DELAY]) + 1, ipar[Ipar.N])),
        np.full(1, -1, np.int64),
        np.zeros(Metric.COUNT + 2 * ipar[Ipar.P]),
        np.zeros(ipar[Ipar.P]),
    )


def bare_record(rec):
    """Return the record ``rec`` as views without reference counts (see ``bare``)."""
    return (
        bare(rec[0]), bare(rec[1]), bare(rec[2]), bare(rec[3]), bare(rec[4]), bare(rec[5]),
        bare(rec[6]),
    )  # fmt: skip


def begin_piece(t, y, bundle, stop, K, tmp, opt, counters, info, fixed, h_abs):
    """Start integrating from ``(t, y)`` to ``stop``: ``K[0] = f(t, y)`` and the first step.

    ``h_abs`` < 0 asks for a fresh initial step (a segment's start); otherwise it is the
    step carried over a sample instant, clipped to the piece. Returns ``(h_abs, number
    of fixed steps)``; ``h_abs`` is NaN if the right-hand side is not finite.
    """
    n, law, sg, fpar, gains, mpar, mo, hd, model = bundle
    rhs_call(t, y, K, np.int64(0), n, law, sg, fpar, gains, mpar, mo, hd, model)
    counters[Counter.RHS] += 1
    bad = first_bad(K[0])
    if bad >= 0:
        set_status(counters, Status.NONFINITE_START)
        info[Info.EVENT], info[Info.BAD_SIGNAL] = t, bad
        return math.nan, 0
    if fixed:
        return 0.0, fixed_steps(t, stop, opt[Opt.DT])
    if h_abs >= 0.0:
        return py_min(h_abs, stop - t), 0
    h_abs = initial_step(
        t,
        y,
        K[0],
        stop,
        opt[Opt.MAX_STEP],
        opt[Opt.RTOL],
        opt[Opt.ATOL],
        int(opt[Opt.ERROR_ORDER]),
        tmp,
        K[1:2],
        bundle,
    )
    counters[Counter.RHS] += 1
    return h_abs, 0


def cut_step(t_x, t, t_new, gk, y_old, Q, tmp, y, s, stop, ipar, opt, rec, dense_kind, bundle):
    """End the step from ``t`` to ``t_new`` at the event ``t_x``; return the grid index.

    Emits the step's grid points up to ``t_x``, interpolates the state there into ``y``,
    and stores ``t_x`` as an output point and as a step.
    """
    step_buf, step_seg, out_buf, out_seg, counters, info, step_mg = rec
    h = t_new - t
    gk = emit_grid(
        t, t_x, h, gk, y_old, Q, tmp, s, stop, ipar, opt, out_buf, out_seg, counters, info
    )
    dense_eval(dense_kind, ipar[Ipar.DENSE_ORDER], t_x, t, h, y_old, Q, y)
    emit_point(t_x, y, s, out_buf, out_seg, counters, info)
    n, law, sg, fpar, _, mpar, mo, _, model = bundle
    margin = step_margin(t_x, y, n, law, sg, fpar, mpar, mo, model)
    record_step(t_x, y, s, margin, step_buf, step_seg, step_mg, counters)
    return gk


def held_ok(t, y, counters, info):
    """Return False, with the status ``diverged``, if the sampled state is not finite."""
    bad = first_bad(y)
    if bad < 0:
        return True
    set_status(counters, Status.NONFINITE)
    info[Info.EVENT], info[Info.BAD_SIGNAL] = t, bad
    return False


def run_segment(  # noqa: C901 - SciPy's step loop with our checks, read top to bottom
    y, s, start, end, check, gk, segs, act, fpar, gains, ipar, mpar, opt, A, B, C, E, E3, P,
    model, rec, work,
):  # fmt: skip
    """Integrate row ``s`` over ``[start, end]`` from ``y`` (in place); return the grid index.

    With ``check``, the state-dependent switching's region ``counters[REGION]`` is
    watched: where it is left (``stay_of``), the piece ends at the located switch with
    ``counters[SWITCHED] = 1``, ``counters[NEXT_REGION]`` and ``info[SWITCH_T]``.
    Emits the piece's start point. Sampled (``opt[SAMPLE_TIME] > 0``), the controller
    samples at the start if one is due and not yet taken (``take_sample``) and at every
    sample instant inside: the integrator stops there, the state jumps
    (:func:`sample_update`), and the next piece starts with the step size carried over,
    clipped to the piece (no fresh initial step). A switch inside a sample interval
    ends the piece with the command held: the next piece (row of the new mode) drives
    its plant with the same held commands until its next sample. Every array is used
    through a view without reference counts (``bare``): the owners are held by the caller
    for the whole call.
    """
    step_buf, step_seg, out_buf, out_seg, counters, info, step_mg = bare_record(rec)
    y, segs, act, fpar, gains, ipar, mpar, opt = (
        bare(y),
        bare(segs),
        bare(act),
        bare(fpar),
        bare(gains),
        bare(ipar),
        bare(mpar),
        bare(opt),
    )
    A, B, C, E, E3, P = bare(A), bare(B), bare(C), bare(E), bare(E3), bare(P)
    mo, hd, K, Q = bare(work[0]), bare(work[1]), bare(work[2]), bare(work[3])
    tmp, y_new, y_old, ring = bare(work[4]), bare(work[5]), bare(work[6]), bare(work[7])
    taken, held, v_s = bare(work[8]), bare(work[9]), bare(work[10])
    n, p, dim = ipar[Ipar.N], ipar[Ipar.P], y.size
    law = law_of(ipar)
    region, regions, hyst = counters[Counter.REGION], ipar[Ipar.REGIONS], opt[Opt.HYSTERESIS]
    stages, extra = ipar[Ipar.STAGES], ipar[Ipar.DENSE_STAGES]
    dense_kind, fixed = ipar[Ipar.DENSE_KIND], ipar[Ipar.FIXED]
    rk45 = ipar[Ipar.METHOD] == Kind.RK45  # its constant coefficients (rk.py)
    T, count = opt[Opt.SAMPLE_TIME], int(opt[Opt.GRID_COUNT])
    bounded = held_start(ipar)  # the entries the divergence bound applies to
    sg = drive_scalars(segs, act, s, ipar, opt)
    if T > 0.0 and take_sample(start, T, taken):  # not again after a switch just past it
        sample_update(
            start, y, n, p, law, sg, fpar, gains, mpar, mo, hd, model, opt, K, ring, held, v_s
        )
    emit_point(start, y, s, out_buf, out_seg, counters, info)
    while gk <= count and grid_time(gk, opt) <= start:
        gk += 1
    if not held_ok(start, y, counters, info):
        return gk
    stop = end if T <= 0.0 else next_stop(start, end, T)
    bundle = (n, law, sg, fpar, gains, mpar, mo, hd, model)
    h_abs, n_fixed = begin_piece(start, y, bundle, stop, K, tmp, opt, counters, info, fixed, -1.0)
    if h_abs != h_abs:
        return gk
    k_fixed, t, piece, lam = 0, start, start, 0.0
    while True:
        h_req, rejected = h_abs, counters[Counter.REJECTED]
        t_fixed = math.nan  # a fixed step's end
        if fixed and counters[Counter.ATTEMPTS] < opt[Opt.MAX_STEPS]:
            k_fixed += 1
            last = k_fixed == n_fixed
            t_fixed = stop if last else piece + k_fixed * ((stop - piece) / n_fixed)
        if fixed and t_fixed != t_fixed:
            t_new = -math.inf
        else:
            t_new, h_abs, lam = adaptive_step(
                t, y, h_abs, stop, K, tmp, y_new, A, B, C, E, E3, ipar, opt, counters, bundle,
                t_fixed,
            )  # fmt: skip
        if t_new != t_new:
            near = margin_at(t, y, n, law, sg, fpar, mpar, mo, model) < STALL_MARGIN
            set_status(counters, Status.FUNNEL_STALL if near else Status.TOO_SMALL)
            info[Info.EVENT] = t
            return gk
        if t_new == -math.inf:
            set_status(counters, Status.MAX_STEPS)
            info[Info.EVENT] = t
            return gk
        counters[Counter.STEPS] += 1
        bad = first_bad(y_new)
        if bad >= 0:
            set_status(counters, Status.NONFINITE)
            info[Info.EVENT], info[Info.BAD_SIGNAL] = t_new, bad
            return gk
        # The FSAL evaluation was f(t_new, y_new): its lambda gives the margin there.
        margin = margin_of(lam, fpar)  # event_margin's: -1 where not finite
        event = not (math.isfinite(margin) and margin > FUNNEL_EVENT_MARGIN)
        switch = False  # the funnel event wins a step in which both happen
        if check and not event:
            switch = event_value(t_new, y_new, ipar, bundle, region, hyst) <= 0.0
        tg = grid_time(gk, opt)  # the next grid point, if it falls inside this step
        dense = gk <= count and tg <= t_new and tg < stop
        if (event or switch or dense) and rk45:
            rk45_dense(K, dim, Q)
        elif event or switch or dense:
            h = t_new - t
            used = dense_coefficients(
                dense_kind, t, y, y_new, h, K, A, C, P, stages, extra, tmp, Q, bundle
            )
            counters[Counter.RHS] += used
        if event or switch:  # the located point overwrites y (cut_step)
            for i in range(dim):
                y_old[i] = y[i]
        if switch:
            t_sw = locate_event(t, t_new, y_old, Q, tmp[0], ipar, bundle, region, hyst)
            gk = cut_step(
                t_sw, t, t_new, gk, y_old, Q, tmp[0], y, s, stop, ipar, opt, rec, dense_kind,
                bundle,
            )  # fmt: skip
            evaluate_regions(t_sw, y, sg, mpar, mo, model)
            counters[Counter.NEXT_REGION] = next_region(mo, n, region, regions, hyst)
            counters[Counter.SWITCHED] = 1
            info[Info.SWITCH_T] = t_sw
            return gk
        if event:
            t_ev = locate_event(t, t_new, y_old, Q, tmp[0], ipar, bundle, np.int64(-1), hyst)
            gk = cut_step(
                t_ev, t, t_new, gk, y_old, Q, tmp[0], y, s, stop, ipar, opt, rec, dense_kind,
                bundle,
            )  # fmt: skip
            set_status(counters, Status.FUNNEL)
            info[Info.EVENT] = t_ev
            return gk
        if dense:  # y is still the step's start
            gk = emit_grid(
                t, t_new, t_new - t, gk, y, Q, tmp[0], s, stop, ipar, opt, out_buf,
                out_seg, counters, info,
            )  # fmt: skip
        peak = 0.0  # of the entries the divergence bound applies to (limits)
        for i in range(bounded):
            y[i] = y_new[i]
            peak = py_max(peak, abs(y[i]))
        for i in range(bounded, dim):
            y[i] = y_new[i]
        # The FSAL evaluation's lambda is the step's if it was taken at t_new itself.
        if t + (t_new - t) != t_new:
            margin = step_margin(t_new, y, n, law, sg, fpar, mpar, mo, model)
        record_step(t_new, y, s, margin, step_buf, step_seg, step_mg, counters)
        halt = limits(peak, t_new, opt, counters, info)
        if halt or t_new - end >= 0:
            emit_point(t_new, y, s, out_buf, out_seg, counters, info)
            return gk
        if counters[Counter.STATUS] == Status.FULL:
            return gk
        if t_new - stop >= 0:  # a sample instant inside the segment
            taken[0] = sample_index(t_new, T)
            sample_update(
                t_new, y, n, p, law, sg, fpar, gains, mpar, mo, hd, model, opt, K, ring, held,
                v_s,
            )  # fmt: skip
            while gk <= count and grid_time(gk, opt) <= t_new:  # after the jump
                emit_point(grid_time(gk, opt), y, s, out_buf, out_seg, counters, info)
                gk += 1
            if not held_ok(t_new, y, counters, info):
                return gk
            piece, stop, k_fixed = t_new, next_stop(t_new, end, T), 0
            if opt[Opt.FRESH_STEP] != 0.0:  # a restart's initial step (for measurements)
                h_abs = -1.0
            elif counters[Counter.REJECTED] == rejected:  # the step asked for was fine
                h_abs = py_max(h_abs, h_req)
            h_abs, n_fixed = begin_piece(
                piece, y, bundle, stop, K, tmp, opt, counters, info, fixed, h_abs
            )
            if h_abs != h_abs:
                return gk
            t = t_new
            continue
        for i in range(dim):  # first same as last
            K[0, i] = K[stages, i]
        t = t_new


def capture(t, y, before, row, segs, act, fpar, gains, ipar, mpar, opt, model, work):
    """Set the stuck slots that capture at row ``row``'s start ``t`` (in ``y``, in place).

    Each takes what its actuator delivered at ``t^-``, on row ``before``: with the
    control law's command there, or the held command if sampled
    (:meth:`mtnftc.simulation.engines.closed_loop.ClosedLoop.capture`).
    """
    q_old, q_new = int(segs[before, Seg.PHASE]), int(segs[row, Seg.PHASE])
    if q_old == q_new:
        return
    new, old = act[q_new], act[q_old]
    p = ipar[Ipar.P]
    due = False
    for j in range(p):
        due = due or new[j, Act.CAPTURE] >= 0.0
    if not due:
        return
    n, held, v0 = ipar[Ipar.N], -1, 0.0
    if opt[Opt.SAMPLE_TIME] > 0.0:
        held = held_start(ipar)
    else:
        mo, hd, K = work[0], work[1], work[2]
        sg = segment_scalars(segs, act, before)
        law = law_of(ipar)
        evaluate_model(t, y, n, law, sg, mpar, mo, model, False)
        chp, cls = controller_terms(t, y, sg)
        v0 = law_call(t, y, n, law, chp, cls, fpar, gains, mo, hd, K, 0)[2]
    base = int(segs[row, Seg.STUCK_AT])
    for j in range(p):
        slot = new[j, Act.CAPTURE]
        if slot >= 0.0:
            u = y[held + 1 + j] if held >= 0 else old[j, Act.RHO] * v0
            y[base + int(slot)] = delivered(u, old, j, t, y, base)


def integrate(
    y0, fpar, gains, ipar, segs, nseg, act, mpar, opt, A, B, C, E, E3, P, model, rec, work
):
    """Integrate one closed loop over its first ``nseg`` segments into the record ``rec``.

    ``rec = (step_buf, step_seg, out_buf, out_seg, counters, info)``, filled in place;
    ``work`` is :func:`work_arrays`.
    """
    counters, info = rec[4], rec[5]
    for k in range(counters.size):
        counters[k] = 0
    info[Info.T_END], info[Info.EVENT], info[Info.BAD_SIGNAL] = 0.0, math.nan, -1.0
    info[Info.SWITCH_T] = -math.inf
    counters[Counter.REGION] = ipar[Ipar.INITIAL_REGION]
    info[Info.INNER_STEP] = 0.0
    start_metrics(work[9])  # no sample taken yet
    y = y0.copy()
    gk = np.int64(0)  # next output-grid index (int64, see the note on literals)
    regions, rows = ipar[Ipar.REGIONS], ipar[Ipar.MODES]
    for s in range(nseg):
        t, end = segs[s * rows, Seg.START], segs[s * rows, Seg.END]
        if ipar[Ipar.STUCK] > 0 and s > 0:  # stuck faults take v_j(t^-)
            mode = ipar[Ipar.REGION_MODE + counters[Counter.REGION]] - 1 if regions > 0 else 0
            capture(
                t, y, (s - 1) * rows + mode, s * rows + mode, segs, act, fpar, gains, ipar,
                mpar, opt, model, work,
            )  # fmt: skip
        while True:  # the pieces of time segment s between state-dependent switches
            row = s
            if regions > 0:
                row = s * rows + ipar[Ipar.REGION_MODE + counters[Counter.REGION]] - 1
            free = info[Info.SWITCH_T] + opt[Opt.MIN_DWELL]
            stop, check = end, regions > 0
            if check and free > t:  # within the dwell time: no switch before `free`
                stop, check = min(free, end), False
            counters[Counter.SWITCHED] = 0
            gk = run_segment(
                y, row, t, stop, check, gk, segs, act, fpar, gains, ipar, mpar, opt, A, B, C,
                E, E3, P, model, rec, work,
            )  # fmt: skip
            if counters[Counter.STATUS] != Status.COMPLETED:
                return
            if counters[Counter.SWITCHED] == 1:
                t = info[Info.SWITCH_T]
            elif stop < end:  # the dwell time ended: a region left meanwhile switches now
                t = stop
                mo, sg = work[0], segment_scalars(segs, act, row)
                evaluate_regions(t, y, sg, mpar, mo, model)
                region, hyst = counters[Counter.REGION], opt[Opt.HYSTERESIS]
                if stay_of(mo, ipar[Ipar.N], region, regions, hyst)[0] > 0.0:
                    continue
                counters[Counter.NEXT_REGION] = next_region(
                    mo, ipar[Ipar.N], region, regions, hyst
                )
                info[Info.SWITCH_T] = t
            else:
                break
            counters[Counter.SWITCHES] += 1
            if counters[Counter.SWITCHES] > ipar[Ipar.MAX_SWITCHES]:
                set_status(counters, Status.ZENO)
                info[Info.EVENT] = t
                return
            counters[Counter.REGION] = counters[Counter.NEXT_REGION]


def fold_outputs(rec, fpar, gains, ipar, segs, act, mpar, opt, windows, model, work, buf, metrics):
    """Fold a stored run into ``metrics``: ``metrics.fold_run``'s rules, in its order.

    At each output point the signals ``(gamma, margin, u, v)`` of its segment and the
    PPC's inner ratios ``e_i / rho_i`` (no rows for the other controllers), folded there
    (``buf``: ``(p, 1)`` arrays for ``u`` and ``v``, an ``(m, 1)`` one for the ratios);
    then at each stored step its funnel margin (recorded with the step, ``record_step``)
    and the inner ratios there; then a sampled run's commands from its samples
    (``work[9]``, ``metrics.end_held``). Sampled, ``u`` is the held command at the
    state's end (not the law at the point). A failure at an inner funnel's edge (the
    last step's) goes into ``info[INNER_STEP]``. Each metric's entries are folded in
    ``fold_run``'s order, so the bits are its.
    """
    step_buf, step_seg, out_buf, out_seg, counters, info, step_mg = bare_record(rec)
    fpar, gains, ipar, segs, act = bare(fpar), bare(gains), bare(ipar), bare(segs), bare(act)
    mpar, opt, windows, metrics = bare(mpar), bare(opt), bare(windows), bare(metrics)
    mo, hd, scratch, held = bare(work[0]), bare(work[1]), bare(work[4]), bare(work[9])
    u, v, ratios = bare(buf[0]), bare(buf[1]), bare(buf[2])
    n, p, m = ipar[Ipar.N], ipar[Ipar.P], ratios.shape[0]
    law = law_of(ipar)
    sampled = opt[Opt.SAMPLE_TIME] > 0.0
    h = held_start(ipar)  # the held entries' start in y (sampled)
    folded = n + estimates_of(ipar)  # x and the controller's estimates
    settle, t_end = opt[Opt.SETTLE_TIME], info[Info.T_END]
    start_metrics(metrics)
    offset = Metric.COUNT + 2 * p  # the inner funnels' n - 1 minima, then windows
    for i in range(n - 1):
        metrics[offset + i] = math.inf
    for k in range(counters[Counter.OUT]):
        s = out_seg[k]
        sg = segment_scalars(segs, act, s)
        t, y = out_buf[k, 0], out_buf[k, 1:]
        evaluate_model(t, y, n, law, sg, mpar, mo, model, False)
        chp, cls = controller_terms(t, y, sg)
        g, lam, v0 = control_law(t, y, n, law, chp, cls, fpar, gains, mo, hd, scratch, 0)
        base = int(segs[s, Seg.STUCK_AT])
        for j in range(p):
            u[j, 0] = y[h + 1 + j] if sampled else sg[10][j, Act.RHO] * v0  # (6)
            v[j, 0] = delivered(u[j, 0], sg[10], j, t, y, base)  # (5), clipped if it saturates
        states = out_buf[k : k + 1, 1 : 1 + folded].T
        fold_point(t, g, margin_of(lam, fpar), u, v, states, 0, n, settle, windows, t_end, metrics)
        if m > 0:
            ppc_ratios(t, y, n, fpar, gains, mo, ratios, 0)
            fold_inner(ratios, np.int64(0), offset, metrics)
    nsteps = counters[Counter.STORED]
    for k in range(nsteps):  # the margins' and the inner minima's slots are apart
        fold_margin(step_mg[k], metrics)
        if m > 0:
            t = step_buf[k, 0]
            sg = segment_scalars(segs, act, step_seg[k])
            evaluate_model(t, step_buf[k, 1:], n, law, sg, mpar, mo, model, False)
            ppc_ratios(t, step_buf[k, 1:], n, fpar, gains, mo, ratios, 0)
            fold_inner(ratios, np.int64(0), offset, metrics)
            if k == nsteps - 1:  # a failure at an inner funnel's edge (the last step's)
                for code in INNER_EDGE_CODES:
                    if counters[Counter.STATUS] == code:
                        info[Info.INNER_STEP] = inner_edge(ratios, 0)
    end_held(held, p, t_end, metrics)


def run_metrics(fpar, gains, ipar, segs, act, mpar, opt, windows, model, rec, work, metrics):
    """Fold a stored run into ``metrics`` with the one rule set (``fold_outputs``)."""
    p, n = ipar[Ipar.P], ipar[Ipar.N]
    m = n - 1 if ipar[Ipar.CONTROLLER] == 1 else 0  # the PPC's inner funnels
    buf = (np.empty((p, 1)), np.empty((p, 1)), np.empty((m, 1)))
    fold_outputs(rec, fpar, gains, ipar, segs, act, mpar, opt, windows, model, work, buf, metrics)


def new_record(steps, outs, dim, counters, info):
    """Return a record tuple with buffers for ``steps`` accepted steps and ``outs`` points.

    ``(step_buf, step_seg, out_buf, out_seg, counters, info, step_mg)``: ``step_mg`` holds
    the funnel margin at each stored step.
    """
    return (
        np.empty((steps, dim + 1)),
        np.empty(steps, np.int64),
        np.empty((outs, dim + 1)),
        np.empty(outs, np.int64),
        counters,
        info,
        np.empty(steps),
    )


def run_one(
    y0,
    fpar,
    gains,
    ipar,
    segs,
    nseg,
    act,
    mpar,
    opt,
    windows,
    A,
    B,
    C,
    E,
    E3,
    P,
    model,
    counters,
    info,
    metrics,
    steps,
):
    """Integrate one run, growing the step buffer until it fits, then fold its metrics.

    Returns the record ``(step_buf, step_seg, out_buf, out_seg, counters, info)``.
    ``steps`` is the first size of the step buffer.
    """
    dim = y0.size
    # grid + both ends of each piece (and of the first pieces between switches)
    outs = int(opt[Opt.GRID_COUNT]) + 2 * nseg + 4
    if ipar[Ipar.REGIONS] > 0:
        outs += 2 * min(ipar[Ipar.MAX_SWITCHES], 1024)
    max_steps = int(opt[Opt.MAX_STEPS])
    if opt[Opt.SAMPLE_TIME] > 0.0:  # at least one step per sample: no run repeated for that
        steps = max(steps, int(1.25 * opt[Opt.T_FINAL] / opt[Opt.SAMPLE_TIME]) + nseg + 2)
    steps = min(max_steps + 1, steps)
    work = work_arrays(ipar, opt, A, dim)
    while True:
        rec = new_record(steps, outs, dim, counters, info)
        work[8][0] = -1  # no sample taken yet
        integrate(
            y0, fpar, gains, ipar, segs, nseg, act, mpar, opt, A, B, C, E, E3, P, model, rec, work
        )
        if counters[Counter.STATUS] != Status.FULL:
            break
        if counters[Counter.OUT] >= outs:  # the output buffer filled (many switches)
            outs *= 4
        else:
            steps = min(max_steps + 2, 4 * steps)
    run_metrics(fpar, gains, ipar, segs, act, mpar, opt, windows, model, rec, work, metrics)
    return rec[:6]


def run_many(
    y0s,
    fpars,
    gainss,
    ipars,
    segss,
    nsegs,
    acts,
    mpars,
    opts,
    windowss,
    A,
    B,
    C,
    E,
    E3,
    P,
    model,
    counters,
    infos,
    metrics,
):
    """Run every variant (rows of the arrays) in parallel over the cores; metrics only.

    ``y0s`` is padded to the longest closed-loop state (controllers of other kinds in
    one batch): variant ``v``'s is ``state_size`` long.
    """
    for v in prange(y0s.shape[0]):
        run_one(
            y0s[v, : state_size(ipars[v], opts[v])],
            fpars[v],
            gainss[v],
            ipars[v],
            segss[v],
            nsegs[v],
            acts[v],
            mpars[v],
            opts[v],
            windowss[v],
            A,
            B,
            C,
            E,
            E3,
            P,
            model,
            counters[v],
            infos[v],
            metrics[v],
            np.int64(BUFFER_STEPS),
        )


def rhs_at(t, y, fpar, gains, ipar, segs, act, s, mpar, model, dy):
    """Write the closed-loop right-hand side on segment ``s`` at ``(t, y)`` into ``dy[0]``.

    The continuous-time law with the plain drive (8): no saturation, no sampling.
    """
    n = ipar[Ipar.N]
    mo, hd = new_output(n, ipar[Ipar.REGIONS]), np.empty(ipar[Ipar.ORDER] + 1)
    sg = segment_scalars(segs, act, s)
    rhs_call(t, y, dy, np.int64(0), n, law_of(ipar), sg, fpar, gains, mpar, mo, hd, model)


def rhs_loop(count, t, y, fpar, gains, ipar, segs, act, s, mpar, model, dy):
    """Evaluate the right-hand side ``count`` times at times ``t + 1e-9 k`` (for timing).

    Returns the sum of the first derivatives, so that no evaluation can be left out.
    The arrays are used through views without reference counts (``bare``), as the
    integrator's step loop uses them, so that the cost is the one a step pays.
    """
    n = ipar[Ipar.N]
    mo = new_output(n, ipar[Ipar.REGIONS])
    hd = np.empty(ipar[Ipar.ORDER] + 1)
    y, fpar, gains, ipar, dy = bare(y), bare(fpar), bare(gains), bare(ipar), bare(dy)
    segs, act, mpar, mo_, hd_ = bare(segs), bare(act), bare(mpar), bare(mo), bare(hd)
    law, sg = law_of(ipar), segment_scalars(segs, act, s)
    total = 0.0
    for k in range(count):
        closed_loop_rhs(t + 1e-9 * k, y, dy, 0, n, law, sg, fpar, gains, mpar, mo_, hd_, model)
        total += dy[0, 0]
    return total
