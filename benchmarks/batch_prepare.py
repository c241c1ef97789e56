"""Time simulate_many's preparation and the whole batch of benchmarks/run.py's batch_rate.

The preparation (building, checking and packing the variants, in Python) costs CPU time
per variant (``time.thread_time``, steadier than wall time on a loaded machine);
simulate_many runs it in a helper thread beside the compiled calls, so the batch's wall
rate is the goal: ``--rate`` measures it against the issue's target, ``0.9 x cores /
(driver call)`` variants per second, the driver call of Example 1 (its bare compiled
call, ``run_packed``) measured in the same rounds.

    python benchmarks/batch_prepare.py [--count 1000] [--repeat 5] [--run] [--profile]
    python benchmarks/batch_prepare.py --rate [--rounds 5] [--count 1000]
    python benchmarks/batch_prepare.py --timeline [--count 1000]

Prints medians over the repeats; ``--run`` also times the batch prepared whole then run
(``prepare_many`` + ``run_prepared``, no overlap) and, from the CPU times, the rate it
would reach on idle cores, and the making of the metrics from the run's records (the
Python work after each compiled call, CPU per variant). ``--rate``: per round, the
driver call (median of 10), then simulate_many and the batch prepared whole, each once,
in turn; medians of the rounds. ``--timeline``: one simulate_many, call by call (start,
wall, the pieces and how far apart the threads ended, what the helper did beside it),
and the cores' time lost, ``threads x wall - CPU``, by where it was lost.
"""

from __future__ import annotations

import argparse
import itertools
import statistics
import threading
import time
from dataclasses import replace

import numpy as np

import mtnftc
from mtnftc.simulation import batch as batch_module
from mtnftc.simulation.batch import _metrics, _rows, _run, prepare_many, run_prepared
from mtnftc.simulation.engines._packing import pack, resolve_method
from mtnftc.simulation.engines.closed_loop import ClosedLoop
from mtnftc.simulation.engines.compiled import load_compiled, run_packed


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


def driver_call() -> tuple[float, float]:
    """Return the wall and CPU seconds of Example 1's bare compiled call, medians of 10."""
    sc = mtnftc.load_scenario("paper-example-1")
    loaded, (tab, step) = load_compiled(sc), resolve_method(sc)
    packed = pack(sc, tab, step, loaded.model, ClosedLoop(sc).segments())
    times, cpu = [], []
    for _ in range(10):
        start, c0 = time.perf_counter(), time.thread_time()
        run_packed(packed, tab, loaded.address)
        times.append(time.perf_counter() - start)
        cpu.append(time.thread_time() - c0)
    return statistics.median(times), statistics.median(cpu)


def rate(count: int, rounds: int, threads: int) -> dict:
    """Return the medians over ``rounds`` of the driver call and both batches' rates."""
    base, params = batch(count)
    mtnftc.simulate_many(base, {k: v[:2] for k, v in params.items()}, threads=threads)
    driver_call()
    samples: dict[str, list[float]] = {k: [] for k in ("driver", "cpu", "pipelined", "whole")}
    samples["batch cpu"] = []
    for _ in range(rounds):
        wall, cpu = driver_call()
        samples["driver"].append(wall)
        samples["cpu"].append(cpu)
        start, c0 = time.perf_counter(), time.process_time()
        mtnftc.simulate_many(base, params, threads=threads)
        samples["pipelined"].append(count / (time.perf_counter() - start))
        samples["batch cpu"].append((time.process_time() - c0) / count)
        start = time.perf_counter()
        run_prepared(prepare_many(base, params), threads)
        samples["whole"].append(count / (time.perf_counter() - start))
    out = {k: statistics.median(v) for k, v in samples.items()}
    out["target"] = 0.9 * threads / out["driver"]
    out["ratios"] = [
        r / (0.9 * threads / d)
        for r, d in zip(samples["pipelined"], samples["driver"], strict=True)
    ]
    return out


def metrics_cpu(prepared, threads: int, repeat: int) -> float:
    """Return the CPU seconds of making a run batch's metrics (rows, then columns), min."""
    b = prepared
    records = _run(b.packed, b.tab, b.address, threads, b.p)
    times = []
    for _ in range(repeat):
        c0 = time.thread_time()
        rows: list = [None] * len(b.variants)
        for i, row in zip(b.valid, _rows(b.variants, b.valid, records, b.label), strict=True):
            rows[i] = row
        _metrics(b.variants, rows, b.p)
        times.append(time.thread_time() - c0)
    return min(times)


def timeline(count: int, threads: int) -> None:
    """Print one simulate_many call by call, and where the cores' time was lost."""
    base, params = batch(count)
    mtnftc.simulate_many(base, {k: v[:2] for k, v in params.items()}, threads=threads)
    calls, pieces, helped = [], [], []
    real_call, real_piece, real_rows = batch_module._call, batch_module._piece, batch_module._rows

    def call(arrays, *args):
        t0, c0 = time.perf_counter(), time.process_time()
        real_call(arrays, *args)
        calls.append((t0, time.perf_counter(), c0, time.process_time(), arrays[0].shape[0]))

    def piece(*args):
        t0 = time.perf_counter()
        real_piece(*args)
        pieces.append((threading.get_ident(), t0, time.perf_counter()))

    def timed(real):  # the helper's work: build, check, pack; the metrics' rows
        def run(*args):
            t0, c0 = time.perf_counter(), time.thread_time()
            out = real(*args)
            helped.append((t0, time.perf_counter(), time.thread_time() - c0))
            return out

        return run

    module, packer, variants = batch_module, batch_module._Packer, batch_module._Variants
    kept = (module._call, module._piece, module._rows, variants.build, packer.check, packer.pack)
    module._call, module._piece, module._rows = call, piece, timed(real_rows)
    variants.build, packer.check, packer.pack = (timed(f) for f in kept[3:])
    try:
        t0, c0 = time.perf_counter(), time.process_time()
        mtnftc.simulate_many(base, params, threads=threads)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    finally:
        module._call, module._piece, module._rows = kept[:3]
        variants.build, packer.check, packer.pack = kept[3:]
    print(f"simulate_many of {count}: wall {wall * 1e3:.1f} ms, CPU {cpu * 1e3:.1f} ms, "
          f"{threads} x wall - CPU = {(threads * wall - cpu) * 1e3:.1f} ms lost")  # fmt: skip
    before, lost_in, spread = t0, 0.0, 0.0
    for start, end, p0, p1, size in calls:
        mine = [q for q in pieces if start <= q[1] <= end]
        ends = {}
        for ident, _, stop in mine:
            ends[ident] = max(ends.get(ident, 0.0), stop)
        apart = max(ends.values()) - min(ends.values()) if len(ends) > 1 else 0.0
        busy = sum(max(0.0, min(b, end) - max(a, start)) for a, b, _ in helped)
        lost_in += threads * (end - start) - (p1 - p0)
        spread += apart
        took = end - start
        print(f"  call of {size:3d} at {(start - t0) * 1e3:7.1f} ms: {took * 1e3:6.1f} ms "
              f"({took / size * 1e3:.2f} per variant), {len(mine):2d} pieces, threads "
              f"ended {apart * 1e3:4.1f} ms apart; the helper busy {busy * 1e3:5.1f} ms; "
              f"{(start - before) * 1e3:4.1f} ms since the call before")  # fmt: skip
        before = end
    first, last = calls[0][0] - t0, t0 + wall - calls[-1][1]
    gaps = sum(b[0] - a[1] for a, b in itertools.pairwise(calls))
    helper = sum(c for _, _, c in helped)
    print(f"  lost: before the first call {first * 1e3:.1f} ms wall, between calls "
          f"{gaps * 1e3:.1f} ms, after the last {last * 1e3:.1f} ms (x {threads} cores, less "
          f"the helper's share); inside the calls {lost_in * 1e3:.1f} ms of core time, of "
          f"which the threads' ends apart {spread * 1e3:.1f} ms")  # fmt: skip
    print(f"  the helper's CPU: {helper * 1e3:.1f} ms = {helper / count * 1e3:.3f} ms per variant")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=1000)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--run", action="store_true", help="also run the batch")
    parser.add_argument("--profile", action="store_true", help="cProfile one preparation")
    parser.add_argument("--rate", action="store_true", help="the batch's rate against the target")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--timeline", action="store_true", help="one batch, call by call")
    args = parser.parse_args()
    if args.timeline:
        timeline(args.count, args.threads)
        return 0
    if args.rate:
        r = rate(args.count, args.rounds, args.threads)
        ratios = " ".join(f"{x:.2f}" for x in r["ratios"])
        idle = r["cpu"] / (0.9 * r["batch cpu"])
        print(
            f"CPU: the driver call {r['cpu'] * 1e3:.2f} ms, simulate_many "
            f"{r['batch cpu'] * 1e3:.2f} ms per variant over all threads: on idle cores "
            f"{idle:.2f} x the target"
        )
        print(
            f"driver call of Example 1: {r['driver'] * 1e3:.2f} ms; target 0.9 x "
            f"{args.threads} / driver = {r['target']:.0f} variants/s\n"
            f"simulate_many: {r['pipelined']:.0f} variants/s = "
            f"{r['pipelined'] / r['target']:.2f} x the target (per round: {ratios})\n"
            f"prepared whole, then run: {r['whole']:.0f} variants/s = "
            f"{r['whole'] / r['target']:.2f} x the target"
        )
        return 0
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
        made = metrics_cpu(prepared, args.threads, args.repeat)
        print(f"metrics: {made * ms:.3f} ms CPU per variant (min of {args.repeat})")
    if args.profile:
        import cProfile
        import pstats

        profile = cProfile.Profile()
        profile.runcall(prepare_many, base, params)
        pstats.Stats(profile).sort_stats("cumulative").print_stats(30)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
