"""Sweep throughput: variants/s of bare simulate_many, a sweep on threads, and on a LocalCluster.

Example 1 (t_final 50 s unless --t-final), its fault time and LoE severity swept:

    python benchmarks/sweep_scaling.py --variants 10000 [--workers 2] [--t-final 50] [--repeat 3]
    python benchmarks/sweep_scaling.py --memory 10000,100000,1000000 --memory-t-final 0.5
    python benchmarks/sweep_scaling.py --series 200 --variants 1024 --t-final 50

Each throughput is measured after a warm-up run that loads the compiled structure (the
cluster's includes starting it and the workers' first load of the structure). With
``--repeat R`` the three runs are taken in turn R times (bare, threads, cluster, bare,
...), so that load from other processes falls on all three alike, and the medians and
the median of each round's ratios are reported. The sweeps draw no figures
(``figures=False``): the throughput is of running and writing the variants, and
``figures_s`` reports the figures' time apart. ``--memory`` runs each sweep size in a
fresh process, as ``mtnftc sweep`` does (figures included), and reports its peak
resident memory (``ru_maxrss``), and the line through the two largest extrapolated to
1,000,000 (the measured value when 1,000,000 is among the sizes).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import mtnftc
from mtnftc.studies.sweep.study import write_outputs


def spec(variants: int, t_final: float, chunk: int) -> dict:
    side = int(np.ceil(np.sqrt(variants)))
    return {
        "scenario": "paper-example-1",
        "set": [f"simulation.t_final={t_final}"],
        "chunk": chunk,
        "axis": [
            {
                "path": "actuators.faults[0].time",
                "range": {"start": 1.0, "stop": 40.0, "num": side},
            },
            {"path": "actuators.faults[0].w", "range": {"start": 0.1, "stop": 1.0, "num": side}},
        ],
    }


def bare(variants: int, t_final: float) -> float:
    sc = mtnftc.load_scenario("paper-example-1").with_options(t_final=t_final)
    side = int(np.ceil(np.sqrt(variants)))
    tf, w = np.meshgrid(np.linspace(1.0, 40.0, side), np.linspace(0.1, 1.0, side), indexing="ij")
    params = {"actuators.faults[0].time": tf.ravel(), "actuators.faults[0].w": w.ravel()}
    mtnftc.simulate_many(sc, {k: v[:2] for k, v in params.items()})  # warm-up
    start = time.perf_counter()
    mtnftc.simulate_many(sc, params)
    return tf.size / (time.perf_counter() - start)


def swept(variants: int, t_final: float, chunk: int, workers: int | None) -> tuple[float, float]:
    """Return the sweep's variants/s (no figures) and the seconds its figures then take."""
    with tempfile.TemporaryDirectory() as tmp:
        warm = spec(4, t_final, chunk)
        mtnftc.sweep(warm, Path(tmp) / "warm", progress=False, figures=False)
        start = time.perf_counter()
        res = mtnftc.sweep(
            spec(variants, t_final, chunk),
            Path(tmp) / "run",
            workers=workers,
            progress=False,
            figures=False,
        )
        elapsed = time.perf_counter() - start
        assert res.status == "complete"
        start = time.perf_counter()
        write_outputs(Path(tmp) / "run")
        return res.total / elapsed, time.perf_counter() - start


def series_cost(variants: int, t_final: float, chunk: int, points: int) -> dict:
    """Variants/s of a sweep on threads without and with ``save_series=points``, in turn."""
    with tempfile.TemporaryDirectory() as tmp:
        mtnftc.sweep(spec(4, t_final, chunk), Path(tmp) / "warm", progress=False, figures=False)
        rates = {}
        for name, series in (("without", None), ("with", points)):
            start = time.perf_counter()
            res = mtnftc.sweep(
                spec(variants, t_final, chunk),
                Path(tmp) / name,
                progress=False,
                figures=False,
                save_series=series,
            )
            rates[name] = res.total / (time.perf_counter() - start)
        size = sum(f.stat().st_size for f in (Path(tmp) / "with" / "series").iterdir())
    return {
        "variants": res.total,
        "t_final": t_final,
        "series_points": points,
        "sweep_per_s": round(rates["without"], 1),
        "sweep_with_series_per_s": round(rates["with"], 1),
        "with_vs_without": round(rates["with"] / rates["without"], 3),
        "series_mib": round(size / 2**20, 2),
    }


def peak_rss_mib(variants: int, t_final: float, chunk: int) -> float:
    """Run one sweep in a fresh process; return its peak resident memory in MiB."""
    code = (
        "import json, resource, sys, tempfile; import mtnftc; "
        "sys.path.insert(0, sys.argv[1]); from sweep_scaling import spec; "
        "d = tempfile.mkdtemp(); "
        "mtnftc.sweep(spec(int(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4])), d, "
        "progress=False); "
        "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)"
    )
    args = [str(Path(__file__).parent), str(variants), str(t_final), str(chunk)]
    out = subprocess.run([sys.executable, "-c", code, *args], check=True, capture_output=True)
    return int(out.stdout.split()[-1]) / 1024  # Linux: KiB


def memory(sizes: list[int], t_final: float, chunk: int) -> dict:
    """Peak RSS of sweeps of each size, and its linear extrapolation to 1,000,000 variants."""
    rows = {}
    for n in sizes:
        rows[n] = peak_rss_mib(n, t_final, chunk)
        print(f"{n} variants: {rows[n]:.1f} MiB", file=sys.stderr, flush=True)
    (n1, m1), (n2, m2) = sorted(rows.items())[-2:]
    slope = max((m2 - m1) / (n2 - n1), 0.0)  # flat (or noise below zero): no growth
    out = {
        "memory_t_final": t_final,
        "peak_rss_mib": {str(n): round(m, 1) for n, m in rows.items()},
        "mib_per_1000_variants": round(1000 * slope, 3),
    }
    if 1_000_000 not in rows:
        out["peak_rss_mib_1e6_extrapolated"] = round(m2 + slope * (1_000_000 - n2), 1)
    return out


def throughput(variants: int, t_final: float, chunk: int, workers: int, repeat: int) -> dict:
    """Bare, threads and cluster in turn, ``repeat`` rounds; medians and median ratios."""
    cluster = f"sweep_localcluster_{workers}_per_s"
    runs: dict[str, list[float]] = {"bare_simulate_many_per_s": [], "sweep_threads_per_s": []}
    runs[cluster] = []
    figures = []
    for _ in range(repeat):
        runs["bare_simulate_many_per_s"].append(bare(variants, t_final))
        rate, seconds = swept(variants, t_final, chunk, None)
        runs["sweep_threads_per_s"].append(rate)
        figures.append(seconds)
        # includes starting the cluster and the workers' first load of the structure
        runs[cluster].append(swept(variants, t_final, chunk, workers)[0])
    bare_, threads, dask = (np.asarray(v) for v in runs.values())
    out: dict = {"variants": int(np.ceil(np.sqrt(variants))) ** 2, "t_final": t_final}
    out["rounds"] = {k: [round(x, 1) for x in v] for k, v in runs.items()}
    out.update({k: round(float(np.median(v)), 1) for k, v in runs.items()})
    out["threads_vs_bare"] = round(float(np.median(threads / bare_)), 3)
    out["cluster_vs_threads"] = round(float(np.median(dask / threads)), 3)
    out["figures_s"] = round(float(np.median(figures)), 2)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--variants", type=int, default=2000)
    parser.add_argument("--t-final", type=float, default=50.0)
    parser.add_argument("--chunk", type=int, default=256)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--memory", default="", help="sweep sizes, e.g. 10000,100000")
    parser.add_argument("--memory-t-final", type=float, default=0.5)
    parser.add_argument("--repeat", type=int, default=1, help="rounds of the three runs")
    parser.add_argument("--series", type=int, default=0, help="series cost with N points")
    args = parser.parse_args()
    if args.series:
        out = series_cost(args.variants, args.t_final, args.chunk, args.series)
        print(json.dumps(out, indent=2))
        return
    if args.memory:
        sizes = [int(n) for n in args.memory.split(",")]
        print(json.dumps(memory(sizes, args.memory_t_final, args.chunk), indent=2))
        return
    out = throughput(args.variants, args.t_final, args.chunk, args.workers, args.repeat)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
