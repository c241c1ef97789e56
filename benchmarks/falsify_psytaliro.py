"""Falsification: mtnftc's optimisers against PSY-TaLiRo's, on three problems at one budget.

    python benchmarks/falsify_psytaliro.py [--seeds 10] [--budget 100] [--json out.json]

Two problems on a hand-built system with a known violation region (the test system of
``tests/test_falsify.py``, the saturation raised so that the region is small): two
states, two actuators, ``y_d = 0``; actuator 1 locks at ``value`` in [0, 10] from
``time`` in [0.5, 5.5] s; the fault-aware controller cancels the lock with actuator 2,
which delivers at most 9.5.

``funnel``
    The default specification (the error stays inside the funnel). The robustness is
    1/2 (the funnel's centre) wherever the lock is cancelled, and negative where the
    surplus ``value - 9.5`` drives the error out before ``t_final = 6``: a plateau with
    a small violation region (about 4 % of the box), which no optimiser can descend.
``stl``
    ``always(abs(u2) < 9)``: the robustness is ``9 - value`` (actuator 2 cancels the
    lock), graded, falsified for ``value > 9`` (10 % of the box).
``ppc``
    The counterexample of the study (docs/falsification.md): Example 2 over 20 s under
    the PPC baseline, the adversary choosing both faults' times, the loss ``w``, the lock
    value and the external fault's time; the funnel specification.

Each of mtnftc's optimisers (``mtnftc.falsify``: one batch call per generation for the
funnel, one ``simulate`` per candidate for the STL formula) and PSY-TaLiRo's
(``UniformRandom`` and ``DualAnnealing``, with ``mtnftc.simulate`` as its black box and
the same robustness) runs ``--seeds`` seeds at the budget, stopping at the first run
below 0. Reported per optimiser: the success rate, the median simulations to falsify
(over the successful seeds), and the throughput (simulations per second of wall time).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

import mtnftc
from mtnftc.simulation.batch import _Variants
from mtnftc.studies.falsify.robustness import StlMonitor, funnel_robustness
from mtnftc.studies.falsify.spec import OPTIMISERS

SYSTEM = Path(__file__).with_name("falsify_lock.toml")
LOCK = {"actuators.faults[0].value": (0.0, 10.0), "actuators.faults[0].time": (0.5, 5.5)}
PPC = {  # the study's fault adversary (benchmarks/falsify_study.py) on Example 2
    "actuators.faults[0].time": (0.0, 16.0),
    "actuators.faults[0].w": (0.1, 1.0),
    "actuators.faults[1].time": (0.0, 16.0),
    "actuators.faults[1].value": (-20.0, 20.0),
    "plant.external_fault.time": (0.0, 16.0),
}
PROBLEMS = {"funnel": "funnel", "stl": "always(abs(u2) < 9)", "ppc": "funnel"}
BOUNDS = {"funnel": LOCK, "stl": LOCK, "ppc": PPC}
_SCENARIOS: dict = {}


def scenario_path(problem: str) -> Path:
    """Return the problem's scenario file (Example 2's PPC written once to a temp folder)."""
    if problem != "ppc":
        return SYSTEM
    if "ppc" not in _SCENARIOS:
        from mtnftc.scenario.files import scenario_to_toml
        from mtnftc.studies.compare import CONTROLLERS

        base = mtnftc.load_scenario(
            "paper-example-2", ["simulation.t_final=20", "simulation.output_dt=0.05"]
        )
        folder = Path(tempfile.mkdtemp(prefix="falsify-ppc-"))
        path = folder / "paper-example-2-ppc.toml"
        path.write_text(scenario_to_toml(CONTROLLERS["ppc"].make(base)), encoding="utf-8")
        _SCENARIOS["ppc"] = path
    return _SCENARIOS["ppc"]


def spec(problem: str, budget: int, seed: int, optimiser: str) -> dict:
    return {
        "scenario": str(scenario_path(problem)),
        "param": [{"path": p, "bounds": list(b)} for p, b in BOUNDS[problem].items()],
        "specification": PROBLEMS[problem],
        "optimisers": [optimiser],
        "budget": budget,
        "population": 8,
        "seed": seed,
    }


def run_mtnftc(problem: str, optimiser: str, seeds: int, budget: int) -> dict:
    firsts, sims, seconds, inside = [], 0, 0.0, 0.0
    for seed in range(seeds):
        res = mtnftc.falsify(spec(problem, budget, seed, optimiser), progress=False)
        info = res.optimisers[optimiser]
        firsts.append(info["simulations_to_falsify"])
        sims += info["simulations"]
        seconds += res.elapsed
        inside += res.sim_seconds
    return _row(f"mtnftc {optimiser}", firsts, sims, seconds, 1 - inside / seconds)


def _row(name: str, firsts: list, sims: int, seconds: float, overhead: float | None) -> dict:
    found = [f for f in firsts if f is not None]
    return {
        "optimiser": name,
        "success": f"{len(found)}/{len(firsts)}",
        "median_to_falsify": float(np.median(found)) if found else None,
        "simulations_per_s": round(sims / seconds, 1),
        "search_overhead": None if overhead is None else round(overhead, 4),
    }


class _BlackBox:
    """``mtnftc.simulate`` on one sample: the robustness PSY-TaLiRo minimises."""

    def __init__(self, problem: str):
        self.base = mtnftc.load_scenario(scenario_path(problem))
        self.monitor = (
            None if PROBLEMS[problem] == "funnel" else StlMonitor(PROBLEMS[problem], self.base)
        )
        self.count, self.first, self.sim_seconds = 0, None, 0.0

    def __call__(self, values: dict) -> float:
        start = time.perf_counter()
        sc = _Variants(self.base, {k: [v] for k, v in values.items()}, {}).build(0, 1)[0]
        res = mtnftc.simulate(sc, engine="compiled")
        if self.monitor is None:
            t_final = self.base.simulation.t_final
            rob = funnel_robustness(
                res.status, res.metrics["min_funnel_margin"], res.stop_time, t_final
            )
        else:
            rob = self.monitor.robustness(res)
        self.sim_seconds += time.perf_counter() - start
        self.count += 1
        if rob < 0 and self.first is None:
            self.first = self.count
        return rob


def run_psytaliro(problem: str, which: str, seeds: int, budget: int) -> dict:
    import staliro
    from staliro.optimizers import DualAnnealing, UniformRandom

    firsts, sims, seconds, inside = [], 0, 0.0, 0.0
    for seed in range(seeds):
        box = _BlackBox(problem)
        names = list(BOUNDS[problem])

        @staliro.costfunc
        def cost(inputs, box=box, names=names):
            return box({n: float(inputs.static[n]) for n in names})

        optimiser = UniformRandom(min_cost=0.0) if which == "random" else DualAnnealing(0.0)
        options = staliro.TestOptions(
            static_inputs=dict(BOUNDS[problem]), iterations=budget, runs=1, seed=seed + 1
        )
        start = time.perf_counter()
        staliro.staliro(cost, optimiser, options)
        seconds += time.perf_counter() - start
        firsts.append(box.first)
        sims += box.count
        inside += box.sim_seconds
    return _row(f"PSY-TaLiRo {which}", firsts, sims, seconds, 1 - inside / seconds)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--budget", type=int, default=100)
    parser.add_argument("--problems", default="funnel,stl,ppc")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    for problem in args.problems.split(","):  # load the compiled structures first
        mtnftc.simulate(mtnftc.load_scenario(scenario_path(problem)))
    out: dict = {}
    for problem in args.problems.split(","):
        rows = [run_mtnftc(problem, o, args.seeds, args.budget) for o in OPTIMISERS]
        rows += [run_psytaliro(problem, w, args.seeds, args.budget) for w in ("random", "da")]
        out[problem] = rows
        print(f"\n{problem}: {PROBLEMS[problem]}, budget {args.budget}, {args.seeds} seeds")
        print("| optimiser | falsified | median sims to falsify | sims/s | overhead |")
        print("|---|---|---|---|---|")
        for r in rows:
            med = r["median_to_falsify"]
            over = r["search_overhead"]
            print(
                f"| {r['optimiser']} | {r['success']} | "
                f"{'-' if med is None else f'{med:g}'} | {r['simulations_per_s']:g} | "
                f"{'-' if over is None else f'{100 * over:.1f} %'} |"
            )
    if args.json:
        args.json.write_text(json.dumps(out, indent=2) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
