"""Hand-specialised numba kernels of the three built-in closed loops, and the benchmark.

What a numerical programmer would write for one closed loop that must run fast: one
``@njit`` function per scenario, its right-hand side written out by hand with its
numbers as literals (``paper-example-1``: 7 states, ``paper-example-2``: 5,
``demo-4state``: 9), fixed array sizes, and SciPy's RK45 with its coefficients as
literals (no tableau arrays, no stage loops, zero coefficients left out). Each kernel
does what the compiled engine's driver call does, step for step:

* SciPy's RK45: the initial step of ``select_initial_step``, the RMS error norm, the
  step controller (safety 0.9, factors 0.2 and 10, exponent -1/5), FSAL;
* a fresh start (``f(t0, y0)`` and a new initial step) at every segment boundary:
  switching instant, actuator-fault time, external-fault time;
* the state at every point of the 0.01 s output grid from the step's quartic
  interpolant (SciPy's ``RkDenseOutput``), and each segment's start and end;
* after every accepted step, a non-finite state, the funnel margin (the run would
  stop at the edge; the built-in runs never reach it, so the crossing is not
  located here) and the divergence bound;
* the run metrics of the driver (the same array,
  :class:`mtnftc.simulation.engines._layout.Metric`):
  the control law's ``gamma``, margin and commands at every output point and the
  funnel margin at every accepted step, folded as they come.

The plant terms are written in the order of operations of the generated model
(``x1*x1*x2`` where the model prints ``p*(x1*x1)*x2`` and so on), the control law in
the driver's, so that the kernels reproduce the engine bit for bit where they can.

The segments (when the mode, the fault phase or the external fault change) come
from the scenario data written out below; ``demo-4state``'s random switching
instants come from its seed (``RandomSwitching.segments``), as a user would draw them.

The kernels are compiled for the CPU of the process: run ``python
benchmarks/hand_kernels.py --cpu generic`` for numba's generic CPU, what the
engine's driver is compiled for.

Usage::

    python benchmarks/hand_kernels.py check              # agreement with the engine
    python benchmarks/hand_kernels.py bench --rounds 30  # hand kernel, driver, simulate()
"""

from __future__ import annotations

import argparse
import itertools
import math
import os
import statistics
import subprocess
import sys
import time

import numpy as np
from numba import njit

# Every helper is inlined into the kernel (numba's inline="always"): the fastest code,
# and 15-30 s of compilation per kernel. HAND_KERNELS_INLINE=never compiles in a third
# of that, to the same floating-point operations (for the tests, which check results).
INLINE = os.environ.get("HAND_KERNELS_INLINE", "always")
if INLINE not in ("always", "never"):
    raise ValueError(f"HAND_KERNELS_INLINE must be always or never, got {INLINE!r}")

# -- SciPy's RK45 (Dormand-Prince 5(4)), its coefficients as literals --------------------

C2, C3, C4, C5 = 1 / 5, 3 / 10, 4 / 5, 8 / 9
A21 = 1 / 5
A31, A32 = 3 / 40, 9 / 40
A41, A42, A43 = 44 / 45, -56 / 15, 32 / 9
A51, A52, A53, A54 = 19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729
A61, A62, A63, A64, A65 = 9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656
B1, B3, B4, B5, B6 = 35 / 384, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84
E1, E3, E4, E5, E6, E7 = -71 / 57600, 71 / 16695, -71 / 1920, 17253 / 339200, -22 / 525, 1 / 40
P11, P12, P13 = 1.0, -8048581381 / 2820520608, 8663915743 / 2820520608
P14 = -12715105075 / 11282082432
P32, P33, P34 = 131558114200 / 32700410799, -68118460800 / 10900136933, 87487479700 / 32700410799
P42, P43, P44 = -1754552775 / 470086768, 14199869525 / 1410260304, -10690763975 / 1880347072
P52, P53, P54 = (
    127303824393 / 49829197408,
    -318862633887 / 49829197408,
    701980252875 / 199316789632,
)
P62, P63, P64 = -282668133 / 205662961, 2019193451 / 616988883, -1453857185 / 822651844
P72, P73, P74 = 40617522 / 29380423, -110615467 / 29380423, 69997945 / 29380423

RTOL, ATOL = 1e-6, 1e-9
SAFETY, MIN_FACTOR, MAX_FACTOR, EXPONENT = 0.9, 0.2, 10.0, -1 / 5
MAX_STEPS, BOUND, EVENT_MARGIN = 500_000, 1e8, 1e-9
OUTPUT_DT = 0.01
FAULT_WINDOW = 10.0
SETTLE = float(np.log(1.0 / 0.01) / 1.0)  # xi - xi_inf down to 1 % (a = 1 in all three)

# How a run ended (as the driver's Status) and the metrics layout (the driver's Metric).
COMPLETED, FUNNEL, NONFINITE, BOUNDED, TOO_MANY, TOO_SMALL, NONFINITE_START = 0, 1, 2, 3, 4, 5, 7
(MIN_MARGIN, NONF, SETTLED, SUM_G2, MAX_G, ENERGY, PREV_T, PREV_U2, MAX_X, MAX_B, POINTS) = range(
    11
)
COUNT = 11
# counts[...]: status, accepted steps, rejected, evaluations, output points, stored steps
STATUS, STEPS, REJECTED, RHS, OUT, STORED = range(6)


@njit(inline=INLINE)
def py_max(a, b):
    return b if b > a else a


@njit(inline=INLINE)
def py_min(a, b):
    return b if b < a else a


@njit(inline=INLINE)
def spacing(t):
    """``np.nextafter(t, inf) - t`` for ``t >= 0``."""
    if t == 0.0:
        return 5e-324
    return math.ldexp(1.0, math.frexp(t)[1] - 53)


@njit(inline=INLINE)
def sticky_max(m, v):
    if m != m:
        return m
    return v if (v > m or v != v) else m


# -- paper-example-1: x1..x3, betahat_1..3, betahat_F (7 states), 2 actuators -------------

Z1_OFFSET = float(0.5 * np.log(0.8 / 1.0))  # (14): ln(s_min / s_max) / 2, as Funnel.z_offset


@njit(inline=INLINE)
def ex1_law(t, y, chp, cls):
    """Funnel (9)-(14), MTN pure order 2 on z_1..z_i, (20)-(49); return gamma, lam, v0, rates."""
    x1, x2, x3, b1, b2, b3, bf = y[0], y[1], y[2], y[3], y[4], y[5], y[6]
    gamma = x1 - (0.5 * math.sin(0.25 * t) + 0.5 * math.sin(0.5 * t))
    xi = (3.0 - 0.2) * math.exp(-t) + 0.2
    lam = gamma / xi
    lo, hi = lam + 0.8, 1.0 - lam
    eta = 0.5 / xi * (1.0 / lo + 1.0 / hi)
    z1 = 0.5 * math.log(lo / hi) - Z1_OFFSET
    q = z1 * z1
    s = q + q * q
    g1 = 15.0 * z1 + z1 * b1 * s / 2.0
    r1 = -b1 + z1 * z1 * s / 2.0
    z2 = x2 - -g1 / (0.8 * eta)
    q = z2 * z2
    s = s + q + q * q
    g2 = 8.0 * z2 + z2 * b2 * s / 2.0
    r2 = -b2 + z2 * z2 * s / 2.0
    z3 = x3 - -g2 / 0.8
    q = z3 * z3
    s = s + q + q * q
    g3 = 5.0 * z3 + z3 * b3 * s / 2.0
    r3 = -b3 + z3 * z3 * s / 2.0
    v0 = -(g3 + cls) / chp + -(z3 + z3 * bf * s) / (2.0 * chp)  # (45) + (46)
    rf = -bf + z3 * z3 * s / 2.0  # (48)
    return gamma, lam, v0, r1, r2, r3, rf


@njit(inline=INLINE)
def ex1_rhs(t, y, k, row, seg):
    """The closed loop on one segment (``seg``: mode, external, h', locked sum ...)."""
    _, lam, v0, r1, r2, r3, rf = ex1_law(t, y, seg[6], seg[7])
    x1, x2, x3 = y[0], y[1], y[2]
    if seg[2] == 1.0:
        k[row, 0] = (0.8 + 0.1 * math.cos(x1)) * x2 + 0.1 * x1 * math.sin(x1)
        k[row, 1] = 1.0 * x3 + 0.2 * (x1 * x1) * x2
        k[row, 2] = seg[4] * v0 + seg[5] + 0.2 * x2 * (x3 * x3)
    else:
        c0 = x2 * x2
        k[row, 0] = (1.0 + 0.1 * math.sin(x1)) * x2 + 0.2 * x1 * math.cos(x1)
        k[row, 1] = 1.0 * x3 + c0 * 0.1 * x1
        k[row, 2] = seg[4] * v0 + seg[5] + c0 * 0.1 * x3
    if seg[3] != 0.0:
        k[row, 2] += x1 * x2 * x3
    k[row, 3], k[row, 4], k[row, 5], k[row, 6] = r1, r2, r3, rf
    return lam


@njit(inline=INLINE)
def ex1_lam(t, y):
    return (y[0] - (0.5 * math.sin(0.25 * t) + 0.5 * math.sin(0.5 * t))) / (
        (3.0 - 0.2) * math.exp(-t) + 0.2
    )


# -- paper-example-2: x1, x2, betahat_1, betahat_2, betahat_F (5 states), 2 actuators ----


@njit(inline=INLINE)
def ex2_law(t, y, chp, cls):
    x1, x2, b1, b2, bf = y[0], y[1], y[2], y[3], y[4]
    gamma = x1 - (0.5 * math.sin(t) + 0.5 * math.sin(0.5 * t))
    xi = (3.0 - 0.2) * math.exp(-t) + 0.2
    lam = gamma / xi
    lo, hi = lam + 1.0, 1.0 - lam
    eta = 0.5 / xi * (1.0 / lo + 1.0 / hi)
    z1 = 0.5 * math.log(lo / hi) - 0.0
    q = z1 * z1
    s = q + q * q
    g1 = 25.0 * z1 + z1 * b1 * s / 2.0
    r1 = -b1 + z1 * z1 * s / 2.0
    z2 = x2 - -g1 / (0.5 * eta)
    q = z2 * z2
    s = s + q + q * q
    g2 = 50.0 * z2 + z2 * b2 * s / 2.0
    r2 = -b2 + z2 * z2 * s / 2.0
    v0 = -(g2 + cls) / chp + -(z2 + z2 * bf * s) / (2.0 * chp)
    rf = -bf + z2 * z2 * s / 2.0
    return gamma, lam, v0, r1, r2, rf


@njit(inline=INLINE)
def ex2_rhs(t, y, k, row, seg):
    _, lam, v0, r1, r2, rf = ex2_law(t, y, seg[6], seg[7])
    x1, x2 = y[0], y[1]
    if seg[2] == 1.0:
        k[row, 0] = 1.0 * x2 + -0.1 * x1
    else:
        k[row, 0] = 1.0 * x2 + x1
    k[row, 1] = seg[4] * v0 + seg[5] + 0.0
    if seg[3] != 0.0:
        k[row, 1] += x1 * x2
    k[row, 2], k[row, 3], k[row, 4] = r1, r2, rf
    return lam


@njit(inline=INLINE)
def ex2_lam(t, y):
    return (y[0] - (0.5 * math.sin(t) + 0.5 * math.sin(0.5 * t))) / (
        (3.0 - 0.2) * math.exp(-t) + 0.2
    )


# -- demo-4state: x1..x4, betahat_1..4, betahat_F (9 states), 3 actuators, 3 modes -------


@njit(inline=INLINE)
def demo_law(t, y, chp, cls):
    x1, x2, x3, x4 = y[0], y[1], y[2], y[3]
    b1, b2, b3, b4, bf = y[4], y[5], y[6], y[7], y[8]
    gamma = x1 - (0.2 * math.sin(0.3 * t) + 0.4 * math.sin(0.5 * t))
    xi = (2.0 - 0.15) * math.exp(-t) + 0.15
    lam = gamma / xi
    lo, hi = lam + 1.0, 1.0 - lam
    eta = 0.5 / xi * (1.0 / lo + 1.0 / hi)
    z1 = 0.5 * math.log(lo / hi) - 0.0
    q = z1 * z1
    s = q + q * q
    g1 = 5.0 * z1 + z1 * b1 * s / 2.0
    r1 = -b1 + z1 * z1 * s / 2.0
    z2 = x2 - -g1 / (0.8 * eta)
    q = z2 * z2
    s = s + q + q * q
    g2 = 4.0 * z2 + z2 * b2 * s / 2.0
    r2 = -b2 + z2 * z2 * s / 2.0
    z3 = x3 - -g2 / 0.8
    q = z3 * z3
    s = s + q + q * q
    g3 = 3.0 * z3 + z3 * b3 * s / 2.0
    r3 = -b3 + z3 * z3 * s / 2.0
    z4 = x4 - -g3 / 0.8
    q = z4 * z4
    s = s + q + q * q
    g4 = 3.0 * z4 + z4 * b4 * s / 2.0
    r4 = -b4 + z4 * z4 * s / 2.0
    v0 = -(g4 + cls) / chp + -(z4 + z4 * bf * s) / (2.0 * chp)
    rf = -bf + z4 * z4 * s / 2.0
    return gamma, lam, v0, r1, r2, r3, r4, rf


@njit(inline=INLINE)
def demo_rhs(t, y, k, row, seg):
    _, lam, v0, r1, r2, r3, r4, rf = demo_law(t, y, seg[6], seg[7])
    x1, x2, x3, x4 = y[0], y[1], y[2], y[3]
    drive = seg[4] * v0 + seg[5]
    mode = seg[2]
    if mode == 1.0:
        k[row, 0] = (1.0 + 0.1 * math.sin(x1)) * x2 + 0.1 * x1 * math.cos(x1)
        k[row, 1] = 1.0 * x3 + 0.1 * x1 * x2
        k[row, 2] = (0.9 + 0.1 * math.cos(x3)) * x4 + 0.05 * x2 * (x3 * x3)
        k[row, 3] = drive + 0.1 * x3 * x4
    elif mode == 2.0:
        k[row, 0] = 1.2 * x2 + -0.1 * x1
        k[row, 1] = (1.0 + 0.2 * math.cos(x2)) * x3 + 0.2 * math.sin(x2)
        k[row, 2] = 1.0 * x4 + 0.1 * x1 * x3
        k[row, 3] = drive + (0.05 * (x4 * x4) + 0.1 * x1 * x2)
    else:
        k[row, 0] = 1.0 * x2 + 0.05 * (x1 * x1)
        k[row, 1] = 1.1 * x3 + -0.2 * x2
        k[row, 2] = (1.0 + 0.1 * math.sin(x1 * x2)) * x4 + 0.1 * x3 * math.cos(x1)
        k[row, 3] = drive + (-0.1 * x4 + 0.05 * x2 * x3)
    if seg[3] != 0.0:
        k[row, 3] += 0.2 * x2 + 0.5 * x4 * math.sin(x1)
    k[row, 4], k[row, 5], k[row, 6], k[row, 7], k[row, 8] = r1, r2, r3, r4, rf
    return lam


@njit(inline=INLINE)
def demo_lam(t, y):
    return (y[0] - (0.2 * math.sin(0.3 * t) + 0.4 * math.sin(0.5 * t))) / (
        (2.0 - 0.15) * math.exp(-t) + 0.15
    )


# -- the integrator, one per closed loop ----------------------------------------------------


def make_kernel(rhs, law, lam_of, D, N, P, S_MIN, S_MAX, WINDOWS):  # noqa: C901
    """Return the njit kernel of a closed loop: ``D`` states, ``N`` plant states, ``P`` actuators.

    The sizes, the funnel's ``s_min``, ``s_max`` and the fault times ``WINDOWS`` are
    compile-time constants of the kernel; ``rhs``, ``law`` and ``lam_of`` are inlined.
    """
    W = len(WINDOWS)
    WIDTH = S_MIN + S_MAX

    @njit(inline=INLINE)
    def fold_margin(mg, metrics):
        if not math.isfinite(mg):
            metrics[NONF] = 1.0
        elif mg < metrics[MIN_MARGIN]:
            metrics[MIN_MARGIN] = mg

    @njit(inline=INLINE)
    def margin(lam):
        return math.nan if lam != lam else min(lam + S_MIN, S_MAX - lam) / WIDTH

    @njit(inline=INLINE)
    def emit(pt, py, seg, out_buf, n_out, metrics):
        """Store the output point ``(pt, py)`` and fold the law's signals there."""
        out_buf[n_out, 0] = pt
        for i in range(D):
            out_buf[n_out, 1 + i] = py[i]
        signals = law(pt, py, seg[6], seg[7])
        gamma, v0 = signals[0], signals[2]
        fold_margin(margin(signals[1]), metrics)
        if pt >= SETTLE:
            metrics[SETTLED] += 1.0
            metrics[SUM_G2] += gamma * gamma
            metrics[MAX_G] = sticky_max(metrics[MAX_G], abs(gamma))
        u2 = 0.0
        for j in range(P):  # u_j = rho_j v0 with rho_j = 1, v_j = w_j u_j + lock_j
            vj = seg[8 + j] * v0 + seg[8 + P + j]
            metrics[COUNT + j] = sticky_max(metrics[COUNT + j], abs(v0))
            metrics[COUNT + P + j] = sticky_max(metrics[COUNT + P + j], abs(vj))
            u2 += v0 * v0
        if metrics[POINTS] > 0:  # the trapezoid rule
            metrics[ENERGY] += 0.5 * (u2 + metrics[PREV_U2]) * (pt - metrics[PREV_T])
        metrics[PREV_U2] = u2
        metrics[PREV_T] = pt
        metrics[POINTS] += 1.0
        for i in range(N):
            metrics[MAX_X] = sticky_max(metrics[MAX_X], abs(py[i]))
        for i in range(N, D):
            metrics[MAX_B] = sticky_max(metrics[MAX_B], py[i])
        for w in range(W):
            if WINDOWS[w] <= pt <= WINDOWS[w] + FAULT_WINDOW:
                o = COUNT + 2 * P + w
                metrics[o] = sticky_max(metrics[o], abs(gamma))
        return n_out + 1

    @njit(error_model="numpy")
    def kernel(segs, y0, t_final, count, out_buf, step_buf, counts, metrics):  # noqa: C901
        """Integrate; fill the output points, the steps, ``counts`` and ``metrics``."""
        K = np.empty((7, D))
        ys = np.empty(D)
        yn = np.empty(D)
        Q = np.empty((D, 4))
        y = y0.copy()
        dt_grid = t_final / count
        for i in range(metrics.size):
            metrics[i] = -math.inf
        metrics[NONF] = metrics[SETTLED] = metrics[SUM_G2] = metrics[ENERGY] = 0.0
        metrics[POINTS] = metrics[PREV_T] = metrics[PREV_U2] = 0.0
        metrics[MIN_MARGIN] = math.inf
        status = COMPLETED
        n_rhs = n_steps = n_rej = attempts = n_out = n_st = 0
        gk = 0
        for s in range(segs.shape[0]):
            seg = segs[s]
            t, end = seg[0], seg[1]
            n_out = emit(t, y, seg, out_buf, n_out, metrics)  # the segment's start
            while gk <= count and (gk * dt_grid if gk < count else t_final) <= t:
                gk += 1
            # f(t0, y0) and SciPy's select_initial_step
            rhs(t, y, K, 0, seg)
            n_rhs += 1
            for i in range(D):
                if not math.isfinite(K[0, i]):
                    status = NONFINITE_START
            if status != COMPLETED:
                break
            d0 = d1 = 0.0
            for i in range(D):
                sc = ATOL + abs(y[i]) * RTOL
                d0 += (y[i] / sc) * (y[i] / sc)
                d1 += (K[0, i] / sc) * (K[0, i] / sc)
            d0 = math.sqrt(d0) / math.sqrt(D)
            d1 = math.sqrt(d1) / math.sqrt(D)
            h0 = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
            h0 = py_min(h0, end - t)
            for i in range(D):
                ys[i] = y[i] + h0 * K[0, i]
            rhs(t + h0, ys, K, 1, seg)
            n_rhs += 1
            d2 = 0.0
            for i in range(D):
                e = (K[1, i] - K[0, i]) / (ATOL + abs(y[i]) * RTOL)
                d2 += e * e
            d2 = math.sqrt(d2) / math.sqrt(D) / h0
            if d1 <= 1e-15 and d2 <= 1e-15:
                h1 = py_max(1e-6, h0 * 1e-3)
            else:
                h1 = (0.01 / py_max(d1, d2)) ** (1.0 / 5.0)
            h_abs = py_min(py_min(100 * h0, h1), end - t)
            while True:
                # -- one step: SciPy's RungeKutta._step_impl ---------------------------
                min_step = 10 * spacing(t)
                if h_abs < min_step:
                    h_abs = min_step
                rejected = False
                while True:
                    if not h_abs >= min_step:
                        status = TOO_SMALL
                        break
                    if attempts >= MAX_STEPS:
                        status = TOO_MANY
                        break
                    t_new = t + h_abs
                    if t_new - end > 0:
                        t_new = end
                    h = t_new - t
                    h_abs = abs(h)
                    for i in range(D):
                        ys[i] = y[i] + (K[0, i] * A21) * h
                    rhs(t + C2 * h, ys, K, 1, seg)
                    for i in range(D):
                        ys[i] = y[i] + (K[0, i] * A31 + K[1, i] * A32) * h
                    rhs(t + C3 * h, ys, K, 2, seg)
                    for i in range(D):
                        ys[i] = y[i] + (K[0, i] * A41 + K[1, i] * A42 + K[2, i] * A43) * h
                    rhs(t + C4 * h, ys, K, 3, seg)
                    for i in range(D):
                        acc = K[0, i] * A51 + K[1, i] * A52 + K[2, i] * A53 + K[3, i] * A54
                        ys[i] = y[i] + acc * h
                    rhs(t + C5 * h, ys, K, 4, seg)
                    for i in range(D):
                        acc = K[0, i] * A61 + K[1, i] * A62 + K[2, i] * A63 + K[3, i] * A64
                        ys[i] = y[i] + (acc + K[4, i] * A65) * h
                    rhs(t + h, ys, K, 5, seg)
                    for i in range(D):
                        acc = K[0, i] * B1 + K[2, i] * B3 + K[3, i] * B4 + K[4, i] * B5
                        yn[i] = y[i] + h * (acc + K[5, i] * B6)
                    lam = rhs(t + h, yn, K, 6, seg)  # FSAL: f(t + h, y_new)
                    n_rhs += 6
                    attempts += 1
                    err = 0.0
                    for i in range(D):
                        acc = K[0, i] * E1 + K[2, i] * E3 + K[3, i] * E4 + K[4, i] * E5
                        acc = acc + K[5, i] * E6 + K[6, i] * E7
                        e = acc * h / (ATOL + py_max(abs(y[i]), abs(yn[i])) * RTOL)
                        err += e * e
                    err = math.sqrt(err) / math.sqrt(D)
                    if err < 1:
                        factor = MAX_FACTOR
                        if err != 0:
                            factor = min(MAX_FACTOR, SAFETY * err**EXPONENT)
                        if rejected:
                            factor = min(1.0, factor)
                        h_abs = h_abs * factor
                        break
                    h_abs *= py_max(MIN_FACTOR, SAFETY * err**EXPONENT)
                    rejected = True
                    n_rej += 1
                if status != COMPLETED:
                    break
                n_steps += 1
                for i in range(D):
                    if not math.isfinite(yn[i]):
                        status = NONFINITE
                if status != COMPLETED:
                    break
                mg = margin(lam)
                if not (math.isfinite(mg) and mg > EVENT_MARGIN):  # at the funnel's edge
                    status = FUNNEL
                    break
                # -- the grid points inside the step, from the quartic interpolant -----
                tg = gk * dt_grid if gk < count else t_final
                if gk <= count and tg <= t_new and tg < end:
                    for i in range(D):
                        k0, k2, k3 = K[0, i], K[2, i], K[3, i]
                        k4, k5, k6 = K[4, i], K[5, i], K[6, i]
                        Q[i, 0] = k0 * P11
                        Q[i, 1] = k0 * P12 + k2 * P32 + k3 * P42 + k4 * P52 + k5 * P62 + k6 * P72
                        Q[i, 2] = k0 * P13 + k2 * P33 + k3 * P43 + k4 * P53 + k5 * P63 + k6 * P73
                        Q[i, 3] = k0 * P14 + k2 * P34 + k3 * P44 + k4 * P54 + k5 * P64 + k6 * P74
                    while gk <= count:
                        tg = gk * dt_grid if gk < count else t_final
                        if tg > t_new or tg >= end:
                            break
                        if tg > t:
                            x = (tg - t) / h
                            x2 = x * x
                            x3 = x2 * x
                            x4 = x3 * x
                            for i in range(D):
                                acc = Q[i, 0] * x + Q[i, 1] * x2 + Q[i, 2] * x3 + Q[i, 3] * x4
                                ys[i] = y[i] + h * acc
                            n_out = emit(tg, ys, seg, out_buf, n_out, metrics)
                        gk += 1
                # -- accept: store the step and its funnel margin, the bound -----------
                peak = 0.0
                step_buf[n_st, 0] = t_new
                for i in range(D):
                    y[i] = yn[i]
                    step_buf[n_st, 1 + i] = yn[i]
                    peak = py_max(peak, abs(yn[i]))
                n_st += 1
                if t + h != t_new:  # the FSAL evaluation's time is not the step's end
                    mg = margin(lam_of(t_new, y))
                fold_margin(mg, metrics)
                if peak > BOUND:
                    status = BOUNDED
                elif attempts >= MAX_STEPS:
                    status = TOO_MANY
                t = t_new
                if status != COMPLETED or t_new - end >= 0:
                    n_out = emit(t_new, y, seg, out_buf, n_out, metrics)  # the segment's end
                    break
                for i in range(D):  # first same as last
                    K[0, i] = K[6, i]
            if status != COMPLETED:
                break
        counts[STATUS], counts[STEPS], counts[REJECTED] = status, n_steps, n_rej
        counts[RHS], counts[OUT], counts[STORED] = n_rhs, n_out, n_st

    return kernel


# -- the scenarios: segment tables written from their data ---------------------------------


def _segment_row(start, end, mode, external, hp, ls, w, lock):
    """``[start, end, mode, external, h', locked sum, the controller's two, w, lock]``."""
    return [start, end, float(mode), float(external), hp, ls, hp, ls, *w, *lock]


def _phases(faults, t):
    """Each actuator's (w, lock) at ``t`` for faults ``(time, actuator, w or None, lock)``."""
    w, lock = [1.0] * _phases.p, [0.0] * _phases.p
    for time_, j, wj, vj in faults:
        if t >= time_:
            w[j], lock[j] = (wj, 0.0) if wj is not None else (0.0, vj)
    return w, lock


def _table(edges, mode_at, hbar, faults, t_ext, t_final):
    """The segment table: one row per interval between consecutive ``edges``."""
    _phases.p = len(hbar[0])
    edges = sorted({0.0, t_final, *(e for e in edges if 0.0 < e < t_final)})
    rows = []
    for start, end in itertools.pairwise(edges):
        mode = mode_at(start)
        w, lock = _phases(faults, start)
        hb = hbar[mode - 1]
        hp = 0.0
        ls = 0.0
        for j in range(len(hb)):  # (8), rho = 1: h' = sum w_j hbar_j, locked = sum hbar_j vbar_j
            hp += w[j] * hb[j] * 1.0
            ls += hb[j] * lock[j]
        rows.append(_segment_row(start, end, mode, start >= t_ext, hp, ls, w, lock))
    return np.array(rows)


def ex1_segments(t_final):
    edges = [4.0 * i for i in range(1, int(t_final / 4.0) + 1)] + [15.0, 25.0]
    faults = [(15.0, 0, 0.5, 0.0), (15.0, 1, None, 10.0)]
    mode_at = lambda t: (1, 2)[int(t // 4.0) % 2]  # noqa: E731
    return _table(edges, mode_at, ((4.0, 2.0), (2.0, 1.0)), faults, 25.0, t_final)


def ex2_segments(t_final):
    edges = [4.0 * i for i in range(1, int(t_final / 4.0) + 1)] + [15.0, 25.0]
    faults = [(15.0, 0, 0.5, 0.0), (15.0, 1, None, -5.0)]
    mode_at = lambda t: (1, 2)[int(t // 4.0) % 2]  # noqa: E731
    return _table(edges, mode_at, ((2.0, 2.0), (1.0, 1.0)), faults, 25.0, t_final)


def demo_segments(t_final):
    from mtnftc.system.switching import RandomSwitching  # the seed's switching instants

    switches = RandomSwitching(min_dwell=1.5, max_dwell=4.0, seed=7, s=3).segments(t_final)

    def mode_at(t):
        return [m for start, m in switches if start <= t][-1]

    edges = [start for start, _ in switches] + [6.0, 9.0, 15.0, 12.0]
    faults = [(6.0, 0, 0.6, 0.0), (9.0, 1, None, 1.5), (15.0, 2, 0.7, 0.0)]
    hbar = ((2.0, 1.0, 1.5), (1.0, 2.0, 1.0), (1.5, 1.5, 2.0))
    return _table(edges, mode_at, hbar, faults, 12.0, t_final)


SCENARIOS = {
    # name: (kernel, segments, y0, t_final, states, plant states, actuators, fault times)
    "paper-example-1": (
        make_kernel(ex1_rhs, ex1_law, ex1_lam, 7, 3, 2, 0.8, 1.0, (15.0, 25.0)),
        ex1_segments,
        (0.01, 0.1, 0.1, 0.0, 0.0, 0.0, 0.0),
        50.0,
    ),
    "paper-example-2": (
        make_kernel(ex2_rhs, ex2_law, ex2_lam, 5, 2, 2, 1.0, 1.0, (15.0, 25.0)),
        ex2_segments,
        (0.0, 0.0, 0.0, 0.0, 0.0),
        50.0,
    ),
    "demo-4state": (
        make_kernel(demo_rhs, demo_law, demo_lam, 9, 4, 3, 1.0, 1.0, (6.0, 9.0, 12.0, 15.0)),
        demo_segments,
        (0.05, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        25.0,
    ),
}


class HandRun:
    """A hand kernel ready to run: its segment table and buffers for one horizon."""

    def __init__(self, name: str, t_final: float | None = None):
        kernel, segments, y0, default_t = SCENARIOS[name]
        self.name, self.kernel = name, kernel
        self.t_final = default_t if t_final is None else t_final
        self.segs = np.ascontiguousarray(segments(self.t_final))
        self.y0 = np.array(y0)
        self.count = max(1, round(self.t_final / OUTPUT_DT))
        self.p = (self.segs.shape[1] - 8) // 2
        self.windows = sum(1 for t in SCENARIO_WINDOWS[name] if t < self.t_final)

    def __call__(self, steps: int = 16_384):
        """Run once; return ``(out, steps, counts, metrics)`` (the buffers' used rows)."""
        dim = self.y0.size
        out = np.empty((self.count + 2 * self.segs.shape[0] + 4, dim + 1))
        step_buf = np.empty((steps, dim + 1))
        counts = np.zeros(6, np.int64)
        metrics = np.empty(COUNT + 2 * self.p + len(SCENARIO_WINDOWS[self.name]))
        self.kernel(self.segs, self.y0, self.t_final, self.count, out, step_buf, counts, metrics)
        keep = COUNT + 2 * self.p + self.windows
        return out[: counts[OUT]], step_buf[: counts[STORED]], counts, metrics[:keep]


SCENARIO_WINDOWS = {
    "paper-example-1": (15.0, 25.0),
    "paper-example-2": (15.0, 25.0),
    "demo-4state": (6.0, 9.0, 12.0, 15.0),
}


# -- agreement with the engine ------------------------------------------------------------


def engine_run(name: str, t_final: float | None = None):
    """Return the driver's record and metrics, and ``simulate()``'s result, for ``name``."""
    import mtnftc
    from mtnftc.simulation.engines._packing import pack, resolve_method
    from mtnftc.simulation.engines.closed_loop import ClosedLoop
    from mtnftc.simulation.engines.compiled import load_compiled, run_packed

    sc = mtnftc.load_scenario(name)
    if t_final is not None:
        sc = sc.with_options(t_final=t_final)
    loop = ClosedLoop(sc)
    loaded = load_compiled(sc)
    tab, step = resolve_method(sc)
    packed = pack(sc, tab, step, loaded.model, loop.segments())
    rec, metrics = run_packed(packed, tab, loaded.address)
    return sc, (packed, tab, loaded.address), rec, metrics


def relative_difference(a: np.ndarray, b: np.ndarray) -> float:
    """Return ``max |a - b| / max(|b|, 1e-300)`` elementwise (0 where both are equal)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    same = (a == b) | (np.isnan(a) & np.isnan(b))
    scale = np.maximum(np.abs(b), 1e-300)
    return float(np.max(np.where(same, 0.0, np.abs(a - b) / scale), initial=0.0))


def agreement(name: str, t_final: float | None = None) -> dict:
    """Compare the hand kernel of ``name`` with the driver and with ``simulate()``."""
    import mtnftc
    from mtnftc.simulation.engines._layout import Counter

    sc, _, rec, metrics = engine_run(name, t_final)
    hand = HandRun(name, sc.simulation.t_final)
    out, steps, counts, hmetrics = hand()
    step_buf, _, out_buf, _, ecounts, _ = rec
    e_out = out_buf[: ecounts[Counter.OUT]]
    e_steps = step_buf[: ecounts[Counter.STORED]]
    res = mtnftc.simulate(sc, engine="compiled")
    engine_counts = (int(ecounts[Counter.STEPS]), int(ecounts[Counter.REJECTED]),
                     int(ecounts[Counter.RHS]))  # fmt: skip
    hand_counts = (int(counts[STEPS]), int(counts[REJECTED]), int(counts[RHS]))
    row = {
        "name": name,
        "t_final": sc.simulation.t_final,
        "hand (steps, rejected, rhs)": hand_counts,
        "driver": engine_counts,
        "simulate": (res.n_steps, res.n_rejected, res.n_rhs),
        "status": (int(counts[STATUS]), int(ecounts[Counter.STATUS]), res.status),
        "points": (out.shape[0], e_out.shape[0], res.t.size),
        "stored steps": (steps.shape[0], e_steps.shape[0], res.step_t.size),
    }
    shapes = out.shape == e_out.shape and steps.shape == e_steps.shape
    row["same counts"] = hand_counts == engine_counts == (res.n_steps, res.n_rejected, res.n_rhs)
    row["same shapes"] = shapes
    if shapes:
        row["output rel"] = relative_difference(out, e_out)
        row["steps rel"] = relative_difference(steps, e_steps)
        row["output identical"] = bool(np.array_equal(out, e_out))
        row["steps identical"] = bool(np.array_equal(steps, e_steps))
        row["simulate t, x1 rel"] = max(
            relative_difference(out[:, 0], res.t), relative_difference(out[:, 1], res["x1"])
        )
    # The engine's metrics hold n - 1 entries for the PPC's inner funnels after the actuator
    # blocks (infinite for the paper's controller); the hand kernels have none.
    head = COUNT + 2 * hand.p
    inner = metrics[head : head + sc.n - 1]
    row["inner funnels unused"] = bool(np.all(np.isinf(inner)))
    metrics = np.concatenate([metrics[:head], metrics[head + sc.n - 1 :]])
    row["metrics rel"] = relative_difference(hmetrics, metrics)
    row["metrics identical"] = bool(np.array_equal(hmetrics, metrics))
    return row


def check(names, t_final=None) -> int:
    ok = True
    for name in names:
        row = agreement(name, t_final)
        for k, v in row.items():
            print(f"  {k}: {v}")
        good = (
            row["same counts"] and row["same shapes"] and row["output rel"] <= 1e-12
            and row["steps rel"] <= 1e-12 and row["metrics rel"] <= 1e-12
        )  # fmt: skip
        print(f"{name}: {'agrees' if good else 'DIFFERS'}\n")
        ok = ok and good
    return 0 if ok else 1


# -- the benchmark -------------------------------------------------------------------------


def _median_call(fn, calls: int) -> tuple[float, float]:
    """Return the median wall and thread-CPU seconds of ``calls`` calls of ``fn``."""
    walls, cpus = [], []
    for _ in range(calls):
        w0, c0 = time.perf_counter(), time.thread_time()
        fn()
        cpus.append(time.thread_time() - c0)
        walls.append(time.perf_counter() - w0)
    return statistics.median(walls), statistics.median(cpus)


def bench(names, rounds: int, calls: int) -> list[dict]:
    """Interleave hand kernel, driver call and simulate() for each scenario; return medians."""
    import mtnftc
    from mtnftc.simulation.engines.compiled import run_packed

    rows = []
    for name in names:
        sc, (packed, tab, address), _, _ = engine_run(name)
        hand = HandRun(name, sc.simulation.t_final)
        paths = {
            "hand": hand,
            "driver": lambda p=packed, tb=tab, a=address: run_packed(p, tb, a),
            "simulate": lambda sc=sc: mtnftc.simulate(sc, engine="compiled"),
        }
        for fn in paths.values():  # warm
            fn()
        samples = {k: ([], []) for k in paths}
        for _ in range(rounds):
            for k, fn in paths.items():
                wall, cpu = _median_call(fn, calls)
                samples[k][0].append(wall)
                samples[k][1].append(cpu)
        row = {"name": name}
        for k, (walls, cpus) in samples.items():
            row[f"{k} wall"] = statistics.median(walls)
            row[f"{k} cpu"] = statistics.median(cpus)
        for k in ("driver", "simulate"):  # each round's ratio: both measured moments apart
            for clock, at in (("wall", 0), ("cpu", 1)):
                pairs = zip(samples[k][at], samples["hand"][at], strict=True)
                row[f"{k}/hand {clock} per round"] = statistics.median(a / b for a, b in pairs)
        rows.append(row)
    return rows


def table(rows, header: str) -> str:
    """Return the medians and their ratios as a Markdown table."""
    ms = lambda s: f"{s * 1e3:.2f}"  # noqa: E731
    lines = [
        header,
        "",
        "| scenario | hand ms | driver ms | simulate() ms | driver / hand | simulate / hand "
        "| driver / hand, per round | simulate / hand, per round |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        h, d, s = (r[f"{k} cpu"] for k in ("hand", "driver", "simulate"))
        hw, dw, sw = (r[f"{k} wall"] for k in ("hand", "driver", "simulate"))
        dr, sr = r["driver/hand cpu per round"], r["simulate/hand cpu per round"]
        drw, srw = r["driver/hand wall per round"], r["simulate/hand wall per round"]
        lines.append(
            f"| {r['name']} | {ms(h)} / {ms(hw)} | {ms(d)} / {ms(dw)} | {ms(s)} / {ms(sw)} "
            f"| {d / h:.3f} / {dw / hw:.3f} | {s / h:.3f} / {sw / hw:.3f} "
            f"| {dr:.3f} / {drw:.3f} | {sr:.3f} / {srw:.3f} |"
        )
    lines += [
        "",
        "Each cell: thread CPU time / wall time. The ratios are those of the medians, and "
        "the medians of each round's ratio (the three paths of a round run moments apart, "
        "so a change of the machine's load between rounds cancels).",
    ]
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", choices=("check", "bench"))
    parser.add_argument("--rounds", type=int, default=30)
    parser.add_argument("--calls", type=int, default=3, help="calls per path and round")
    parser.add_argument("--t-final", type=float, default=None)
    parser.add_argument(
        "--cpu", choices=("host", "generic"), default="host",
        help="compile the hand kernels for numba's generic CPU (in a new process)",
    )  # fmt: skip
    parser.add_argument("--scenario", action="append", choices=tuple(SCENARIOS))
    args = parser.parse_args(argv)
    if args.cpu == "generic" and os.environ.get("NUMBA_CPU_NAME") != "generic":
        env = dict(os.environ, NUMBA_CPU_NAME="generic", NUMBA_CPU_FEATURES="")
        argv = [a for a in (argv or sys.argv[1:]) if a not in ("--cpu", "generic")]
        argv = [*argv, "--cpu", "generic"]
        return subprocess.run([sys.executable, __file__, *argv], env=env, check=False).returncode
    names = args.scenario or list(SCENARIOS)
    if args.what == "check":
        return check(names, args.t_final)
    import numba

    from mtnftc.simulation.engines import _kernels

    _kernels.driver()
    cpu = os.environ.get("NUMBA_CPU_NAME") or numba.config.CPU_NAME or "host"
    rows = bench(names, args.rounds, args.calls)
    header = (
        f"Hand kernels compiled for the {cpu} CPU; medians over {args.rounds} interleaved "
        f"rounds of {args.calls} calls (thread CPU time / wall time); load average "
        f"{os.getloadavg()[0]:.2f} at the end."
    )
    print(table(rows, header))
    return 0


if __name__ == "__main__":
    sys.exit(main())
