"""The compiled right-hand side against the NumPy one (the oracle), at random states.

The two are independent implementations of (1), (14), (20)-(49): the driver's scalar
control law with the generated model, and :meth:`~.closed_loop.ClosedLoop.rhs`.
Gains are drawn away from 0 and 1 so that c versus c^2 and the like would show.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

import mtnftc
from mtnftc.simulation.engines import _kernels
from mtnftc.simulation.engines._packing import pack, resolve_method
from mtnftc.simulation.engines.closed_loop import ClosedLoop

gain = st.floats(0.15, 0.85) | st.floats(1.2, 9.0)


def _compiled_rhs(sc):
    loaded = _kernels.load_model(sc)
    loop = ClosedLoop(sc)
    segments = loop.segments()
    p = pack(sc, *resolve_method(sc), loaded.model, segments)
    rhs_at = _kernels.driver().module.rhs_at

    def f(t, y, s):
        dy = np.empty((1, y.size))
        rhs_at(t, y, p.fpar, p.gains, p.ipar, p.segs, p.act, s, p.mpar, loaded.address, dy)
        return dy[0]

    return loop, segments, f


@settings(max_examples=25, deadline=None)
@given(
    name=st.sampled_from(["paper-example-1", "paper-example-2", "demo-4state"]),
    mu=gain,
    c=gain,
    c_f=gain,
    lam=gain,
    lam_f=gain,
    q_m=st.floats(0.2, 0.5),
    basis=st.sampled_from(["pure", "full"]),
    order=st.integers(1, 4),
    inputs=st.sampled_from(["errors", "states", "errors+reference", "states+reference"]),
    aware=st.booleans(),
    seed=st.integers(0, 2**32 - 1),
)
def test_compiled_rhs_is_the_numpy_rhs(
    name, mu, c, c_f, lam, lam_f, q_m, basis, order, inputs, aware, seed
):
    base = mtnftc.load_scenario(name)
    n = base.n
    sc = replace(
        base,
        controller=replace(
            base.controller,
            mu=tuple(mu * (1 + 0.3 * i) for i in range(n)),
            c=tuple(c * (1 + 0.2 * i) for i in range(n)),
            Lambda=tuple(lam * (1 + 0.1 * i) for i in range(n)),
            c_F=c_f,
            Lambda_F=lam_f,
            q_m=q_m,
            basis=mtnftc.MTNBasis(basis, order),
            inputs=inputs,
            fault_aware=aware,
        ),
    )
    check_random_states(sc, seed, scale=0.05)


def check_random_states(sc, seed: int, scale: float) -> None:
    """Compare the compiled and NumPy right-hand sides at a random state on every segment.

    The states spread by ``scale`` around x(0), estimates > 0, the output inside the
    funnel. Rounding only: where MTN terms reach 1e27 and beyond (high powers of large
    z_i) the two operation orders differ by ~100 ulp, and both overflow to the same
    infinities; a formula error is of order one.
    """
    n = sc.n
    loop, segments, f = _compiled_rhs(sc)
    rng = np.random.default_rng(seed)
    for s, seg in enumerate(segments):
        t = rng.uniform(seg.start, seg.end)
        y = loop.initial_state() + rng.normal(scale=scale, size=loop.dim)
        y[n:] = np.abs(y[n:]) + rng.uniform(0.1, 2.0, size=n + 1)  # estimates > 0
        y[0] = float(sc.reference.evaluate(t)) + 0.3 * sc.funnel.xi(t) * rng.uniform(-1, 1)
        expected = loop.rhs(t, y, seg)
        got = f(t, y, s)
        np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12, err_msg=f"segment {s}")
