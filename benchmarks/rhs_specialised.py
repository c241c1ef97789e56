"""What specialising the driver's right-hand side for one structure would gain.

    python benchmarks/rhs_specialised.py [--scenarios paper-example-1,...] [--rounds 9]

The driver evaluates the closed-loop right-hand side (``law.closed_loop_rhs``) with the
state size ``n`` and the law's integers (basis kind, MTN order, its inputs, the external
term, the controller) read at run time, so one compiled driver serves every structure.
This script compiles, in this process, two loops over that same function (the driver's
source, :func:`mtnftc.simulation.engines._kernels.driver`'s module):

* ``runtime``: ``n`` and the integers read from the packed ``ipar``, as the driver does
  (``rhs_loop``);
* ``constant``: ``n`` and the integers frozen into the compiled code (closure
  constants), so that numba and LLVM fold the branches on the controller and basis and
  unroll the loops over the steps and the MTN order: what a compile per structure
  could give without a second implementation of the law;

and times a third, the model call alone (``evaluate_model``: ``y_d``, ``h``, ``l``,
``E``), which both make through its address. Each loop evaluates at a new time each
call (so the memo of ``y_d`` never hits), at one state, on the scenario's last
segment. Prints the compile time of each loop and the medians over ``--rounds`` of
thread CPU time per evaluation, the loops alternated in each round; the sums of the
two loops' derivatives must be equal bit for bit.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from numba import njit

import mtnftc
from mtnftc.simulation.engines import _kernels
from mtnftc.simulation.engines._layout import Ipar
from mtnftc.simulation.engines._packing import pack, resolve_method
from mtnftc.simulation.engines.closed_loop import ClosedLoop

K = _kernels.driver().module  # the driver's functions, njit-compiled as the driver is
OPTIONS = {"error_model": "numpy", "nogil": True}


def law_constants(ipar: np.ndarray) -> tuple[int, tuple[int, ...]]:
    """Return ``n`` and the law's integers (``run.law_of``) as Python ints."""
    keys = (Ipar.BASIS, Ipar.ORDER, Ipar.ON_STATES, Ipar.WITH_REF, Ipar.EXTERNAL_TERM)
    return int(ipar[Ipar.N]), tuple(int(ipar[k]) for k in (*keys, Ipar.CONTROLLER))


def make_loops(n_const: int, law_const: tuple[int, ...]):
    """Return the ``runtime``, ``constant`` and model-only loops (not yet compiled)."""
    rhs, new_output, bare = K.closed_loop_rhs, K.new_output, K.bare
    law_of, segment_scalars, evaluate_model = K.law_of, K.segment_scalars, K.evaluate_model

    @njit(**OPTIONS)
    def runtime(count, t, y, fpar, gains, ipar, segs, act, s, mpar, model, dy):
        n = ipar[Ipar.N]
        mo, hd = new_output(n, ipar[Ipar.REGIONS]), np.empty(ipar[Ipar.ORDER] + 1)
        y, fpar, gains, dy, mpar = bare(y), bare(fpar), bare(gains), bare(dy), bare(mpar)
        law, sg = law_of(bare(ipar)), segment_scalars(bare(segs), bare(act), s)
        mo_, hd_, total = bare(mo), bare(hd), 0.0
        for k in range(count):
            rhs(t + 1e-9 * k, y, dy, 0, n, law, sg, fpar, gains, mpar, mo_, hd_, model)
            total += dy[0, 0]
        return total

    @njit(**OPTIONS)
    def constant(count, t, y, fpar, gains, ipar, segs, act, s, mpar, model, dy):
        n, law = n_const, law_const
        mo, hd = new_output(n, ipar[Ipar.REGIONS]), np.empty(law[1] + 1)
        y, fpar, gains, dy, mpar = bare(y), bare(fpar), bare(gains), bare(dy), bare(mpar)
        sg = segment_scalars(bare(segs), bare(act), s)
        mo_, hd_, total = bare(mo), bare(hd), 0.0
        for k in range(count):
            rhs(t + 1e-9 * k, y, dy, 0, n, law, sg, fpar, gains, mpar, mo_, hd_, model)
            total += dy[0, 0]
        return total

    @njit(**OPTIONS)
    def model_only(count, t, y, fpar, gains, ipar, segs, act, s, mpar, model, dy):
        n = ipar[Ipar.N]
        mo_ = bare(new_output(n, ipar[Ipar.REGIONS]))
        law, sg = law_of(bare(ipar)), segment_scalars(bare(segs), bare(act), s)
        y, mpar, total = bare(y), bare(mpar), 0.0
        for k in range(count):
            evaluate_model(t + 1e-9 * k, y, n, law, sg, mpar, mo_, model, True)
            total += mo_[n + 1]
        return total

    return {"runtime": runtime, "constant": constant, "model call": model_only}


def measure(name: str, rounds: int, count: int) -> dict:
    """Return the compile seconds and ns per evaluation of the three loops on ``name``."""
    sc = mtnftc.load_scenario(name)
    loaded = _kernels.load_model(sc)
    loop = ClosedLoop(sc)
    segments = loop.segments()
    p = pack(sc, *resolve_method(sc), loaded.model, segments, loop)
    y, dy = loop.initial_state() + 0.01, np.empty((1, loop.dim))
    args = (0.5, y, p.fpar, p.gains, p.ipar, p.segs, p.act, len(segments) - 1, p.mpar)
    args = (*args, loaded.address, dy)
    loops = make_loops(*law_constants(p.ipar))
    out: dict = {"scenario": name}
    for key, fn in loops.items():
        start = time.perf_counter()
        fn(10, *args)
        out[f"{key} compile s"] = time.perf_counter() - start
    if loops["runtime"](1000, *args) != loops["constant"](1000, *args):
        raise SystemExit(f"{name}: the two right-hand sides differ")
    samples: dict = {key: [] for key in loops}
    for _ in range(rounds):
        for key, fn in loops.items():
            start = time.thread_time()
            fn(count, *args)
            samples[key].append((time.thread_time() - start) / count * 1e9)
    for key, values in samples.items():
        out[f"{key} ns"] = statistics.median(values)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", default="paper-example-1,paper-example-2,demo-4state")
    parser.add_argument("--rounds", type=int, default=9)
    parser.add_argument("--count", type=int, default=300_000)
    args = parser.parse_args()
    print(
        "| scenario | runtime ns | constant ns | runtime / constant | model call ns | "
        "compile runtime / constant s |"
    )
    print("|---|---|---|---|---|---|")
    for name in args.scenarios.split(","):
        r = measure(name, args.rounds, args.count)
        print(
            f"| {name} | {r['runtime ns']:.1f} | {r['constant ns']:.1f} | "
            f"{r['runtime ns'] / r['constant ns']:.3f} | {r['model call ns']:.1f} | "
            f"{r['runtime compile s']:.1f} / {r['constant compile s']:.1f} |"
        )


if __name__ == "__main__":
    main()
