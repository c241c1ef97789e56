"""The run metrics, one rule set for every path (single runs of either engine, batches).

:func:`fold_run` folds the signals of a run on its output points (and the funnel
margins at its accepted steps, the PPC's inner funnels' too) into ``metrics`` (layout
:class:`~mtnftc.simulation.engines._layout.Metric`); a sampled run's held commands are folded at
its samples instead (:func:`fold_sample`, called by both engines at every sample);
:func:`mtnftc.simulation.metrics.metrics_dict` turns that array into the named metrics. The
compiled driver calls it on the signals it computes itself; the reference engine on
the NumPy signals of :meth:`~.closed_loop.ClosedLoop.signals`. Plain scalar
Python: numba compiles it inside the driver, and it runs as it is without numba.

Maxima start at ``-inf`` (no point: reported as NaN) and stay NaN once they meet a NaN,
as ``np.max`` does; the inner funnels' minima start at ``inf`` and stay NaN likewise.
"""

import math

from mtnftc.simulation.engines._layout import FAULT_WINDOW, STALL_MARGIN, Metric


def sticky_max(m, v):
    """Return the running maximum, which stays NaN once it has seen a NaN (like ``np.max``)."""
    if m != m:
        return m
    return v if (v > m or v != v) else m


def sticky_min(m, v):
    """Return the running minimum, which stays NaN once it has seen a NaN."""
    if m != m:
        return m
    return v if (v < m or v != v) else m


def inner_margin(ratio):
    """Return an inner funnel's margin for ``ratio = e_i / rho_i``.

    As the output's with ``s_min = s_max = 1``: the distance to the nearer edge over the
    width (0.5 at the centre, 0 at an edge, negative outside; NaN stays NaN).
    """
    if ratio != ratio:
        return math.nan
    return min(ratio + 1.0, 1.0 - ratio) / 2.0


def fold_inner(ratios, k, offset, metrics):
    """Fold column ``k`` of the inner ratios (``(m, N)``) into the minima at ``offset``."""
    for i in range(ratios.shape[0]):
        metrics[offset + i] = sticky_min(metrics[offset + i], inner_margin(ratios[i, k]))


def inner_edge(ratios, k):
    """Return the PPC's step (2..n) whose inner funnel column ``k`` has at its edge, or 0.

    At its edge: a margin below ``STALL_MARGIN`` (or not finite); of several, the
    smallest. A run that failed there failed at that funnel's edge.
    """
    step, low = 0, math.inf
    for i in range(ratios.shape[0]):
        value = inner_margin(ratios[i, k])
        if value != value:
            return i + 2
        if value < STALL_MARGIN and value < low:
            step, low = i + 2, value
    return step


def fold_sample(t, u, v, held):
    """Fold a sample at ``t``: the held commands ``u`` and delivered ``v`` (length p each).

    ``held`` (the first ``COUNT + 2 p`` entries of the :class:`Metric` layout, started
    by :func:`start_metrics`) keeps the peaks of ``|u_j|`` and ``|v_j|`` and the exact
    energy of the held commands, ``sum_k |u_k|^2 (t_{k+1} - t_k)``, up to this sample;
    :func:`end_held` adds the last hold's.
    """
    p = u.size
    u2 = 0.0
    for j in range(p):
        o_u, o_v = Metric.COUNT + j, Metric.COUNT + p + j
        held[o_u] = sticky_max(held[o_u], abs(u[j]))
        held[o_v] = sticky_max(held[o_v], abs(v[j]))
        u2 += u[j] * u[j]
    if held[Metric.POINTS] > 0:
        held[Metric.ENERGY] += held[Metric.PREV_U2] * (t - held[Metric.PREV_T])
    held[Metric.PREV_U2] = u2
    held[Metric.PREV_T] = t
    held[Metric.POINTS] += 1.0


def end_held(held, p, t_end, metrics):
    """Take a sampled run's commands' metrics from its samples (``held``), if it has any.

    The peaks of ``|u_j|`` are the samples' (every point's command is one of them); of
    ``|v_j|`` the larger of the samples' and the points' (on a ramp ``v_j`` moves between
    samples); the energy is the held commands' own, to ``t_end`` (or to the last sample,
    where a run that failed between output points took samples after its last point).
    """
    if held[Metric.POINTS] == 0:
        return
    for j in range(p):
        o_u, o_v = Metric.COUNT + j, Metric.COUNT + p + j
        metrics[o_u] = sticky_max(held[o_u], metrics[o_u])
        metrics[o_v] = sticky_max(held[o_v], metrics[o_v])
    last = held[Metric.PREV_U2] * (max(t_end, held[Metric.PREV_T]) - held[Metric.PREV_T])
    metrics[Metric.ENERGY] = held[Metric.ENERGY] + last


def fold_margin(value, metrics):
    """Fold one funnel margin into the running minimum (and the non-finite flag)."""
    if not math.isfinite(value):
        metrics[Metric.NONFINITE] = 1.0
    elif value < metrics[Metric.MIN_MARGIN]:
        metrics[Metric.MIN_MARGIN] = value


def start_metrics(metrics):
    """Reset ``metrics``: sums to 0, maxima to ``-inf``, the minimum margin to ``inf``."""
    for k in range(metrics.size):
        metrics[k] = -math.inf
    for k in (Metric.NONFINITE, Metric.SETTLED, Metric.SUM_G2, Metric.ENERGY, Metric.POINTS):
        metrics[k] = 0.0
    metrics[Metric.MIN_MARGIN] = math.inf
    metrics[Metric.PREV_T] = 0.0
    metrics[Metric.PREV_U2] = 0.0


def fold_point(t, gamma, margin, u, v, y, k, n, settle, windows, t_end, metrics):
    """Fold output point ``k``: ``u``, ``v`` are ``(p, N)``, ``y`` is ``(n + estimates, N)``."""
    p = u.shape[0]
    fold_margin(margin, metrics)
    if t >= settle:
        metrics[Metric.SETTLED] += 1.0
        metrics[Metric.SUM_G2] += gamma * gamma
        metrics[Metric.MAX_G] = sticky_max(metrics[Metric.MAX_G], abs(gamma))
    u2 = 0.0
    for j in range(p):
        o_u, o_v = Metric.COUNT + j, Metric.COUNT + p + j
        metrics[o_u] = sticky_max(metrics[o_u], abs(u[j, k]))
        metrics[o_v] = sticky_max(metrics[o_v], abs(v[j, k]))
        u2 += u[j, k] * u[j, k]
    if metrics[Metric.POINTS] > 0:  # the trapezoid rule over the points
        dt = t - metrics[Metric.PREV_T]
        metrics[Metric.ENERGY] += 0.5 * (u2 + metrics[Metric.PREV_U2]) * dt
    metrics[Metric.PREV_U2] = u2
    metrics[Metric.PREV_T] = t
    metrics[Metric.POINTS] += 1.0
    for i in range(n):
        metrics[Metric.MAX_X] = sticky_max(metrics[Metric.MAX_X], abs(y[i, k]))
    for i in range(n, y.shape[0]):
        metrics[Metric.MAX_B] = sticky_max(metrics[Metric.MAX_B], y[i, k])
    for w in range(windows.size):
        tf = windows[w]
        if tf <= t_end and tf <= t <= tf + FAULT_WINDOW:
            o_w = Metric.COUNT + 2 * p + (n - 1) + w
            metrics[o_w] = sticky_max(metrics[o_w], abs(gamma))


def fold_run(
    t, gamma, margin, u, v, y, step_margin, inner, step_inner, held, n, settle, windows,
    t_end, metrics,
):  # fmt: skip
    """Fold a whole run into ``metrics`` (see :class:`~mtnftc.simulation.engines._layout.Metric`).

    Parameters
    ----------
    t, gamma, margin
        Time, tracking error and funnel margin on the output points, shape ``(N,)``.
    u, v
        Commands and delivered actuator outputs, ``(p, N)``.
    y
        The states folded, ``x`` and the estimates (``[x, betahat_1..n, betahat]`` for the
        paper's controller, ``x`` alone for the baselines), one row each.
    step_margin
        The funnel margin at every accepted step.
    inner, step_inner
        The PPC's inner ratios ``e_i / rho_i`` (steps 2..n, one row each) on the output
        points and at every accepted step; no rows for the other controllers.
    held
        A sampled run's folded samples (:func:`fold_sample`; none taken: a continuous run).
    n, settle, windows, t_end
        States, the settle time, the fault times (for the peak error after each fault,
        over ``FAULT_WINDOW`` seconds), and the end of the run.
    metrics
        Filled in place (layout :class:`~mtnftc.simulation.engines._layout.Metric`).
    """
    start_metrics(metrics)
    offset = Metric.COUNT + 2 * u.shape[0]  # the inner funnels' n - 1 minima, then windows
    for i in range(n - 1):
        metrics[offset + i] = math.inf
    for k in range(t.size):
        fold_point(t[k], gamma[k], margin[k], u, v, y, k, n, settle, windows, t_end, metrics)
        fold_inner(inner, k, offset, metrics)
    for k in range(step_margin.size):
        fold_margin(step_margin[k], metrics)
    for k in range(step_inner.shape[1]):
        fold_inner(step_inner, k, offset, metrics)
    end_held(held, u.shape[0], t_end, metrics)
