"""The Runge-Kutta core: one stage loop for every tableau, SciPy's error norms and dense output.

A method is data (:mod:`mtnftc.simulation.engines._tableau`): ``A``, ``B``, ``C`` run by
:func:`rk_step`; the embedded estimate ``E`` (and DOP853's ``E3``) by :func:`error_norm`;
the dense output by :func:`dense_coefficients` and :func:`dense_eval`. Each follows
SciPy's ``rk.py`` operation for operation, so the compiled engine takes SciPy's steps.
Stage ``s`` of a step lives in ``K[s]``; ``K[stages]`` is the FSAL evaluation
``f(t + h, y_new)``; DOP853's extra dense-output stages follow it.

SciPy's default, ``RK45``, has a branch of its own (``rk45``): its coefficients are
compile-time constants (numba freezes the global tuples ``RK45_*``), so its stages,
error estimate and interpolant are straight-line code. They form the same products
and add them in the same order (from 0.0, zero coefficients included) as the
tableau loops: the results are the same to the bit.
"""

import math

import numpy as np

from mtnftc.simulation.engines._tableau import tableau
from mtnftc.simulation.engines.kernel.law import closed_loop_rhs, rhs_call

_RK45 = tableau("RK45")
RK45_A = tuple(tuple(float(v) for v in row) for row in _RK45.A)
RK45_B = tuple(float(v) for v in _RK45.B)
RK45_C = tuple(float(v) for v in _RK45.C)
RK45_E = tuple(float(v) for v in _RK45.E)
RK45_P = tuple(tuple(float(v) for v in row) for row in _RK45.P)
if any(RK45_P[j][0] for j in range(1, 6)) or any(RK45_P[1]):  # rk45_dense leaves them out
    raise ValueError("RK45's dense output is not the one rk45_dense was written for")


def py_max(a, b):
    """Python's ``max(a, b)``: keeps ``a`` unless ``b > a`` (NaN-wise too)."""
    return b if b > a else a


def py_min(a, b):
    """Python's ``min(a, b)``: keeps ``a`` unless ``b < a``."""
    return b if b < a else a


def rms_norm(v):
    """SciPy's ``norm``: the root-mean-square of ``v``."""
    total = 0.0
    for i in range(v.size):
        total += v[i] * v[i]
    return math.sqrt(total) / math.sqrt(v.size)


def spacing(t):
    """Return ``np.nextafter(t, inf) - t`` for ``t >= 0`` without a ufunc call."""
    if t == 0.0:
        return 5e-324
    return math.ldexp(1.0, math.frexp(t)[1] - 53)


def initial_step(t0, y0, f0, t_bound, max_step, rtol, atol, order, tmp, f1, bundle):
    """SciPy's ``select_initial_step`` for an error estimator of order ``order``."""
    n, law, sg, fpar, gains, mpar, mo, hd, model = bundle
    dim = y0.size
    length = abs(t_bound - t0)
    if length == 0.0:
        return 0.0
    for i in range(dim):
        tmp[0, i] = y0[i] / (atol + abs(y0[i]) * rtol)
    d0 = rms_norm(tmp[0])
    for i in range(dim):
        tmp[0, i] = f0[i] / (atol + abs(y0[i]) * rtol)
    d1 = rms_norm(tmp[0])
    h0 = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
    h0 = py_min(h0, length)
    for i in range(dim):
        tmp[0, i] = y0[i] + h0 * f0[i]
    rhs_call(t0 + h0, tmp[0], f1, np.int64(0), n, law, sg, fpar, gains, mpar, mo, hd, model)
    for i in range(dim):
        tmp[0, i] = (f1[0, i] - f0[i]) / (atol + abs(y0[i]) * rtol)
    d2 = rms_norm(tmp[0]) / h0
    if d1 <= 1e-15 and d2 <= 1e-15:
        h1 = py_max(1e-6, h0 * 1e-3)
    else:
        h1 = (0.01 / py_max(d1, d2)) ** (1.0 / (order + 1))
    return py_min(py_min(py_min(100 * h0, h1), length), max_step)


def stage_input(y, K, A, s, h, tmp):
    """Set ``tmp[0] = y + h sum_{j<s} A[s, j] K[j]``, the state of stage ``s`` (SciPy's order)."""
    for i in range(y.size):
        acc = 0.0
        for j in range(s):
            acc += K[j, i] * A[s, j]
        tmp[0, i] = y[i] + acc * h


def rk45_stage_input(y, K, s, h, tmp):
    """``stage_input`` of RK45 (stage ``s`` of 1..5) with constant ``A``; return ``C[s]``."""
    if s == 1:
        a = RK45_A[1]
        for i in range(y.size):
            tmp[0, i] = y[i] + (0.0 + K[0, i] * a[0]) * h
        return RK45_C[1]
    if s == 2:
        a = RK45_A[2]
        for i in range(y.size):
            tmp[0, i] = y[i] + (0.0 + K[0, i] * a[0] + K[1, i] * a[1]) * h
        return RK45_C[2]
    if s == 3:
        a = RK45_A[3]
        for i in range(y.size):
            acc = 0.0 + K[0, i] * a[0] + K[1, i] * a[1] + K[2, i] * a[2]
            tmp[0, i] = y[i] + acc * h
        return RK45_C[3]
    if s == 4:
        a = RK45_A[4]
        for i in range(y.size):
            acc = 0.0 + K[0, i] * a[0] + K[1, i] * a[1] + K[2, i] * a[2] + K[3, i] * a[3]
            tmp[0, i] = y[i] + acc * h
        return RK45_C[4]
    a = RK45_A[5]
    for i in range(y.size):
        acc = 0.0 + K[0, i] * a[0] + K[1, i] * a[1] + K[2, i] * a[2] + K[3, i] * a[3]
        tmp[0, i] = y[i] + (acc + K[4, i] * a[4]) * h
    return RK45_C[5]


def rk45_solution(y, K, h, y_new, tmp):
    """RK45's ``y_new = y + h sum_j B[j] K[j]`` (``rk_step``'s sum), also into ``tmp[0]``."""
    b = RK45_B
    for i in range(y.size):
        acc = 0.0 + K[0, i] * b[0] + K[1, i] * b[1] + K[2, i] * b[2] + K[3, i] * b[3]
        y_new[i] = y[i] + h * (acc + K[4, i] * b[4] + K[5, i] * b[5])
        tmp[0, i] = y_new[i]


def rk_step(t, y, h, K, tmp, y_new, A, B, C, stages, bundle, rk45):
    """One step from ``(t, y)`` with ``K[0] = f(t, y)``: stages, ``y_new``, FSAL; return lambda.

    ``tmp`` is a ``(1, dim)`` array; the returned ``lambda = gamma / xi`` is the FSAL
    evaluation's, i.e. at ``(t + h, y_new)``. The stages and the FSAL evaluation share
    one inlined copy of the right-hand side (the last pass of the loop evaluates at
    ``y_new``, copied into ``tmp``): half the driver's compile time of two. ``rk45``:
    the method is RK45 (its constant coefficients).
    """
    n, law, sg, fpar, gains, mpar, mo, hd, model = bundle
    dim = y.size
    lam = 0.0
    for s in range(1, stages + 1):
        ts = t + h
        if s < stages and rk45:
            ts = t + rk45_stage_input(y, K, s, h, tmp) * h
        elif s < stages:
            stage_input(y, K, A, s, h, tmp)
            ts = t + C[s] * h
        elif rk45:
            rk45_solution(y, K, h, y_new, tmp)
        else:
            for i in range(dim):
                acc = 0.0
                for j in range(stages):
                    acc += K[j, i] * B[j]
                y_new[i] = y[i] + h * acc
                tmp[0, i] = y_new[i]
        lam = closed_loop_rhs(ts, tmp[0], K, s, n, law, sg, fpar, gains, mpar, mo, hd, model)
    return lam


def error_norm(kind, y, y_new, h, K, E, E3, rows, rtol, atol, tmp, rk45):
    """SciPy's error norm: ``kind`` 1 one embedded estimate (RK45), 2 DOP853's pair."""
    dim = y.size
    if kind == 1 and rk45:  # rms_norm's sum taken as the terms come (no second loop)
        e = RK45_E
        total = 0.0
        for i in range(dim):
            acc = 0.0 + K[0, i] * e[0] + K[1, i] * e[1] + K[2, i] * e[2] + K[3, i] * e[3]
            acc = acc + K[4, i] * e[4] + K[5, i] * e[5] + K[6, i] * e[6]
            term = acc * h / (atol + py_max(abs(y[i]), abs(y_new[i])) * rtol)
            total += term * term
        return math.sqrt(total) / math.sqrt(dim)
    if kind == 1:
        for i in range(dim):
            acc = 0.0
            for j in range(rows):
                acc += K[j, i] * E[j]
            tmp[0, i] = acc * h / (atol + py_max(abs(y[i]), abs(y_new[i])) * rtol)
        return rms_norm(tmp[0])
    sum5, sum3 = 0.0, 0.0
    for i in range(dim):
        scale = atol + py_max(abs(y[i]), abs(y_new[i])) * rtol
        acc5, acc3 = 0.0, 0.0
        for j in range(rows):
            acc5 += K[j, i] * E[j]
            acc3 += K[j, i] * E3[j]
        sum5 += (acc5 / scale) ** 2
        sum3 += (acc3 / scale) ** 2
    norm5, norm3 = math.sqrt(sum5) ** 2, math.sqrt(sum3) ** 2  # np.linalg.norm(...)**2
    if norm5 == 0.0 and norm3 == 0.0:
        return 0.0
    return abs(h) * norm5 / math.sqrt((norm5 + 0.01 * norm3) * dim)


def dense_coefficients(dense_kind, t, y, y_new, h, K, A, C, P, stages, extra, tmp, Q, bundle):
    """Fill ``Q`` with the step's interpolant; return the evaluations it took.

    ``dense_kind`` 0: ``Q = K^T P`` (SciPy's ``RkDenseOutput``). 1: DOP853's extra
    stages, then ``Q[:, r] = F[r]`` (SciPy's ``Dop853DenseOutput``).
    """
    n, law, sg, fpar, gains, mpar, mo, hd, model = bundle
    dim = y.size
    if dense_kind == 0:
        for i in range(dim):
            for k in range(P.shape[1]):
                acc = 0.0
                for j in range(stages + 1):
                    acc += K[j, i] * P[j, k]
                Q[i, k] = acc
        return 0
    for s in range(stages + 1, stages + 1 + extra):
        stage_input(y, K, A, s, h, tmp)
        rhs_call(t + C[s] * h, tmp[0], K, s, n, law, sg, fpar, gains, mpar, mo, hd, model)
    for i in range(dim):
        delta = y_new[i] - y[i]
        f_old, f_new = K[0, i], K[stages, i]
        Q[i, 0] = delta
        Q[i, 1] = h * f_old - delta
        Q[i, 2] = 2 * delta - h * (f_new + f_old)
        for r in range(P.shape[0]):
            acc = 0.0
            for j in range(P.shape[1]):
                acc += P[r, j] * K[j, i]
            Q[i, 3 + r] = h * acc
    return extra


def rk45_dense(K, dim, Q):
    """RK45's interpolant ``Q = K^T P`` (``dense_coefficients``' sums) with constant ``P``.

    Only after an accepted step whose ``y_new`` is finite, so ``K[0..5]`` are (each
    enters ``y_new``): their products with P's zeros are zeros, and a sum that starts
    at +0.0 is unchanged by adding a zero (it is never -0.0), so they are left out.
    The FSAL row ``K[6]`` may not be finite (a step out of the funnel): its products
    are all kept, zeros included.
    """
    p0, _, p2, p3, p4, p5, p6 = RK45_P
    for i in range(dim):
        k0, k2, k3, k4, k5, k6 = K[0, i], K[2, i], K[3, i], K[4, i], K[5, i], K[6, i]
        Q[i, 0] = 0.0 + k0 * p0[0] + k6 * p6[0]  # P[1..5, 0] = 0
        acc = 0.0 + k0 * p0[1] + k2 * p2[1] + k3 * p3[1]  # P[1, :] = 0
        Q[i, 1] = acc + k4 * p4[1] + k5 * p5[1] + k6 * p6[1]
        acc = 0.0 + k0 * p0[2] + k2 * p2[2] + k3 * p3[2]
        Q[i, 2] = acc + k4 * p4[2] + k5 * p5[2] + k6 * p6[2]
        acc = 0.0 + k0 * p0[3] + k2 * p2[3] + k3 * p3[3]
        Q[i, 3] = acc + k4 * p4[3] + k5 * p5[3] + k6 * p6[3]


def rk45_dense_eval(tt, t_old, h, y_old, Q, out):
    """``dense_eval`` of RK45's quartic (the same powers, ``x`` to ``x^4``, and sums)."""
    x = (tt - t_old) / h
    x1 = 1.0 * x
    x2 = x1 * x
    x3 = x2 * x
    x4 = x3 * x
    for i in range(y_old.size):
        acc = 0.0 + Q[i, 0] * x1 + Q[i, 1] * x2 + Q[i, 2] * x3 + Q[i, 3] * x4
        out[i] = y_old[i] + h * acc


def dense_eval(dense_kind, order, tt, t_old, h, y_old, Q, out):
    """Evaluate the step's interpolant at ``tt`` into ``out`` (SciPy's two forms)."""
    x = (tt - t_old) / h
    for i in range(y_old.size):
        if dense_kind == 0:
            acc, power = 0.0, 1.0
            for k in range(order):
                power *= x
                acc += Q[i, k] * power
            out[i] = y_old[i] + h * acc
        else:
            acc = 0.0
            for r in range(order - 1, -1, -1):
                acc += Q[i, r]
                acc *= x if (order - 1 - r) % 2 == 0 else 1.0 - x
            out[i] = acc + y_old[i]
