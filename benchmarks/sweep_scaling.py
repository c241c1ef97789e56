"""Sweep throughput: variants/s of bare simulate_many, a sweep on threads, and on a LocalCluster.

Example 1 (t_final 50 s unless --t-final), its fault time and LoE severity swept:

    python benchmarks/sweep_scaling.py --variants 2000 [--workers 2] [--t-final 50]

Each number is measured once, after a warm-up run that loads the compiled structure
(and, for the cluster, after the workers have started and loaded it).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

import mtnftc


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


def swept(variants: int, t_final: float, chunk: int, workers: int | None) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        warm = spec(4, t_final, chunk)
        mtnftc.sweep(warm, Path(tmp) / "warm", progress=False)
        start = time.perf_counter()
        res = mtnftc.sweep(
            spec(variants, t_final, chunk), Path(tmp) / "run", workers=workers, progress=False
        )
        elapsed = time.perf_counter() - start
        assert res.status == "complete"
        return res.total / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--variants", type=int, default=2000)
    parser.add_argument("--t-final", type=float, default=50.0)
    parser.add_argument("--chunk", type=int, default=256)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    out = {"variants": int(np.ceil(np.sqrt(args.variants))) ** 2, "t_final": args.t_final}
    out["bare_simulate_many_per_s"] = round(bare(args.variants, args.t_final), 1)
    out["sweep_threads_per_s"] = round(swept(args.variants, args.t_final, args.chunk, None), 1)
    # includes starting the cluster and the workers' first load of the structure
    out[f"sweep_localcluster_{args.workers}_per_s"] = round(
        swept(args.variants, args.t_final, args.chunk, args.workers), 1
    )
    out["threads_vs_bare"] = round(out["sweep_threads_per_s"] / out["bare_simulate_many_per_s"], 3)
    out["cluster_vs_threads"] = round(
        out[f"sweep_localcluster_{args.workers}_per_s"] / out["sweep_threads_per_s"], 3
    )
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
