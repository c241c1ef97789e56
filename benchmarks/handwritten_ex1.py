"""A hand-written baseline: the paper's Example 1 as a competent user would code it.

One scalar right-hand side ``f(t, y)`` (``math`` module, Python floats) for the state
``[x1, x2, x3, betahat_1, betahat_2, betahat_3, betahat_F]`` of the closed loop of
``src/mtnftc/scenarios/paper-example-1.toml``, integrated by
``scipy.integrate.solve_ivp(method="RK45", rtol=1e-6, atol=1e-9)`` restarted at every
switching instant and fault time, and sampled on the 0.01 s output grid (``t_eval``
per segment). The equations (``src/mtnftc/controller.py``, ``docs/paper.md``):

* plant, mode k: ``x_i' = h_{i,k}(x) x_{i+1} + l_{i,k}(x)`` (i = 1, 2),
  ``x_3' = sum_j hbar_{k,j} v_j + l_{3,k}(x) + E(x)``, with ``E = x1 x2 x3`` from 25 s;
* actuators: ``u_j = rho_j v0``; ``v_j = w_j u_j``, or ``vbar_j`` once locked (15 s);
* funnel (9)-(14): ``xi = (xi_0 - xi_inf) e^{-a t} + xi_inf``, ``lam = gamma / xi``,
  ``zeta = ln((lam + s_min) / (s_max - lam)) / 2``, ``eta = d zeta / d gamma``,
  ``z_1 = zeta - ln(s_min / s_max) / 2``;
* pure MTN basis of order 2 on ``z_1..z_i``: ``S_i^T S_i = sum_{j<=i} (z_j^2 + z_j^4)``;
* ``g_i = mu_i z_i + z_i betahat_i S_i^T S_i / (2 c_i^2)``, ``alpha_1 = -g_1 / (q_m eta)``,
  ``alpha_2 = -g_2 / q_m``, ``z_{i+1} = x_{i+1} - alpha_i``;
* ``v_n = -(g_3 + locked sum) / h'``, ``v_F = -(z_3 + z_3 betahat_F S_3^T S_3 / c_F^2) / (2 h')``,
  ``v0 = v_n + v_F``, with the fault-aware ``h'`` and locked sum (8) of the mode and
  fault phase in force, computed from the data below;
* ``betahat_i' = -Lambda_i betahat_i + z_i^2 S_i^T S_i / (2 c_i^2)``,
  ``betahat_F' = -Lambda_F betahat_F + z_3^2 S_3^T S_3 / (2 c_F^2)``;
* switching: periodic, dwell 4 s, modes 1, 2, 1, 2, ...

Usage::

    python benchmarks/handwritten_ex1.py

times :func:`run` (median of 3) and checks it against
``mtnftc.simulate(mtnftc.load_scenario("paper-example-1"), engine="reference")``.
"""

from __future__ import annotations

import itertools
import math
import statistics
import sys
import time

import numpy as np
from scipy.integrate import solve_ivp

# -- the data of paper-example-1.toml ------------------------------------------------------

X0 = (0.01, 0.1, 0.1)
HBAR = ((4.0, 2.0), (2.0, 1.0))  # mode 1, mode 2
RHO = (1.0, 1.0)
FAULT_TIME = 15.0  # actuator 1 loses half its effectiveness, actuator 2 locks at 10
W = ((1.0, 1.0), (0.5, 1.0))  # w_j before, after the fault
LOCKED = ((False, False), (False, True))
VBAR = (0.0, 10.0)
E_TIME = 25.0  # the external fault E = x1 x2 x3
XI_0, XI_INF, A, S_MIN, S_MAX = 3.0, 0.2, 1.0, 0.8, 1.0
Q_M = 0.8
MU = (15.0, 8.0, 5.0)
C = (1.0, 1.0, 1.0)
LAMBDA = (1.0, 1.0, 1.0)
C_F, LAMBDA_F = 1.0, 1.0
DWELL, SEQUENCE = 4.0, (1, 2)
T_FINAL, OUTPUT_DT, RTOL, ATOL = 50.0, 0.01, 1e-6, 1e-9


def h_prime(mode: int, phase: int) -> float:
    """Return h'_{n,k} = sum over unlocked j of w_j hbar_{k,j} rho_j, (8)."""
    hbar, w, locked = HBAR[mode - 1], W[phase], LOCKED[phase]
    return sum(w[j] * hbar[j] * RHO[j] for j in range(2) if not locked[j])


def locked_sum(mode: int, phase: int) -> float:
    """Return the sum over locked j of hbar_{k,j} vbar_j, (8)."""
    hbar, locked = HBAR[mode - 1], LOCKED[phase]
    return sum(hbar[j] * VBAR[j] for j in range(2) if locked[j])


def make_rhs(mode: int, phase: int, external: bool):
    """Return the right-hand side ``f(t, y)`` of the closed loop on one smooth segment."""
    hb1, hb2 = HBAR[mode - 1]
    w1, w2 = W[phase]
    lock1, lock2 = LOCKED[phase]
    vbar1, vbar2 = VBAR
    rho1, rho2 = RHO
    hp = h_prime(mode, phase)
    lsum = locked_sum(mode, phase)
    mu1, mu2, mu3 = MU
    k1, k2, k3 = (1.0 / (2.0 * c * c) for c in C)  # 1 / (2 c_i^2)
    lam1, lam2, lam3 = LAMBDA
    kf, kf2 = 1.0 / (C_F * C_F), 1.0 / (2.0 * C_F * C_F)
    z1_shift = 0.5 * math.log(S_MIN / S_MAX)
    exp, log, sin, cos = math.exp, math.log, math.sin, math.cos
    first = mode == 1

    def f(t, y):
        x1, x2, x3, b1, b2, b3, bf = y.tolist()
        # funnel and error transform, (9)-(14)
        xi = (XI_0 - XI_INF) * exp(-A * t) + XI_INF
        gamma = x1 - 0.5 * (sin(0.5 * t) + sin(0.25 * t))
        lam = gamma / xi
        lo, hi = lam + S_MIN, S_MAX - lam
        eta = 0.5 / xi * (1.0 / lo + 1.0 / hi)
        z1 = 0.5 * log(lo / hi) - z1_shift
        # backstepping with the pure order-2 MTN on z_1..z_i
        q = z1 * z1
        s1 = q + q * q
        g1 = mu1 * z1 + z1 * b1 * s1 * k1
        z2 = x2 + g1 / (Q_M * eta)
        q = z2 * z2
        s2 = s1 + q + q * q
        g2 = mu2 * z2 + z2 * b2 * s2 * k2
        z3 = x3 + g2 / Q_M
        q = z3 * z3
        s3 = s2 + q + q * q
        g3 = mu3 * z3 + z3 * b3 * s3 * k3
        v0 = -(g3 + lsum) / hp - (z3 + z3 * bf * s3 * kf) / (2.0 * hp)  # (45), (46)
        # actuators (5), (6)
        v1 = vbar1 if lock1 else w1 * rho1 * v0
        v2 = vbar2 if lock2 else w2 * rho2 * v0
        # plant, mode k
        if first:
            dx1 = (0.1 * cos(x1) + 0.8) * x2 + 0.1 * x1 * sin(x1)
            dx2 = x3 + 0.2 * x1 * x1 * x2
            dx3 = hb1 * v1 + hb2 * v2 + 0.2 * x2 * x3 * x3
        else:
            dx1 = (0.1 * sin(x1) + 1.0) * x2 + 0.2 * x1 * cos(x1)
            dx2 = x3 + 0.1 * x1 * x2 * x2
            dx3 = hb1 * v1 + hb2 * v2 + 0.1 * x2 * x2 * x3
        if external:
            dx3 += x1 * x2 * x3
        return [
            dx1,
            dx2,
            dx3,
            -lam1 * b1 + z1 * z1 * s1 * k1,  # (49)
            -lam2 * b2 + z2 * z2 * s2 * k2,
            -lam3 * b3 + z3 * z3 * s3 * k3,
            -LAMBDA_F * bf + z3 * z3 * s3 * kf2,  # (48)
        ]

    return f


def segments(t_final: float = T_FINAL) -> list[tuple[float, float, int, int, bool]]:
    """Return the smooth segments ``(start, end, mode, phase, external)`` of [0, t_final]."""
    edges = {DWELL * i for i in range(1, int(t_final / DWELL) + 1)}
    edges |= {FAULT_TIME, E_TIME}
    edges = [0.0, *sorted(t for t in edges if 0.0 < t < t_final), t_final]
    out = []
    for start, end in itertools.pairwise(edges):
        mode = SEQUENCE[int(start // DWELL) % len(SEQUENCE)]
        out.append((start, end, mode, int(start >= FAULT_TIME), start >= E_TIME))
    return out


def run(t_final: float = T_FINAL) -> tuple[np.ndarray, np.ndarray]:
    """Integrate the closed loop; return the output times ``t`` and the states ``y`` (7, len(t)).

    ``t`` is the output grid ``0, 0.01, ..., t_final`` with the breakpoints (each once:
    the state is continuous); a breakpoint is a grid point in Example 1.
    """
    t, y, _ = _run(t_final)
    return t, y


def _run(t_final: float) -> tuple[np.ndarray, np.ndarray, int]:
    grid = np.linspace(0.0, t_final, max(1, round(t_final / OUTPUT_DT)) + 1)
    y0 = np.array([*X0, 0.0, 0.0, 0.0, 0.0])
    ts, ys, nfev = [], [], 0
    for start, end, mode, phase, external in segments(t_final):
        inner = grid[(grid > start) & (grid < end)]
        # the segment's end too: the next segment starts from it
        t_eval = np.append(inner, end)
        sol = solve_ivp(
            make_rhs(mode, phase, external),
            (start, end),
            y0,
            method="RK45",
            t_eval=t_eval,
            rtol=RTOL,
            atol=ATOL,
        )
        if sol.status != 0:
            raise RuntimeError(f"solve_ivp failed on [{start:g}, {end:g}]: {sol.message}")
        if not ts:
            ts.append(grid[:1])
            ys.append(y0[:, None])
        ts.append(sol.t)
        ys.append(sol.y)
        nfev += sol.nfev
        y0 = sol.y[:, -1]
    return np.concatenate(ts), np.hstack(ys), nfev


def reference_on_grid(result, t: np.ndarray) -> np.ndarray:
    """Return ``y = x1`` of an mtnftc result at the times ``t`` (each of them an output time)."""
    index = np.searchsorted(result.t, t)
    index = np.minimum(index, result.t.size - 1)
    assert np.allclose(result.t[index], t, rtol=0, atol=1e-9), "grid times missing"
    return result["y"][index]


def main() -> int:
    """Time :func:`run` (median of 3) and compare it with mtnftc's reference engine."""
    import mtnftc

    times = []
    for _ in range(3):
        start = time.perf_counter()
        t, y, nfev = _run(T_FINAL)
        times.append(time.perf_counter() - start)
    sc = mtnftc.load_scenario("paper-example-1")
    start = time.perf_counter()
    res = mtnftc.simulate(sc, engine="reference")
    t_ref = time.perf_counter() - start
    diff = float(np.max(np.abs(y[0] - reference_on_grid(res, t))))
    print(f"hand-written solve_ivp, Example 1, t_final = {T_FINAL:g} s:")
    print(
        f"  median of 3: {statistics.median(times):.3f} s ({', '.join(f'{x:.3f}' for x in times)})"
    )
    same = "the same" if nfev == res.n_rhs else "NOT the same"
    print(f"  rhs evaluations {nfev}; reference engine: {res.n_rhs}, {same} ({t_ref:.3f} s)")
    print(f"  max |y1 - y1_reference| on the {t.size}-point grid: {diff:.3g}")
    ok = diff < 1e-5 and res.status == "completed"
    print("agreement: OK" if ok else "agreement: FAILED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
