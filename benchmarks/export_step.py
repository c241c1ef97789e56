"""Time one call of the exported controllers' ``step``, C and Python, side by side.

For each scenario: export it in both languages, build a C driver that calls
``NAME_step`` a million times (the state moving slightly, the mode alternating, the
estimates reset so that they stay bounded), and call the Python module's ``step``
20,000 times; print the median of 7 (C) and 5 (Python) repetitions per call.

With ``--set K=V`` (repeatable) each scenario is timed a second time with the settings,
in fault phase ``--phase Q``, on the row below: e.g. a ramp and a stuck actuator, to see
what ``h'(t)`` and the stuck sum cost beside the constant tables.

Usage::

    python benchmarks/export_step.py [SCENARIO ...] [--set K=V ... --phase Q]
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import mtnftc

DRIVER = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <time.h>
#include "bench.h"
int main(void)
{
    bench_state s;
    double x[BENCH_N], u[BENCH_P], acc = 0.0;
    int i, k, r;
    for (i = 0; i < BENCH_N; ++i) x[i] = X0[i];
    for (r = 0; r < 7; ++r) {
        struct timespec a, b;
        bench_init(&s);
        clock_gettime(CLOCK_MONOTONIC, &a);
        for (k = 0; k < 1000000; ++k) {
            x[0] = X0[0] + 1e-9 * k;
            if (bench_step(k * 1e-6, x, 1 + k % BENCH_MODES, PHASE, &s, u)) return 1;
            acc += u[0];
            for (i = 0; i < BENCH_N; ++i) s.betahat[i] = 0.1;
            s.betahat_F = 0.1;
        }
        clock_gettime(CLOCK_MONOTONIC, &b);
        printf("%.3f\n", ((b.tv_sec - a.tv_sec) * 1e9 + (b.tv_nsec - a.tv_nsec)) / 1e6);
    }
    fprintf(stderr, "%g\n", acc);
    return 0;
}
"""


def c_ns(sc, folder: Path, phase: int = 0) -> float:
    """Median ns per ``bench_step`` call, -O2."""
    mtnftc.export(sc, "c", folder, prefix="bench", force=True)  # timed, not judged
    x0 = ", ".join(repr(float(v)) for v in sc.plant.x0)
    head = f"static const double X0[] = {{{x0}}};\nenum {{ PHASE = {phase} }};\n"
    (folder / "driver.c").write_text(head + DRIVER)
    cc = shutil.which("cc") or shutil.which("gcc")
    exe = folder / "driver"
    cmd = [cc, "-std=c99", "-O2", str(folder / "driver.c"), str(folder / "bench.c")]
    subprocess.run([*cmd, "-I", str(folder), "-lm", "-o", str(exe)], check=True)
    out = subprocess.run([str(exe)], check=True, capture_output=True, text=True).stdout
    return statistics.median(float(v) for v in out.split())


def python_us(sc, folder: Path, phase: int = 0) -> float:
    """Median microseconds per ``step`` call of the Python module."""
    mtnftc.export(sc, "python", folder, prefix="bench_py", force=True)  # timed, not judged
    sys.path.insert(0, str(folder))
    try:
        import bench_py as m
    finally:
        sys.path.pop(0)
    del sys.modules["bench_py"]
    x, state, times = list(sc.plant.x0), m.init(), []
    for _ in range(5):
        start = time.perf_counter()
        for k in range(20_000):
            m.step(k * 1e-6, x, 1 + k % m.MODES, phase, state)
            state.betahat, state.betahat_F = [0.1] * m.N, 0.1
        times.append((time.perf_counter() - start) / 20_000 * 1e6)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenarios", nargs="*", default=["paper-example-1", "demo-4state"])
    parser.add_argument("--set", action="append", default=[], metavar="K=V")
    parser.add_argument("--phase", type=int, default=0)
    args = parser.parse_args()
    print("| scenario | C step [ns] | Python step [us] | ratio |\n|---|---|---|---|")
    for name in args.scenarios:
        rows = [(name, mtnftc.load_scenario(name), 0)]
        if args.set:
            label = f"{name} --set {' '.join(args.set)} (phase {args.phase})"
            rows.append((label, mtnftc.load_scenario(name, args.set), args.phase))
        for label, sc, phase in rows:
            with tempfile.TemporaryDirectory() as tmp:
                c = c_ns(sc, Path(tmp) / "c", phase)
                py = python_us(sc, Path(tmp) / "py", phase)
            print(f"| {label} | {c:.0f} | {py:.2f} | {py * 1e3 / c:.0f} |")


if __name__ == "__main__":
    main()
