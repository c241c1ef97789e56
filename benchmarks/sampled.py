"""Sampled-data control on the compiled engine: Example 1 over 50 s at 1, 2, 5 and 10 kHz.

For each sample rate, and for the continuous run beside them: the wall time of
``simulate()`` (median of the rounds, the variants taken in turn within each round),
the accepted steps, rejected steps and right-hand-side evaluations. Each sampled
rate is run twice: as the engine does it (the step size carried over each sample
instant, clipped to the next interval) and with a fresh initial-step selection at
every sample (what a restart per sample would pay), so the two can be compared.

Usage::

    python benchmarks/sampled.py [--rounds 5] [--t-final 50]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from dataclasses import replace

import mtnftc
from mtnftc.system.implementation import Implementation

RATES = (1_000, 2_000, 5_000, 10_000)


def variants(t_final: float) -> list[tuple[str, object, bool]]:
    """Return ``(label, scenario, fresh first step per sample)`` for each case."""
    base = mtnftc.load_scenario("paper-example-1").with_options(
        t_final=t_final, max_steps=4_000_000
    )
    out = [("continuous", base, False)]
    for rate in RATES:
        sc = replace(base, implementation=Implementation(sample_time=1.0 / rate))
        out.append((f"{rate // 1000} kHz", sc, False))
        out.append((f"{rate // 1000} kHz, fresh step", sc, True))
    return out


def run(sc, fresh: bool):
    """Run ``sc`` compiled; ``fresh``: a new initial step at every sample (for comparison)."""
    from mtnftc.simulation.engines import _packing

    if not fresh:
        return mtnftc.simulate(sc, engine="compiled")
    original = _packing._opt

    def opt_fresh(*args):
        opt = original(*args)
        opt[_packing.Opt.FRESH_STEP] = 1.0
        return opt

    _packing._opt = opt_fresh
    try:
        return mtnftc.simulate(sc, engine="compiled")
    finally:
        _packing._opt = original


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--t-final", type=float, default=50.0)
    args = parser.parse_args()
    cases = variants(args.t_final)
    for _, sc, fresh in cases:  # compile and warm up
        run(sc, fresh)
    times: dict[str, list[float]] = {label: [] for label, _, _ in cases}
    results = {}
    for _ in range(args.rounds):
        for label, sc, fresh in cases:
            start = time.perf_counter()
            results[label] = run(sc, fresh)
            times[label].append(time.perf_counter() - start)
    load = os.getloadavg()[0]
    print(
        f"Machine: {platform.processor() or platform.machine()}, nproc = {os.cpu_count()}, "
        f"load average {load:.2f} at the end; Python {platform.python_version()}, "
        f"mtnftc {mtnftc.__version__}; {args.rounds} rounds, medians.\n"
    )
    cont = statistics.median(times["continuous"])
    print(
        "| run | samples | wall (median) | / continuous | steps | rejected | RHS evaluations |"
        " RHS per sample | status |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for label, sc, _ in cases:
        res, wall = results[label], statistics.median(times[label])
        T = sc.implementation.sample_time
        samples = round(sc.simulation.t_final / T) if T else 0
        per = f"{res.n_rhs / samples:.2f}" if samples else "-"
        print(
            f"| {label} | {samples or '-'} | {wall * 1e3:.1f} ms | {wall / cont:.2f} | "
            f"{res.n_steps} | {res.n_rejected} | {res.n_rhs} | {per} | {res.status} |"
        )


if __name__ == "__main__":
    main()
