"""Template of the compiled closed loop and its integrators (numba nopython code).

This file is not used as it stands. :mod:`mtnftc.engines._codegen_kernel` copies it
into a cache module, replacing the block between the ``generated`` markers with the
scenario's own plant, external-fault and reference functions, and jits every
function listed in :data:`JIT_FUNCTIONS` (and :func:`run_many` with ``parallel``).
Everything here is plain scalar Python that numba compiles; the numbers of a run
(gains, funnel, fault phases, switching, tolerances) come in as arrays, so a new
set of numbers never recompiles.

Layouts (the Python side lives in :mod:`mtnftc.engines._packing`):

``fpar``  ``xi_0, xi_inf, a, s_min, s_max, q_m, c_F, Lambda_F, ln(s_min/s_max)/2, mu[n],
          c[n], Lambda[n]``
``ipar``  ``basis kind (0 pure, 1 full), order m, MTN on states (1) or errors (0),
          reference appended (1/0)``
``seg``   one row per segment: ``start, end, mode, external, h', locked sum,
          controller h', controller locked sum`` (:class:`~mtnftc.closed_loop.Segment`)
``opt``   ``rtol, atol, max_step, max_steps, divergence_bound, method, dt,
          grid count, t_final, settle time, sum rho_j^2``

The adaptive integrator is SciPy's RK45 re-done step for step (same Dormand-Prince
tableau, error norm, initial-step rule, step-size controller, minimum step and
dense output), so tolerances mean the same thing in both engines; the per-run
driver :func:`run_one` mirrors :mod:`mtnftc.engines.reference` (restart at every
segment, checks after each accepted step, funnel event located by Brent's method
on the dense output).
"""

import math

import numpy as np
from numba import prange

# --- generated: begin (replaced by the scenario's own functions) ---


def plant_rhs(mode, x, inp, out, row):
    """Fill ``out[row, i] = h_{i,k} x_{i+1} + l_{i,k}`` (i < n-1) and ``inp + l_{n,k}``."""
    raise NotImplementedError


def external_term(x):
    """Return ``E(x)`` (0 when the scenario has no external fault)."""
    raise NotImplementedError


def reference_value(t):
    """Return ``y_d(t)``."""
    raise NotImplementedError


def reference_terms(t, out):
    """Fill ``out[k] = y_d^(k)(t)`` for ``k = 0..n``."""
    raise NotImplementedError


# --- generated: end ---

FUNNEL_EVENT_MARGIN = 1e-9  # keep equal to engines._trajectory.FUNNEL_EVENT_MARGIN
STALL_MARGIN = 1e-6  # the reference engine's "could not go on inside the funnel" margin

# Status codes handed back to Python (see engines._packing.STATUS_CODES).
ST_COMPLETED, ST_FUNNEL, ST_NONFINITE, ST_BOUND = 0, 1, 2, 3
ST_MAX_STEPS, ST_TOO_SMALL, ST_FUNNEL_STALL, ST_FULL = 4, 5, 6, 7
# Methods.
M_DOPRI5, M_DOPRI5_FIXED, M_RK4_FIXED = 0, 1, 2

# counters[] and info[] slots.
C_STATUS, C_STEPS, C_REJECTED, C_RHS, C_OUT, C_STORED = 0, 1, 2, 3, 4, 5
I_T_END, I_EVENT = 0, 1
# metrics[] slots (accumulators; batch.py turns them into metrics.py's numbers).
K_MIN_MARGIN, K_NONFINITE, K_SETTLED, K_SUM_G2, K_MAX_G, K_MAX_V0 = 0, 1, 2, 3, 4, 5
K_ENERGY, K_PREV_T, K_PREV_U2, K_MAX_X, K_MAX_B, K_POINTS = 6, 7, 8, 9, 10, 11
N_METRICS = 12

# Dormand-Prince 5(4), exactly SciPy's RK45 (checked by tests/test_integrator.py).
RK_C = np.array([0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0])
RK_A = np.array(
    [
        [0.0, 0.0, 0.0, 0.0, 0.0],
        [1 / 5, 0.0, 0.0, 0.0, 0.0],
        [3 / 40, 9 / 40, 0.0, 0.0, 0.0],
        [44 / 45, -56 / 15, 32 / 9, 0.0, 0.0],
        [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729, 0.0],
        [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656],
    ]
)
RK_B = np.array([35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84])
RK_E = np.array([-71 / 57600, 0.0, 71 / 16695, -71 / 1920, 17253 / 339200, -22 / 525, 1 / 40])
RK_P = np.array(
    [
        [1.0, -8048581381 / 2820520608, 8663915743 / 2820520608, -12715105075 / 11282082432],
        [0.0, 0.0, 0.0, 0.0],
        [
            0.0,
            131558114200 / 32700410799,
            -68118460800 / 10900136933,
            87487479700 / 32700410799,
        ],
        [0.0, -1754552775 / 470086768, 14199869525 / 1410260304, -10690763975 / 1880347072],
        [
            0.0,
            127303824393 / 49829197408,
            -318862633887 / 49829197408,
            701980252875 / 199316789632,
        ],
        [0.0, -282668133 / 205662961, 2019193451 / 616988883, -1453857185 / 822651844],
        [0.0, 40617522 / 29380423, -110615467 / 29380423, 69997945 / 29380423],
    ]
)
SAFETY, MIN_FACTOR, MAX_FACTOR, ERROR_EXPONENT = 0.9, 0.2, 10.0, -1.0 / 5.0


def py_max(a, b):
    """Python's ``max(a, b)``: keeps ``a`` unless ``b > a`` (NaN-wise too)."""
    return b if b > a else a


def py_min(a, b):
    """Python's ``min(a, b)``: keeps ``a`` unless ``b < a``."""
    return b if b < a else a


def sticky_max(m, v):
    """Return the running maximum, which stays NaN once it has seen a NaN (like ``np.max``)."""
    if m != m:
        return m
    return v if (v > m or v != v) else m


# ----------------------------------------------------------------------------- funnel


def funnel_margin(gamma, t, fpar):
    """Distance to the nearer funnel edge over the width; -1 where not finite."""
    xi = (fpar[0] - fpar[1]) * math.exp(-fpar[2] * t) + fpar[1]
    lam = gamma / xi
    s_min, s_max = fpar[3], fpar[4]
    value = min(lam + s_min, s_max - lam) / (s_min + s_max)
    return value if math.isfinite(value) else -1.0


def margin_at(t, y, fpar):
    """Funnel margin of closed-loop state ``y`` at ``t``."""
    return funnel_margin(y[0] - reference_value(t), t, fpar)


# ------------------------------------------------------------------------ controller


def slots(n, order):
    """Return the offsets of ``hd``, ``betahat_i'`` and ``(betahat_F', v0, lambda)``.

    The flat work array holds the ``y_d`` derivatives from 0, then those. One flat
    array, not a tuple of arrays: handing tuples of arrays between numba functions
    costs reference counting on every call (~35 ns per control-law call).
    """
    o_hd = n + 1
    o_b = o_hd + order + 1
    return o_hd, o_b, o_b + n


def mtn_add(chi, order, kind, acc, w, o_hd):
    """Add input ``chi`` to the running ``S^T S`` of the MTN layer; return the new sum.

    ``pure``: ``S^T S = sum_inputs sum_{k=1..m} chi^(2k)``, additive over inputs.
    ``full``: ``S^T S = sum_{d=1..m} h_d(chi_1^2, ..)``, the complete homogeneous
    symmetric polynomials, updated one input at a time in ``hd = w[o_hd:]`` (``hd[0] = 1``).
    """
    c2 = chi * chi
    if kind == 0:
        power = 1.0
        for _ in range(order):
            power *= c2
            acc += power
        return acc
    total = 0.0
    for d in range(1, order + 1):
        w[o_hd + d] += c2 * w[o_hd + d - 1]
        total += w[o_hd + d]
    return total


def control_law(t, y, n, chp, cls, fpar, ipar, w):
    """Evaluate the control law (14), (20)-(46) and the adaptive laws (48), (49).

    The work array ``w`` (see :func:`slots`) receives the ``betahat_i'`` and
    ``betahat_F'``, ``v0`` and ``lambda = gamma / xi``; returns ``gamma``. ``z_i`` and
    ``S_i^T S_i`` stay scalars: each step needs only its own, and the MTN sum grows
    input by input.
    """
    kind, order, on_states, with_ref = ipar[0], ipar[1], ipar[2], ipar[3]
    o_hd, o_b, o_out = slots(n, order)
    if with_ref:
        reference_terms(t, w)  # y_d^(k) into w[k]
        y_d = w[0]
    else:
        y_d = reference_value(t)
    gamma = y[0] - y_d
    xi = (fpar[0] - fpar[1]) * math.exp(-fpar[2] * t) + fpar[1]
    lam = gamma / xi
    s_min, s_max = fpar[3], fpar[4]
    # Written as in controller.py, operation for operation: both engines then round
    # alike and take the same steps.
    zeta = 0.5 * math.log((lam + s_min) / (s_max - lam))  # (11)
    eta = 0.5 / xi * (1.0 / (lam + s_min) + 1.0 / (s_max - lam))  # (12)
    z = zeta - fpar[8]  # (14), fpar[8] = ln(s_min/s_max) / 2
    if kind == 1:
        w[o_hd] = 1.0
        for d in range(1, order + 1):
            w[o_hd + d] = 0.0
    acc = 0.0
    if with_ref:
        acc = mtn_add(y_d, order, kind, acc, w, o_hd)
    v_n = 0.0
    for i in range(n):
        acc = mtn_add(y[i] if on_states else z, order, kind, acc, w, o_hd)
        if with_ref:
            acc = mtn_add(w[i + 1], order, kind, acc, w, o_hd)
        c = fpar[9 + n + i]
        g = fpar[9 + i] * z + z * y[n + i] * acc / (2.0 * c * c)
        w[o_b + i] = -fpar[9 + 2 * n + i] * y[n + i] + z * z * acc / (2.0 * c * c)  # (49)
        if i == n - 1:
            v_n = -(g + cls) / chp  # (45)
        else:
            alpha = -g / (fpar[5] * eta) if i == 0 else -g / fpar[5]  # (20), (28), (36)
            z = y[i + 1] - alpha  # (14)
    c_f, b_f = fpar[6], y[2 * n]
    v_f = -(z + z * b_f * acc / (c_f * c_f)) / (2.0 * chp)  # (46)
    w[o_out] = -fpar[7] * b_f + z * z * acc / (2.0 * c_f * c_f)  # (48)
    w[o_out + 1] = v_n + v_f
    w[o_out + 2] = lam
    return gamma


def rhs_row(t, y, n, seg, fpar, ipar, w, out, row):
    """Closed-loop right-hand side on segment row ``seg`` into ``out[row]``, (1), (48), (49).

    A row index rather than a row view: every view is a reference-counted array.
    """
    control_law(t, y, n, seg[6], seg[7], fpar, ipar, w)
    _, o_b, o_out = slots(n, ipar[1])
    # sum_j hbar_j v_j = h' v0 + locked sum, (8); then K(t - T) E(x), (1).
    plant_rhs(int(seg[2]), y, seg[4] * w[o_out + 1] + seg[5], out, row)
    if seg[3] != 0.0:
        out[row, n - 1] += external_term(y)
    for i in range(n):
        out[row, n + i] = w[o_b + i]
    out[row, 2 * n] = w[o_out]


stage_rhs = rhs_row  # jit_all makes this an inlined copy, for the integrator's stages


def rhs(t, y, n, seg, fpar, ipar, w, dy):
    """Closed-loop right-hand side into the vector ``dy`` (off the hot path)."""
    rhs_row(t, y, n, seg, fpar, ipar, w, dy.reshape((1, dy.size)), 0)


def new_workspace(n, order):
    """Return the flat work array of the control law (no allocation per call)."""
    return np.zeros(slots(n, order)[2] + 3)


# ----------------------------------------------------------------------- integrators


def rms_norm(v):
    """SciPy's ``norm``: the root-mean-square of ``v``."""
    total = 0.0
    for i in range(v.size):
        total += v[i] * v[i]
    return math.sqrt(total) / math.sqrt(v.size)


def initial_step(t0, y0, f0, t_bound, ctx, tmp, f1):
    """SciPy's ``select_initial_step`` for an order-4 error estimator."""
    n, seg, fpar, ipar, ws, opt = ctx
    rtol, atol, max_step = opt[0], opt[1], opt[2]
    dim = y0.size
    length = abs(t_bound - t0)
    scale = np.empty(dim)
    for i in range(dim):
        scale[i] = atol + abs(y0[i]) * rtol
        tmp[i] = y0[i] / scale[i]
    d0 = rms_norm(tmp)
    for i in range(dim):
        tmp[i] = f0[i] / scale[i]
    d1 = rms_norm(tmp)
    h0 = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
    h0 = py_min(h0, length)
    for i in range(dim):
        tmp[i] = y0[i] + h0 * f0[i]
    rhs(t0 + h0, tmp, n, seg, fpar, ipar, ws, f1)
    for i in range(dim):
        tmp[i] = (f1[i] - f0[i]) / scale[i]
    d2 = rms_norm(tmp) / h0
    if d1 <= 1e-15 and d2 <= 1e-15:
        h1 = py_max(1e-6, h0 * 1e-3)
    else:
        h1 = (0.01 / py_max(d1, d2)) ** (1.0 / 5.0)
    return py_min(py_min(py_min(100 * h0, h1), length), max_step)


def dopri_stages(t, y, h, n, seg, fpar, ipar, ws, K, tmp, y_new):
    """One Dormand-Prince step from ``(t, y)`` with ``K[0] = f(t, y)``: 6 evaluations.

    ``stage_rhs`` is :func:`rhs_row` inlined (see :func:`jit_all`): a call passing seven
    arrays costs more than a cheap right-hand side; inlined, LLVM keeps them in registers.
    """
    dim = y.size
    for s in range(1, 6):
        for i in range(dim):
            acc = 0.0
            for j in range(s):
                acc += K[j, i] * RK_A[s, j]
            tmp[i] = y[i] + acc * h
        stage_rhs(t + RK_C[s] * h, tmp, n, seg, fpar, ipar, ws, K, s)
    for i in range(dim):
        acc = 0.0
        for j in range(6):
            acc += K[j, i] * RK_B[j]
        y_new[i] = y[i] + h * acc
    stage_rhs(t + h, y_new, n, seg, fpar, ipar, ws, K, 6)


def dopri_error(y, y_new, h, K, rtol, atol, tmp):
    """SciPy's error norm of the embedded 4th-order estimate."""
    for i in range(y.size):
        acc = 0.0
        for j in range(7):
            acc += K[j, i] * RK_E[j]
        scale = atol + max(abs(y[i]), abs(y_new[i])) * rtol
        tmp[i] = acc * h / scale
    return rms_norm(tmp)


def dopri_dense(K, Q):
    """``Q = K^T P``: coefficients of SciPy's 4th-order interpolant.

    The terms of ``P``'s zeros (row 1, column 0 below the first row) are left out:
    they add exact zeros, as ``K[1..5]`` are finite whenever the step's ``y_new`` is
    (this is called only then). ``K[6]`` (taken at ``y_new``) may not be, so its zero
    term stays. The sums run in the order of the full product; the results are the same.
    """
    for i in range(Q.shape[0]):
        k0, k2, k3, k4, k5, k6 = K[0, i], K[2, i], K[3, i], K[4, i], K[5, i], K[6, i]
        Q[i, 0] = 0.0 + k0 + k6 * 0.0
        for k in range(1, 4):
            Q[i, k] = (
                0.0
                + k0 * RK_P[0, k]
                + k2 * RK_P[2, k]
                + k3 * RK_P[3, k]
                + k4 * RK_P[4, k]
                + k5 * RK_P[5, k]
                + k6 * RK_P[6, k]
            )


def rk4_step(t, y, h, n, seg, fpar, ipar, ws, K, tmp, y_new):
    """Classic RK4 from ``(t, y)`` with ``K[0] = f(t, y)``; ``K[6] = f(t + h, y_new)``."""
    dim = y.size
    for i in range(dim):
        tmp[i] = y[i] + 0.5 * h * K[0, i]
    rhs_row(t + 0.5 * h, tmp, n, seg, fpar, ipar, ws, K, 1)
    for i in range(dim):
        tmp[i] = y[i] + 0.5 * h * K[1, i]
    rhs_row(t + 0.5 * h, tmp, n, seg, fpar, ipar, ws, K, 2)
    for i in range(dim):
        tmp[i] = y[i] + h * K[2, i]
    rhs_row(t + h, tmp, n, seg, fpar, ipar, ws, K, 3)
    for i in range(dim):
        y_new[i] = y[i] + h / 6.0 * (K[0, i] + 2.0 * K[1, i] + 2.0 * K[2, i] + K[3, i])
    rhs_row(t + h, y_new, n, seg, fpar, ipar, ws, K, 6)


def hermite_dense(y, y_new, h, K, Q):
    """Cubic Hermite coefficients in SciPy's form ``y + h sum_k Q[:, k] x^(k+1)``."""
    for i in range(y.size):
        f0, f1, dy = K[0, i], K[6, i], (y_new[i] - y[i]) / h
        Q[i, 0] = f0
        Q[i, 1] = 3.0 * dy - 2.0 * f0 - f1
        Q[i, 2] = f0 + f1 - 2.0 * dy
        Q[i, 3] = 0.0


def dense_eval(tt, t_old, h, y_old, Q, out):
    """Evaluate the step's interpolant at ``tt`` into ``out``."""
    x = (tt - t_old) / h
    x2 = x * x
    x3 = x2 * x
    x4 = x3 * x
    for i in range(y_old.size):
        out[i] = y_old[i] + h * (Q[i, 0] * x + Q[i, 1] * x2 + Q[i, 2] * x3 + Q[i, 3] * x4)


def event_value(tt, t_old, h, y_old, Q, fpar, tmp):
    """Funnel margin minus the event threshold on the dense output."""
    dense_eval(tt, t_old, h, y_old, Q, tmp)
    return margin_at(tt, tmp, fpar) - FUNNEL_EVENT_MARGIN


def locate_event(t_old, t_new, y_old, Q, fpar, tmp):
    """Where the margin reaches the threshold inside the step: SciPy's ``brentq``."""
    h = t_new - t_old
    xtol, rtol = 1e-14, 4 * 2.220446049250313e-16
    xpre, xcur = t_old, t_new
    fpre = event_value(xpre, t_old, h, y_old, Q, fpar, tmp)
    if fpre <= 0.0:
        return t_old
    fcur = event_value(xcur, t_old, h, y_old, Q, fpar, tmp)
    if fcur >= 0.0:  # the interpolant ends a hair above the threshold: the step's end
        return t_new
    xblk, fblk, spre, scur = 0.0, 0.0, 0.0, 0.0
    for _ in range(100):
        if fpre != 0.0 and fcur != 0.0 and (fpre < 0.0) != (fcur < 0.0):
            xblk, fblk = xpre, fpre
            spre = scur = xcur - xpre
        if abs(fblk) < abs(fcur):
            xpre, xcur, xblk = xcur, xblk, xcur
            fpre, fcur, fblk = fcur, fblk, fcur
        delta = (xtol + rtol * abs(xcur)) / 2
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
        fcur = event_value(xcur, t_old, h, y_old, Q, fpar, tmp)
    return xcur


# ------------------------------------------------------------------------- recording
# A run's record is the tuple ``rec = (step_buf, step_seg, out_buf, out_seg, counters,
# info, metrics)``. Accepted steps and output points always go to the buffers; a batch
# folds them into ``metrics`` afterwards (fold_metrics). Folding on the fly would put a
# call taking the whole context on the hot path, which costs ~100 ns a point even when
# not taken (numba's reference counting of the arrays in the tuples).


def set_status(counters, code):
    """Record how the run ended; the first reason (or a full buffer) wins."""
    if counters[C_STATUS] == ST_COMPLETED:
        counters[C_STATUS] = code


def grid_time(k, opt):
    """Point ``k`` of the output grid ``np.linspace(0, t_final, count + 1)``."""
    count, t_final = int(opt[7]), opt[8]
    if k >= count:
        return t_final
    return k * (t_final / count)


def emit_point(tt, y, s, out_buf, out_seg, counters, info):
    """Store one output point (a piece's start, a grid point, a segment end, the event)."""
    k = counters[C_OUT]
    if k >= out_buf.shape[0]:
        counters[C_STATUS] = ST_FULL
        return
    out_buf[k, 0] = tt
    for i in range(y.size):
        out_buf[k, 1 + i] = y[i]
    out_seg[k] = s
    counters[C_OUT] = k + 1
    info[I_T_END] = tt


def fold_point(tt, y, ctx, metrics):
    """Fold one output point into the batch metrics (metrics.py's definitions)."""
    n, seg, fpar, ipar, ws, opt = ctx
    gamma = control_law(tt, y, n, seg[6], seg[7], fpar, ipar, ws)
    v0 = ws[slots(n, ipar[1])[2] + 1]
    fold_margin(funnel_margin_raw(gamma, tt, fpar), metrics)
    if tt >= opt[9]:
        metrics[K_SETTLED] += 1.0
        metrics[K_SUM_G2] += gamma * gamma
        metrics[K_MAX_G] = sticky_max(metrics[K_MAX_G], abs(gamma))
    metrics[K_MAX_V0] = sticky_max(metrics[K_MAX_V0], abs(v0))
    u2 = v0 * v0 * opt[10]  # sum_j u_j^2 with u_j = rho_j v0
    if metrics[K_POINTS] > 0:
        metrics[K_ENERGY] += 0.5 * (u2 + metrics[K_PREV_U2]) * (tt - metrics[K_PREV_T])
    metrics[K_PREV_U2] = u2
    metrics[K_POINTS] += 1.0
    for i in range(n):
        metrics[K_MAX_X] = sticky_max(metrics[K_MAX_X], abs(y[i]))
    for i in range(n, 2 * n + 1):
        metrics[K_MAX_B] = sticky_max(metrics[K_MAX_B], y[i])


def funnel_margin_raw(gamma, t, fpar):
    """Funnel margin as metrics.py sees it (NaN stays NaN)."""
    xi = (fpar[0] - fpar[1]) * math.exp(-fpar[2] * t) + fpar[1]
    lam = gamma / xi
    if lam != lam:
        return math.nan
    return min(lam + fpar[3], fpar[4] - lam) / (fpar[3] + fpar[4])


def fold_margin(value, metrics):
    """Fold one funnel margin into the running minimum (and the non-finite flag)."""
    if not math.isfinite(value):
        metrics[K_NONFINITE] = 1.0
    elif value < metrics[K_MIN_MARGIN]:
        metrics[K_MIN_MARGIN] = value


def record_step(tt, y, s, step_buf, step_seg, counters):
    """Store one accepted step (or the located event)."""
    k = counters[C_STORED]
    if k >= step_buf.shape[0]:
        counters[C_STATUS] = ST_FULL
        return
    step_buf[k, 0] = tt
    for i in range(y.size):
        step_buf[k, 1 + i] = y[i]
    step_seg[k] = s
    counters[C_STORED] = k + 1


# ---------------------------------------------------------------------------- driver


def run_one(y0, fpar, ipar, segs, nseg, opt, rec):
    """Integrate one closed loop over every segment, as the reference engine does.

    Parameters are the arrays described in the module docstring and the record
    tuple ``rec``, filled in place. If a buffer is too small the status is
    ``ST_FULL`` and the caller runs again with larger buffers.
    """
    counters, info = rec[4], rec[5]
    n = (y0.size - 1) // 2
    ws = new_workspace(n, ipar[1])
    counters[:] = 0
    info[I_T_END], info[I_EVENT] = 0.0, math.nan
    y = y0.copy()
    gk = 0  # next output-grid index
    count = int(opt[7])
    for s in range(nseg):
        ctx = (n, segs[s], fpar, ipar, ws, opt)
        emit_point(segs[s, 0], y, s, rec[2], rec[3], counters, info)
        while gk <= count and grid_time(gk, opt) <= segs[s, 0]:
            gk += 1
        gk = run_segment(y, s, ctx, gk, rec)
        if counters[C_STATUS] != ST_COMPLETED:
            break


def emit_grid(t_old, t_new, gk, y_old, Q, tmp, s, end, opt, out_buf, out_seg, counters, info):
    """Output-grid points inside ``(t_old, t_new]`` and before the segment end ``end``."""
    count = int(opt[7])
    h = t_new - t_old if t_new > t_old else 1.0
    while gk <= count:
        tg = grid_time(gk, opt)
        if tg > t_new or tg >= end:
            break
        if tg > t_old:
            dense_eval(tg, t_old, h, y_old, Q, tmp)
            emit_point(tg, tmp, s, out_buf, out_seg, counters, info)
        gk += 1
    return gk


def adaptive_step(t, y, h_abs, n, seg, fpar, ipar, ws, opt, K, tmp, y_new, counters):
    """SciPy's ``RungeKutta._step_impl``: return ``(t_new, next h_abs)``, NaN if too small."""
    end = seg[1]
    rtol, atol, max_step = opt[0], opt[1], opt[2]
    min_step = 10 * abs(np.nextafter(t, math.inf) - t)
    if h_abs > max_step:
        h_abs = max_step
    elif h_abs < min_step:
        h_abs = min_step
    rejected = False
    while True:
        if h_abs < min_step:
            return math.nan, h_abs
        t_new = t + h_abs
        if t_new - end > 0:
            t_new = end
        h = t_new - t
        h_abs = abs(h)
        dopri_stages(t, y, h, n, seg, fpar, ipar, ws, K, tmp, y_new)
        counters[C_RHS] += 6
        err = dopri_error(y, y_new, h, K, rtol, atol, tmp)
        if err < 1:
            factor = MAX_FACTOR if err == 0 else min(MAX_FACTOR, SAFETY * err**ERROR_EXPONENT)
            if rejected:
                factor = min(1.0, factor)
            return t_new, h_abs * factor
        # A NaN error (a stage left the funnel) shrinks by MIN_FACTOR, as in SciPy.
        h_abs *= py_max(MIN_FACTOR, SAFETY * err**ERROR_EXPONENT)
        rejected = True
        counters[C_REJECTED] += 1


def fixed_steps(start, end, dt):
    """Return the number of equal steps of at most ``dt`` (up to rounding) over a segment."""
    return max(1, math.ceil((end - start) / dt - 1e-9))


def run_segment(y, s, ctx, gk, rec):
    """Integrate segment ``s`` from state ``y`` (updated in place); return the grid index."""
    n, seg, fpar, ipar, ws, opt = ctx
    # The buffers taken out of the tuple once: passing the tuple on, or taking arrays out
    # of it, per step or output point costs reference counting (~100 ns a point).
    step_buf, step_seg, out_buf, out_seg, counters, info = rec[:6]
    start, end, method, dim = seg[0], seg[1], int(opt[5]), y.size
    o_lam = slots(n, ipar[1])[2] + 2
    K, Q = np.empty((7, dim)), np.empty((dim, 4))
    tmp, y_new, y_old = np.empty(dim), np.empty(dim), np.empty(dim)
    rhs_row(start, y, n, seg, fpar, ipar, ws, K, 0)
    counters[C_RHS] += 1
    h_abs, n_fixed = 0.0, 0
    if method == M_DOPRI5:
        h_abs = initial_step(start, y, K[0], end, ctx, tmp, K[1])
        counters[C_RHS] += 1
    else:
        n_fixed = fixed_steps(start, end, opt[6])
    t, k_fixed = start, 0
    while True:
        if method == M_DOPRI5:
            t_new, h_abs = adaptive_step(
                t, y, h_abs, n, seg, fpar, ipar, ws, opt, K, tmp, y_new, counters
            )
            if t_new != t_new:
                stalled(t, y, fpar, counters, info)
                return gk
        else:
            k_fixed += 1
            t_new = end if k_fixed == n_fixed else start + k_fixed * ((end - start) / n_fixed)
            if method == M_RK4_FIXED:
                rk4_step(t, y, t_new - t, n, seg, fpar, ipar, ws, K, tmp, y_new)
                counters[C_RHS] += 4
            else:
                dopri_stages(t, y, t_new - t, n, seg, fpar, ipar, ws, K, tmp, y_new)
                counters[C_RHS] += 6
        counters[C_STEPS] += 1
        if not all_finite(y_new):
            set_status(counters, ST_NONFINITE)
            info[I_EVENT] = t_new
            return gk
        # The last evaluation was f(t_new, y_new): its lambda gives the margin there.
        event = lambda_margin(ws[o_lam], fpar) <= FUNNEL_EVENT_MARGIN
        if event or (gk <= int(opt[7]) and grid_time(gk, opt) <= t_new):
            dense(y, y_new, t_new - t, K, Q, method)  # only when something reads it
        copy_into(y_old, y)
        if event:
            return funnel_event(t, t_new, y, y_old, Q, tmp, s, ctx, gk, rec)
        gk = emit_grid(t, t_new, gk, y_old, Q, tmp, s, end, opt, out_buf, out_seg, counters, info)
        copy_into(y, y_new)
        record_step(t_new, y, s, step_buf, step_seg, counters)
        stop = limits(y, t_new, opt, counters, info)
        if stop or t_new - end >= 0:
            emit_point(t_new, y, s, out_buf, out_seg, counters, info)
            return gk
        if counters[C_STATUS] == ST_FULL:
            return gk
        for i in range(dim):  # first same as last
            K[0, i] = K[6, i]
        t = t_new


def dense(y, y_new, h, K, Q, method):
    """Fill the interpolant coefficients of the step just taken."""
    if method == M_RK4_FIXED:
        hermite_dense(y, y_new, h, K, Q)
    else:
        dopri_dense(K, Q)


def lambda_margin(lam, fpar):
    """Return the funnel margin for ``lambda = gamma / xi`` (-1 where not finite)."""
    value = min(lam + fpar[3], fpar[4] - lam) / (fpar[3] + fpar[4])
    return value if math.isfinite(value) else -1.0


def copy_into(dst, src):
    """``dst[:] = src`` without a slice view (each view is a reference-counted array)."""
    for i in range(src.size):
        dst[i] = src[i]


def all_finite(v):
    """Return True if every entry of ``v`` is finite."""
    for i in range(v.size):
        if not math.isfinite(v[i]):
            return False
    return True


def funnel_event(t, t_new, y, y_old, Q, tmp, s, ctx, gk, rec):
    """Locate, record and stop at the funnel event inside this step."""
    fpar, end, opt = ctx[2], ctx[1][1], ctx[5]
    step_buf, step_seg, out_buf, out_seg, counters, info = rec[:6]
    t_ev = locate_event(t, t_new, y_old, Q, fpar, tmp)
    gk = emit_grid(t, t_ev, gk, y_old, Q, tmp, s, end, opt, out_buf, out_seg, counters, info)
    dense_eval(t_ev, t, t_new - t, y_old, Q, y)
    emit_point(t_ev, y, s, out_buf, out_seg, counters, info)
    record_step(t_ev, y, s, step_buf, step_seg, counters)
    set_status(counters, ST_FUNNEL)
    info[I_EVENT] = t_ev
    return gk


def limits(y, t, opt, counters, info):
    """Apply the reference engine's divergence bound and max_steps checks."""
    peak = 0.0
    for i in range(y.size):
        peak = py_max(peak, abs(y[i]))
    if peak > opt[4]:
        set_status(counters, ST_BOUND)
    elif counters[C_STEPS] >= opt[3]:
        set_status(counters, ST_MAX_STEPS)
    else:
        return False
    info[I_EVENT] = t
    return True


def stalled(t, y, fpar, counters, info):
    """Step-size underflow at ``(t, y)``, the last accepted state: funnel edge or failure."""
    near = margin_at(t, y, fpar) < STALL_MARGIN
    set_status(counters, ST_FUNNEL_STALL if near else ST_TOO_SMALL)
    info[I_EVENT] = t


def fold_metrics(y0, fpar, ipar, segs, opt, rec):
    """Fold a stored run into ``rec``'s metrics (metrics.py's definitions, streamed)."""
    step_buf, out_buf, out_seg, counters, metrics = rec[0], rec[2], rec[3], rec[4], rec[6]
    n = (y0.size - 1) // 2
    ws = new_workspace(n, ipar[1])
    metrics[:] = 0.0
    metrics[K_MIN_MARGIN] = math.inf
    for k in range(counters[C_OUT]):
        ctx = (n, segs[out_seg[k]], fpar, ipar, ws, opt)
        fold_point(out_buf[k, 0], out_buf[k, 1:], ctx, metrics)
        metrics[K_PREV_T] = out_buf[k, 0]
    for k in range(counters[C_STORED]):
        tt = step_buf[k, 0]
        fold_margin(funnel_margin_raw(step_buf[k, 1] - reference_value(tt), tt, fpar), metrics)


def run_variant(y0, fpar, ipar, segs, nseg, opt, counters, info, metrics):
    """Run one batch variant: buffers grown until the run fits, then its metrics."""
    dim = y0.size
    steps = min(int(opt[3]) + 1, 16384)
    outs = int(opt[7]) + 2 * nseg + 4
    while True:
        rec = (
            np.empty((steps, dim + 1)),
            np.empty(steps, np.int64),
            np.empty((outs, dim + 1)),
            np.empty(outs, np.int64),
            counters,
            info,
            metrics,
        )
        run_one(y0, fpar, ipar, segs, nseg, opt, rec)
        if counters[C_STATUS] != ST_FULL:
            break
        steps = min(int(opt[3]) + 2, 4 * steps)
    fold_metrics(y0, fpar, ipar, segs, opt, rec)


def run_many(y0s, fpars, ipars, segss, nsegs, opts, counters, infos, metrics):
    """Run every variant (rows of the arrays) in parallel over the cores; metrics only."""
    for v in prange(y0s.shape[0]):
        run_variant(
            y0s[v],
            fpars[v],
            ipars[v],
            segss[v],
            nsegs[v],
            opts[v],
            counters[v],
            infos[v],
            metrics[v],
        )


JIT_FUNCTIONS = (
    "plant_rhs",
    "slots",
    "external_term",
    "reference_value",
    "reference_terms",
    "py_max",
    "py_min",
    "sticky_max",
    "funnel_margin",
    "margin_at",
    "mtn_add",
    "control_law",
    "rhs_row",
    "copy_into",
    "rhs",
    "new_workspace",
    "rms_norm",
    "initial_step",
    "dopri_stages",
    "dopri_error",
    "dopri_dense",
    "rk4_step",
    "hermite_dense",
    "dense_eval",
    "event_value",
    "locate_event",
    "set_status",
    "grid_time",
    "emit_point",
    "fold_point",
    "funnel_margin_raw",
    "fold_margin",
    "record_step",
    "run_one",
    "emit_grid",
    "adaptive_step",
    "fixed_steps",
    "run_segment",
    "all_finite",
    "funnel_event",
    "limits",
    "stalled",
    "dense",
    "lambda_margin",
    "fold_metrics",
    "run_variant",
)


# Small helpers inlined at numba's level (LLVM would inline them too, later and less surely),
# and the step itself (stages and step control) into run_segment: every call between jitted
# functions passes each array as seven values and reference-counts it. This doubles the
# compile time of a new structure (~15 s -> ~30 s) and takes ~10 % off a run.
INLINE = (
    "py_max",
    "py_min",
    "mtn_add",
    "lambda_margin",
    "set_status",
    "sticky_max",
    "slots",
    "plant_rhs",
    "reference_value",
    "control_law",
    "copy_into",
    "dopri_stages",
    "adaptive_step",
)


def jit_all(namespace, njit):
    """Replace each function of :data:`JIT_FUNCTIONS` in ``namespace`` by its jitted self."""
    options = {"cache": True, "error_model": "numpy", "nogil": True}
    # The integrator's stages call an inlined copy of rhs_row; everything else calls it.
    namespace["stage_rhs"] = njit(**options, inline="always")(namespace["rhs_row"])
    for name in JIT_FUNCTIONS:
        extra = {"inline": "always"} if name in INLINE else {}
        namespace[name] = njit(**options, **extra)(namespace[name])
    namespace["run_many"] = njit(parallel=True, **options)(namespace["run_many"])
