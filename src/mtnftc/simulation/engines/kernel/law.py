"""The control law and the closed-loop right-hand side, (1), (14), (20)-(49).

What depends on the scenario's structure (the plant's ``h_{i,k}``, ``l_{i,k}``, the
external fault ``E(x)``, the reference ``y_d`` and its derivatives) is one small
compiled *model* function generated per structure (:mod:`mtnftc.simulation.engines._model`),
called here through its address with the C signature

    void model(double t, double *x, double *p, int64 group, int64 offset,
               int64 flags, double *out)

It fills ``out = [y_d, y_d', .., y_d^(n), h_1..h_{n-1}, l_1..l_n, E, g_1..g_R]`` (the
derivatives, plant, external and switching terms only as ``flags`` asks,
:class:`~mtnftc.simulation.engines._layout.ModelFlag`); after them come the memo slots of
:func:`model_size` (the times of ``y_d`` and of its derivatives, which the model skips
at the time they hold, then ``xi``'s).
Everything else (funnel, MTN layer, backstepping, adaptive laws) is here, written
operation for operation as :mod:`mtnftc.control.backstepping`, so both engines round alike.

The "bundle" of a right-hand side is ``(n, law, sg, fpar, gains, mpar, mo, hd, model)``:
``law = (basis kind, order, on states, with reference, external-fault term, controller)``,
``sg`` the segment's
``(group, offset, external, h', locked sum, controller h', controller locked sum, drive,
held start, segment row, actuators)``: ``drive`` (:class:`~._layout.Drive`)
says how the plant's input is formed, the held start is where a sampled run's held
command and actuator commands start in the state, the row is ``segs[s]`` (a ramp's
slopes, the stuck slots, the ``hbar`` tail) and the actuators ``act[phase]``. The
``h'`` and locked sums in ``sg`` are those at the segment's start without the stuck
values: :func:`plant_terms` and :func:`controller_terms` give them at ``(t, y)``,
``mpar`` the model's constants, ``mo`` and ``hd`` work arrays, ``model`` the address.
"""

import math

import numpy as np
from llvmlite import ir
from numba import carray, types
from numba.extending import intrinsic

from mtnftc.simulation.engines._layout import Act, Drive, Fpar, Gain, ModelFlag, Seg
from mtnftc.simulation.engines.kernel.sampling import saturate


@intrinsic
def data_pointer(typingctx, arr):
    """Return the address of ``arr``'s first element as a typed pointer."""
    if not isinstance(arr, types.Array):
        return None

    def codegen(context, builder, signature, args):
        return context.make_array(signature.args[0])(context, builder, args[0]).data

    return types.CPointer(arr.dtype)(arr), codegen


def bare(a):
    """Return a view of ``a`` that carries no reference count (numba's ``carray``).

    numba counts the references to an array with an atomic (``lock``-prefixed)
    instruction at every assignment and at every argument of an inlined call; in the
    step loop those instructions took a third of a run's time, and in a batch the
    threads fight over the counts of the arrays they share. A view built from the data
    pointer has no count to keep, so each of those operations is a test for NULL.

    The view must not outlive its owner: take it only of a parameter of a function
    that is not inlined (its caller holds the owner for the whole call), and never
    return it.
    """
    return carray(data_pointer(a), a.shape)


@intrinsic
def call_model(typingctx, address, t, x, p, group, offset, flags, out):
    """Call the model function at ``address`` (an int64) with the C signature above."""
    f64p = types.CPointer(types.float64)
    sig = types.void(
        types.int64, types.float64, f64p, f64p, types.int64, types.int64, types.int64, f64p
    )

    def codegen(context, builder, signature, args):
        dbl, i64 = ir.DoubleType(), ir.IntType(64)
        fnty = ir.FunctionType(
            ir.VoidType(),
            [dbl, dbl.as_pointer(), dbl.as_pointer(), i64, i64, i64, dbl.as_pointer()],
        )
        fn = builder.inttoptr(args[0], fnty.as_pointer())
        builder.call(fn, args[1:])
        return context.get_dummy_value()

    return sig, codegen


def model_offsets(n):
    """Return where ``h``, ``l`` and ``E`` start in the model output (``y_d^(k)`` at ``k``)."""
    return n + 1, 2 * n, 3 * n


MEMO_SLOTS = 4  # after the model's terms: the times of y_d and of its derivatives, xi's


def model_size(n, regions):
    """Return the length of the model output (``regions``: the switching's ``g_r`` after E).

    Its last ``MEMO_SLOTS`` entries memoise what depends on time alone: the time at
    which ``y_d`` was last evaluated, the time at which its derivatives were (both set
    by the model, which skips them at the same time again), and the time and value of
    ``xi`` (:func:`xi_at`). A new output array starts them at NaN (:func:`new_output`).
    The stages of a step that share a time (RK45's last stage and the FSAL evaluation,
    both at ``t + h``) then evaluate them once: pure functions of ``t``, the same bits.
    """
    return 3 * n + 1 + regions + MEMO_SLOTS


def new_output(n, regions):
    """Return a model output array with its memo slots empty (NaN equals no time)."""
    return np.full(model_size(n, regions), math.nan)


def model_at(t, y, sg, mpar, mo, model, flags):
    """Call segment ``sg``'s model at ``(t, y)`` into ``mo``, filling what ``flags`` asks."""
    call_model(
        model,
        t,
        data_pointer(y),
        data_pointer(mpar),
        int(sg[0]),
        int(sg[1]),
        flags,
        data_pointer(mo),
    )


def evaluate_regions(t, y, sg, mpar, mo, model):
    """Fill ``mo[3 n + 1 + r]`` with the state-dependent switching's ``g_r`` at ``y``."""
    model_at(t, y, sg, mpar, mo, model, ModelFlag.REGIONS)


def stay_of(mo, n, region, regions, h):
    """Return ``(e, q)`` of :meth:`~.switching.StateSwitching.stay` from ``mo``'s ``g_r``."""
    base = 3 * n + 1
    e, q = math.inf, -1
    if region < regions:
        e = mo[base + region] + h
    for k in range(region):
        value = h - mo[base + k]
        if value < e:
            e, q = value, k
    return e, q


def next_region(mo, n, region, regions, h):
    """Return the region a switch from ``region`` goes to (``reference.next_region``)."""
    _, q = stay_of(mo, n, region, regions, h)
    if q >= 0:
        return q
    base = 3 * n + 1
    for k in range(regions):
        if k != region and mo[base + k] > 0.0:
            return k
    return regions


def evaluate_model(t, y, n, law, sg, mpar, mo, model, plant):
    """Fill ``mo`` at ``(t, y)``: ``y_d`` (and its derivatives if the MTN needs them)."""
    flags = 0
    if law[3]:
        flags += ModelFlag.REF_DERIVS
    if plant:
        flags += ModelFlag.PLANT
        if sg[2] != 0.0:
            flags += ModelFlag.EXTERNAL
    model_at(t, y, sg, mpar, mo, model, flags)


def xi_of(t, fpar):
    """Return the performance function ``xi(t)``, (9)."""
    return (fpar[Fpar.XI_0] - fpar[Fpar.XI_INF]) * math.exp(-fpar[Fpar.A] * t) + fpar[Fpar.XI_INF]


def xi_at(t, fpar, mo):
    """Return ``xi(t)`` (:func:`xi_of`), memoised in the model output's last two slots."""
    k = mo.size - 2
    if t != mo[k]:
        mo[k + 1] = xi_of(t, fpar)
        mo[k] = t
    return mo[k + 1]


def margin_of(lam, fpar):
    """Return the funnel margin for ``lambda = gamma / xi`` (NaN stays NaN)."""
    s_min, s_max = fpar[Fpar.S_MIN], fpar[Fpar.S_MAX]
    if lam != lam:
        return math.nan
    return min(lam + s_min, s_max - lam) / (s_min + s_max)


def event_margin(lam, fpar):
    """Return the funnel margin for the event test: -1 where it is not finite."""
    value = margin_of(lam, fpar)
    return value if math.isfinite(value) else -1.0


def mtn_add(chi, order, kind, acc, hd):
    """Add input ``chi`` to the running ``S^T S`` of the MTN layer; return the new sum.

    ``pure``: ``S^T S = sum_inputs sum_{k=1..m} chi^(2k)``, additive over inputs.
    ``full``: ``S^T S = sum_{d=1..m} h_d(chi_1^2, ..)``, the complete homogeneous
    symmetric polynomials, updated one input at a time in ``hd`` (``hd[0] = 1``).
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
        hd[d] += c2 * hd[d - 1]
        total += hd[d]
    return total


def grid_add(chi, kind, m, fpar, hd):
    """Add input ``chi`` to the ``S^T S`` of an RBF (``kind`` 2) or fuzzy (3) grid network.

    ``m`` centres ``fpar[CENTRES:]``, width ``fpar[WIDTH]``; the norm is a product over the
    inputs (:mod:`mtnftc.control.approximators`), kept in ``hd[0]`` (and the fuzzy denominator's
    product in ``hd[1]``). Returns the new ``S^T S``.
    """
    w = fpar[Fpar.WIDTH]
    w2 = w * w
    if kind == 2:
        total = 0.0
        for k in range(m):
            d = chi - fpar[Fpar.CENTRES + k]
            total += math.exp(-2.0 * (d * d / w2))
        hd[0] *= total
        return hd[0]
    nearest = math.inf
    for k in range(m):
        d = chi - fpar[Fpar.CENTRES + k]
        nearest = min(nearest, d * d / w2)
    num, den = 0.0, 0.0
    for k in range(m):
        d = chi - fpar[Fpar.CENTRES + k]
        mu = math.exp(-(d * d / w2 - nearest))
        num += mu * mu
        den += mu
    hd[0] *= num
    hd[1] *= den
    return hd[0] / (hd[1] * hd[1])


def over(x, d, inv):
    """Return ``x / d``, as ``x * inv`` where ``inv = 1 / d`` is exact (the same bits)."""
    return x * inv if inv != 0.0 else x / d


def basis_add(chi, law, fpar, acc, hd):
    """Add input ``chi`` to step i's running ``S^T S``: the MTN (kinds 0, 1) or a grid network."""
    if law[0] <= 1:
        return mtn_add(chi, law[1], law[0], acc, hd)
    return grid_add(chi, law[0], law[1], fpar, hd)


def ppc_first(t, y, fpar, gains, mo):
    """Return the PPC's ``(gamma, lambda, alpha_1)``: step 1 on the scenario's funnel."""
    gamma = y[0] - mo[0]
    lam = gamma / xi_of(t, fpar)
    s_min, s_max = fpar[Fpar.S_MIN], fpar[Fpar.S_MAX]
    z = 0.5 * math.log((lam + s_min) / (s_max - lam)) - fpar[Fpar.Z_OFFSET]  # (11), (14)
    return gamma, lam, -gains[0, Gain.K] * (2.0 * z)


def ppc_ratio(t, y, i, alpha, gains):
    """Return ``e_i / rho_i(t)`` of the PPC's step ``i + 1`` (``e_i = x_i - alpha_{i-1}``)."""
    r_inf = gains[i, Gain.RHO_INF]
    rho = (gains[i, Gain.RHO0] - r_inf) * math.exp(-gains[i, Gain.DECAY] * t) + r_inf
    return (y[i] - alpha) / rho


def ppc_alpha(ratio, i, gains):
    """Return ``alpha_i = -k_i ln((1 + ratio) / (1 - ratio))`` of the PPC's step ``i + 1``."""
    return -gains[i, Gain.K] * math.log((1.0 + ratio) / (1.0 - ratio))


def ppc_law(t, y, n, fpar, gains, mo):
    """Evaluate the PPC baseline (:mod:`~.baselines`); return ``(gamma, lambda, v0)``."""
    gamma, lam, alpha = ppc_first(t, y, fpar, gains, mo)
    for i in range(1, n):
        alpha = ppc_alpha(ppc_ratio(t, y, i, alpha, gains), i, gains)
    return gamma, lam, alpha


def ppc_ratios(t, y, n, fpar, gains, mo, out, k):
    """Write the PPC's inner ``e_i / rho_i`` (steps 2..n) into ``out[:, k]`` (``ppc_law``'s).

    ``mo`` holds ``y_d``. Past a funnel's edge the ratio is still written, and the
    later steps' are NaN (their ``alpha`` is not finite).
    """
    _, _, alpha = ppc_first(t, y, fpar, gains, mo)
    for i in range(1, n):
        ratio = ppc_ratio(t, y, i, alpha, gains)
        out[i - 1, k] = ratio
        alpha = ppc_alpha(ratio, i, gains)


def pid_law(t, y, n, fpar, mo, dy, row):
    """Evaluate the PID baseline, its states' rates into ``dy[row, n:]``; return as above."""
    gamma = y[0] - mo[0]
    derivative = (gamma - y[n + 1]) / fpar[Fpar.TF]
    dy[row, n] = gamma
    dy[row, n + 1] = derivative
    v0 = -(fpar[Fpar.KP] * gamma + fpar[Fpar.KI] * y[n] + fpar[Fpar.KD] * derivative)
    return gamma, gamma / xi_of(t, fpar), v0


def control_law(t, y, n, law, chp, cls, fpar, gains, mo, hd, dy, row):
    """Evaluate the control law and the adaptive laws (48), (49) into ``dy[row, n:]``.

    ``mo`` holds ``y_d`` and, if the MTN inputs need them, its derivatives. Returns
    ``(gamma, lambda, v0)``. ``z_i`` and ``S_i^T S_i`` stay scalars: each step needs
    only its own, and the MTN sum grows input by input. ``law[5]`` picks the baselines
    instead (1: PPC, 2: PID).
    """
    if law[5] == 1:
        return ppc_law(t, y, n, fpar, gains, mo)
    if law[5] == 2:
        return pid_law(t, y, n, fpar, mo, dy, row)
    kind, order, on_states, with_ref, external, _ = law
    y_d = mo[0]
    gamma = y[0] - y_d
    xi = xi_at(t, fpar, mo)
    lam = gamma / xi
    s_min, s_max = fpar[Fpar.S_MIN], fpar[Fpar.S_MAX]
    zeta = 0.5 * math.log((lam + s_min) / (s_max - lam))  # (11)
    eta = 0.5 / xi * (1.0 / (lam + s_min) + 1.0 / (s_max - lam))  # (12)
    z = zeta - fpar[Fpar.Z_OFFSET]  # (14)
    if kind == 1:
        hd[0] = 1.0
        for d in range(1, order + 1):
            hd[d] = 0.0
    elif kind >= 2:  # the products of a grid network
        hd[0], hd[1] = 1.0, 1.0
    acc = 0.0
    if with_ref:
        acc = basis_add(y_d, law, fpar, acc, hd)
    v_n = 0.0
    for i in range(n):
        acc = basis_add(y[i] if on_states else z, law, fpar, acc, hd)
        if with_ref:
            acc = basis_add(mo[i + 1], law, fpar, acc, hd)
        c, inv = gains[i, Gain.C], gains[i, Gain.INV_2C2]
        g = gains[i, Gain.MU] * z + over(z * y[n + i] * acc, 2.0 * c * c, inv)
        rate = over(z * z * acc, 2.0 * c * c, inv)
        dy[row, n + i] = -gains[i, Gain.LAMBDA] * y[n + i] + rate  # (49)
        if i == n - 1:
            v_n = -(g + cls) / chp  # (45)
        else:
            q_m = fpar[Fpar.Q_M]
            alpha = -g / (q_m * eta) if i == 0 else -g / q_m  # (20), (28), (36)
            z = y[i + 1] - alpha  # (14)
    v_f = 0.0  # without the external-fault term (an ablation): no (46), no (48)
    dy[row, 2 * n] = 0.0
    if external:
        c_f, b_f = fpar[Fpar.C_F], y[2 * n]
        v_f = -(z + over(z * b_f * acc, c_f * c_f, fpar[Fpar.INV_CF2])) / (2.0 * chp)  # (46)
        rate = over(z * z * acc, 2.0 * c_f * c_f, fpar[Fpar.INV_2CF2])
        dy[row, 2 * n] = -fpar[Fpar.LAMBDA_F] * b_f + rate  # (48)
    return gamma, lam, v_n + v_f


def rhs_call(t, y, dy, row, n, law, sg, fpar, gains, mpar, mo, hd, model):
    """Return :func:`closed_loop_rhs` as a call of its own (numba does not inline it).

    For what evaluates the right-hand side once per piece or per interpolant (the first
    step, the initial-step probe, DOP853's extra stages): each inlined copy of the
    right-hand side is compiled again, and the driver's compile time is part of the
    test suite's budget. The step's stages inline it.
    """
    return closed_loop_rhs(t, y, dy, row, n, law, sg, fpar, gains, mpar, mo, hd, model)


def law_call(t, y, n, law, chp, cls, fpar, gains, mo, hd, dy, row):
    """Return :func:`control_law` as a call of its own (a sample, a capture, the signals)."""
    return control_law(t, y, n, law, chp, cls, fpar, gains, mo, hd, dy, row)


def effect(act_q, j, t, y, base):
    """Return actuator ``j``'s ``(w, lock)`` at ``t``: ``v = w u + lock`` before saturation (5).

    ``w(t) = W + W_RATE (t - T0)``; a stuck actuator's lock is its slot's value in ``y``
    (the slots start at ``base``).
    """
    w = act_q[j, Act.W] + act_q[j, Act.W_RATE] * (t - act_q[j, Act.T0])
    lock = act_q[j, Act.LOCK]
    slot = act_q[j, Act.SLOT]
    if slot >= 0.0:
        lock += y[base + int(slot)]
    return w, lock


def delivered(u, act_q, j, t, y, base):
    """Return what actuator ``j`` delivers at ``t`` for command ``u``: (5) with ``Act.SAT``.

    ``sat(w u + lock)`` (the output saturates), or with ``Act.SAT_ON_COMMAND`` set
    ``w sat(u) + lock`` (the command saturates, the fault acts after it).
    """
    w, lock = effect(act_q, j, t, y, base)
    if act_q[j, Act.SAT_ON_COMMAND] != 0.0:
        return w * saturate(u, act_q[j, Act.SAT]) + lock
    return saturate(w * u + lock, act_q[j, Act.SAT])


def plant_terms(t, y, sg):
    """Return the plant's ``h'`` and locked sum (8) at ``(t, y)``: a ramp, the stuck values."""
    row, act_q = sg[9], sg[10]
    h_prime = sg[3] + row[Seg.H_PRIME_RATE] * (t - row[Seg.START])
    locked = sg[4]
    base = int(row[Seg.STUCK_AT])
    if base > 0:
        for j in range(act_q.shape[0]):
            if act_q[j, Act.SLOT] >= 0.0:
                locked += row[Seg.HBAR + j] * y[base + int(act_q[j, Act.SLOT])]
    return h_prime, locked


def controller_terms(t, y, sg):
    """Return the controller's ``h'`` and locked sum (8) at ``(t, y)`` (``plant_terms``'s)."""
    row = sg[9]
    h_prime = sg[5] + row[Seg.CTRL_H_PRIME_RATE] * (t - row[Seg.START])
    locked = sg[6]
    base = int(row[Seg.STUCK_AT])
    if base > 0:
        p = sg[10].shape[0]
        for j in range(p):
            slot = row[Seg.HBAR + p + j]
            if slot >= 0.0:
                locked += row[Seg.HBAR + j] * y[base + int(slot)]
    return h_prime, locked


def actuator_sum(t, y, sg, v0, held):
    """Return ``sum_j hbar_{n_j,k} v_j``, each ``v_j`` clipped at its saturation.

    The commands are ``u_j = rho_j v0``, or (``held >= 0``) the held ones ``y[held + 1 + j]``.
    """
    row, act_q = sg[9], sg[10]
    base = int(row[Seg.STUCK_AT])
    total = 0.0
    for j in range(act_q.shape[0]):
        u = y[held + 1 + j] if held >= 0 else act_q[j, Act.RHO] * v0
        total += row[Seg.HBAR + j] * delivered(u, act_q, j, t, y, base)
    return total


def closed_loop_rhs(t, y, dy, row, n, law, sg, fpar, gains, mpar, mo, hd, model):
    """Write the closed-loop ``dy/dt`` at ``(t, y)`` into ``dy[row]``; return ``lambda``.

    The plant (1): ``x_i' = h_i x_{i+1} + l_i``, ``x_n' = (h' v0 + locked sum) + l_n``
    (+ ``E(x)`` once the external fault is on), with ``sum_j hbar_j v_j`` written as (8);
    with saturation that sum actuator by actuator; sampled (``Drive.HELD``) the held
    commands' sum, no control law, and zero rates for the controller's and held states.
    The stuck slots' values (from ``Seg.STUCK_AT`` on) have zero rates.
    """
    evaluate_model(t, y, n, law, sg, mpar, mo, model, True)
    if sg[7] == Drive.HELD:
        lam = (y[0] - mo[0]) / xi_at(t, fpar, mo)
        for i in range(n, y.size):
            dy[row, i] = 0.0
        drive = actuator_sum(t, y, sg, 0.0, int(sg[8]))
    else:
        chp, cls = controller_terms(t, y, sg)
        _, lam, v0 = control_law(t, y, n, law, chp, cls, fpar, gains, mo, hd, dy, row)
        if sg[7] == Drive.PLAIN:
            hp, ls = plant_terms(t, y, sg)
            drive = hp * v0 + ls
        else:
            drive = actuator_sum(t, y, sg, v0, -1)
        base = int(sg[9][Seg.STUCK_AT])
        if base > 0:
            for i in range(base, y.size):
                dy[row, i] = 0.0
    o_h, o_l, o_e = model_offsets(n)
    for i in range(n - 1):
        dy[row, i] = mo[o_h + i] * y[i + 1] + mo[o_l + i]
    dy[row, n - 1] = drive + mo[o_l + n - 1]
    if sg[2] != 0.0:
        dy[row, n - 1] += mo[o_e]
    return lam
