"""The hand-specialised kernels of ``benchmarks/hand_kernels.py`` against the engine.

Each kernel is an independent implementation of one built-in closed loop (its
equations and SciPy's RK45 written out by hand); it must take exactly the driver's
steps and evaluations and give its output points, accepted steps and metrics to
1e-12 relative. Short horizons that still cross every kind of segment boundary: the
switching instants, the actuator-fault times and the external-fault time. The
kernels are compiled without numba's inlining (``HAND_KERNELS_INLINE=never``): the
same floating-point operations in a third of the compile time.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import RK45

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "hand_kernels.py"


@pytest.fixture(scope="module")
def hk():
    mp = pytest.MonkeyPatch()
    mp.setenv("HAND_KERNELS_INLINE", "never")
    spec = importlib.util.spec_from_file_location("hand_kernels_under_test", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    try:
        spec.loader.exec_module(module)
        yield module
    finally:
        sys.modules.pop(spec.name, None)
        mp.undo()


def test_the_literal_coefficients_are_scipys(hk):
    A = [
        [hk.A21],
        [hk.A31, hk.A32],
        [hk.A41, hk.A42, hk.A43],
        [hk.A51, hk.A52, hk.A53, hk.A54],
        [hk.A61, hk.A62, hk.A63, hk.A64, hk.A65],
    ]
    for s, row in enumerate(A, start=1):
        np.testing.assert_array_equal(row, RK45.A[s, :s])
    np.testing.assert_array_equal([0, hk.C2, hk.C3, hk.C4, hk.C5, 1], RK45.C)
    np.testing.assert_array_equal([hk.B1, 0, hk.B3, hk.B4, hk.B5, hk.B6], RK45.B)
    np.testing.assert_array_equal([hk.E1, 0, hk.E3, hk.E4, hk.E5, hk.E6, hk.E7], RK45.E)
    P = [
        [hk.P11, hk.P12, hk.P13, hk.P14],
        [0, 0, 0, 0],
        [0, hk.P32, hk.P33, hk.P34],
        [0, hk.P42, hk.P43, hk.P44],
        [0, hk.P52, hk.P53, hk.P54],
        [0, hk.P62, hk.P63, hk.P64],
        [0, hk.P72, hk.P73, hk.P74],
    ]
    np.testing.assert_array_equal(P, RK45.P)


@pytest.mark.parametrize(
    ("name", "t_final"),
    [("paper-example-1", 26.0), ("paper-example-2", 26.0), ("demo-4state", 16.0)],
)
def test_a_hand_kernel_takes_the_engines_steps_and_gives_its_output(hk, name, t_final):
    row = hk.agreement(name, t_final)
    assert row["status"][:2] == (0, 0) and row["status"][2] == "completed"
    # exactly the engine's accepted steps, rejections and evaluations, in both paths
    assert row["hand (steps, rejected, rhs)"] == row["driver"] == row["simulate"]
    assert row["hand (steps, rejected, rhs)"][1] > 0  # the step controller was exercised
    assert row["same shapes"], row
    # every output point (t and state), every stored step and every metric
    assert row["output rel"] <= 1e-12
    assert row["steps rel"] <= 1e-12
    assert row["metrics rel"] <= 1e-12
    assert row["simulate t, x1 rel"] <= 1e-12
