"""Time simulate_many's preparation and the whole batch of benchmarks/run.py's batch_rate.

The preparation (building, checking and packing the variants, in Python) is serial and
runs before the parallel compiled call; its CPU time per variant (``time.thread_time``,
steady on a loaded machine) is the figure to watch, the batch's wall rate the goal.

    python benchmarks/batch_prepare.py [--count 1000] [--repeat 5] [--run] [--profile]

Prints medians over the repeats; ``--run`` also times the whole batch (prepare + run)
and, from the CPU times, the rate the batch would reach on idle cores.
"""

from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import replace

import numpy as np

import mtnftc
from mtnftc.batch import prepare_many, run_prepared


def batch(count: int) -> tuple:
    """Return run.py's batch_rate scenario and parameters (random Example 1 variants)."""
    base = replace(
        mtnftc.load_scenario("paper-example-1"), switching=mtnftc.RandomSwitching(2.0, 6.0, seed=0)
    )
    rng = np.random.default_rng(2026)
    params = {
        "switching.seed": np.arange(count),
        "actuators.faults[0].time": rng.uniform(5.0, 25.0, count),
        "actuators.faults[1].time": rng.uniform(5.0, 25.0, count),
        "actuators.faults[0].w": rng.uniform(0.3, 1.0, count),
        "actuators.faults[1].value": rng.uniform(-10.0, 10.0, count),
    }
    return base, params


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=1000)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--run", action="store_true", help="also run the batch")
    parser.add_argument("--profile", action="store_true", help="cProfile one preparation")
    args = parser.parse_args()
    base, params = batch(args.count)
    mtnftc.simulate_many(base, {k: v[:2] for k, v in params.items()}, threads=args.threads)
    cpu, wall, rates, run_cpu = [], [], [], []
    for _ in range(args.repeat):
        t0, c0 = time.perf_counter(), time.thread_time()
        prepared = prepare_many(base, params)
        cpu.append(time.thread_time() - c0)
        wall.append(time.perf_counter() - t0)
        if args.run:
            p0 = time.process_time()
            run_prepared(prepared, args.threads)
            run_cpu.append(time.process_time() - p0)
            rates.append(args.count / (time.perf_counter() - t0))
    ms = 1e3 / args.count
    print(
        f"prepare: {statistics.median(cpu) * ms:.3f} ms CPU per variant (min "
        f"{min(cpu) * ms:.3f}), {statistics.median(wall) * ms:.3f} ms wall"
    )
    if rates:
        run, prep = statistics.median(run_cpu) * ms, statistics.median(cpu) * ms
        print(
            f"batch: {statistics.median(rates):.0f} variants/s (max {max(rates):.0f}); the run "
            f"{run:.2f} ms CPU per variant over all threads, so on {args.threads} idle cores "
            f"about {1e3 / (prep + run / args.threads):.0f} variants/s"
        )
    if args.profile:
        import cProfile
        import pstats

        profile = cProfile.Profile()
        profile.runcall(prepare_many, base, params)
        pstats.Stats(profile).sort_stats("cumulative").print_stats(30)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
