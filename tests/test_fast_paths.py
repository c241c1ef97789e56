"""The driver's fast paths give the bits of its general ones.

RK45 runs with its coefficients as constants (``kernel/rk.py``'s ``rk45_*``), and the
law multiplies by ``1 / (2 c^2)`` where that inverse is exact. Each is checked against
the general path on the same packed run: the tableau loops (the method's kind set to
another one, with RK45's arrays) and the divisions (the inverses set to 0).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

import mtnftc
from mtnftc.control.base import exact_inverse
from mtnftc.simulation.engines._layout import Counter, Fpar, Gain, Ipar
from mtnftc.simulation.engines._packing import pack, resolve_method
from mtnftc.simulation.engines._tableau import Kind
from mtnftc.simulation.engines.closed_loop import ClosedLoop
from mtnftc.simulation.engines.compiled import load_compiled, run_packed


@pytest.mark.parametrize(
    ("d", "inverse"),
    [
        (0.5, 2.0),
        (2.0 * 0.25 * 0.25, 8.0),
        (4.5, 0.0),  # 2 * 1.5^2: not a power of two
        (2.0 * 0.7 * 0.7, 0.0),
        (2.0**-1030, 0.0),  # subnormal: 1 / d overflows
        (2.0**1023, 0.0),  # 1 / d subnormal
        (0.0, 0.0),
        (math.inf, 0.0),
    ],
)
def test_exact_inverse_only_of_powers_of_two(d, inverse):
    assert exact_inverse(d) == inverse
    if inverse:
        rng = np.random.default_rng(3)
        x = rng.standard_normal(1000) * 10.0 ** rng.uniform(-300, 300, 1000)
        np.testing.assert_array_equal(x * inverse, x / d)


def _packed(sc):
    loop = ClosedLoop(sc)
    loaded = load_compiled(sc)
    tab, step = resolve_method(sc)
    return pack(sc, tab, step, loaded.model, loop.segments(), loop), tab, loaded.address


def _used(rec) -> list[np.ndarray]:
    """The filled rows of a record (its buffers are larger), the counters and the info."""
    step_buf, step_seg, out_buf, out_seg, counters, info = rec
    steps, points = counters[Counter.STORED], counters[Counter.OUT]
    return [step_buf[:steps], step_seg[:steps], out_buf[:points], out_seg[:points], counters, info]


def _same_run(a, b):
    (rec_a, metrics_a), (rec_b, metrics_b) = a, b
    for x, y in zip(_used(rec_a), _used(rec_b), strict=True):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(metrics_a, metrics_b)


def test_rk45_with_constant_coefficients_is_the_tableau_loop():
    sc = mtnftc.load_scenario("paper-example-1").with_options(t_final=16.5)
    packed, tab, address = _packed(sc)
    fast = run_packed(packed, tab, address)
    general = replace(packed, ipar=packed.ipar.copy())
    general.ipar[Ipar.METHOD] = Kind.RK4  # the loops over RK45's own arrays
    _same_run(fast, run_packed(general, tab, address))
    assert fast[0][4][Counter.STEPS] > 1000 and fast[0][4][Counter.REJECTED] > 100


def test_the_exact_inverses_give_the_divisions_bits():
    base = mtnftc.load_scenario("paper-example-2").with_options(t_final=16.5)
    ctrl = replace(base.controller, c=(0.5, 0.25), c_F=0.5)  # 2 c^2 = 0.5, 0.125; c_F^2 = 0.25
    packed, tab, address = _packed(replace(base, controller=ctrl))
    assert list(packed.gains[:, Gain.INV_2C2]) == [2.0, 8.0]
    assert (packed.fpar[Fpar.INV_CF2], packed.fpar[Fpar.INV_2CF2]) == (4.0, 2.0)
    fast = run_packed(packed, tab, address)
    gains, fpar = packed.gains.copy(), packed.fpar.copy()
    gains[:, Gain.INV_2C2] = 0.0
    fpar[Fpar.INV_CF2] = fpar[Fpar.INV_2CF2] = 0.0
    _same_run(fast, run_packed(replace(packed, gains=gains, fpar=fpar), tab, address))
