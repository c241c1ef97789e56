"""The falsification study of docs/falsification.md: adversarial switching and fault schedules.

    python benchmarks/falsify_study.py [--budget 128] [--t-final T] [--json study.json]
    python benchmarks/falsify_study.py --part faults --out-dir runs/  # worst cases' folders

On paper-example-1, paper-example-2 and demo-4state, over each scenario's own horizon
(50 s, 50 s, 25 s; ``--t-final`` sets another for all):

``switching``
    The paper's controller under adversarial switching: ``pieces`` dwell times in
    ``[d, 4 d]`` and their modes, for the minimum dwell ``d`` from 4 s down to 0.01 s,
    with pieces enough to switch over the whole horizon at the minimum dwell
    (``ceil(t_final / d) + 1``: 5,001 pieces at 0.01 s over 50 s).
``faults``
    Adversarial fault schedules within Assumption 1 (Assumption 1 bounds the plant's
    gains, not the faults; the faults are those the paper's Remark allows): each fault's
    time in ``[0, 0.8 t_final]``, a loss of effectiveness ``w`` in ``[0.1, 1]``, a lock
    value in ``[-20, 20]``, the external fault's time in ``[0, 0.8 t_final]``; against the
    paper's controller, the fault-unaware one, the no-v_F ablation and the PPC baseline.

Each search runs CMA-ES and uniform random sampling, ``--budget`` simulations each, with
the funnel specification (robustness = min funnel margin).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import tempfile
import time
from pathlib import Path

import mtnftc
from mtnftc.scenario.files import scenario_to_dict, scenario_to_toml
from mtnftc.studies.compare import CONTROLLERS
from mtnftc.studies.falsify.run import run_search
from mtnftc.studies.falsify.spec import falsify_plan_from_dict

SYSTEMS = ("paper-example-1", "paper-example-2", "demo-4state")
DWELLS = (4.0, 1.0, 0.1, 0.01)
STUDY_CONTROLLERS = ("mtn-ftc", "unaware", "no-vF", "ppc")


def horizon(system: str, t_final: float | None) -> float:
    """Return ``t_final``, or the scenario's own horizon if None."""
    if t_final is not None:
        return t_final
    return mtnftc.load_scenario(system).simulation.t_final


def _base(system: str, t_final: float) -> list[str]:
    return [f"simulation.t_final={t_final!r}", "simulation.output_dt=0.05"]


def switching_spec(system: str, dwell: float, t_final: float, budget: int) -> dict:
    pieces = math.ceil(t_final / dwell) + 1  # the whole horizon at the minimum dwell
    return {
        "scenario": system,
        "set": _base(system, t_final),
        "switching": {"pieces": max(pieces, 2), "min_dwell": dwell, "max_dwell": 4 * dwell},
        "optimisers": ["cma", "random"],
        "budget": budget,
        "population": 16,
    }


def fault_params(data: dict, t_final: float) -> list[dict]:
    out = []
    for k, fault in enumerate(data["actuators"]["faults"]):
        out.append({"path": f"actuators.faults[{k}].time", "bounds": [0.0, 0.8 * t_final]})
        if fault["kind"] == "loss_of_effectiveness":
            out.append({"path": f"actuators.faults[{k}].w", "bounds": [0.1, 1.0]})
        if fault["kind"] == "lock_in_place":
            out.append({"path": f"actuators.faults[{k}].value", "bounds": [-20.0, 20.0]})
    if "external_fault" in data["plant"]:
        out.append({"path": "plant.external_fault.time", "bounds": [0.0, 0.8 * t_final]})
    return out


def faults_spec(path: Path, data: dict, t_final: float, budget: int) -> dict:
    return {
        "scenario": str(path),
        "param": fault_params(data, t_final),
        "optimisers": ["cma", "random"],
        "budget": budget,
        "population": 16,
    }


def _row(label: str, res) -> dict:
    per = res.optimisers
    return {
        "case": label,
        "falsified": res.falsified,
        "worst_robustness": res.worst_robustness,
        "worst_status": res.worst_status,
        "worst_optimiser": res.worst_optimiser,
        "worst_message": res.worst_message,
        "cma_best": per["cma"]["best_robustness"],
        "random_best": per["random"]["best_robustness"],
        "cma_to_falsify": per["cma"]["simulations_to_falsify"],
        "random_to_falsify": per["random"]["simulations_to_falsify"],
        "simulations": sum(v["simulations"] for v in per.values()),
        "sims_per_s": round(sum(v["simulations"] for v in per.values()) / res.elapsed, 1),
        "search_overhead": round(res.overhead, 4),
        "seconds": round(res.elapsed, 1),
        "worst_values": res.worst_values,
    }


def _print(row: dict) -> None:
    firsts = f"{row['cma_to_falsify'] or '-'} / {row['random_to_falsify'] or '-'}"
    print(
        f"| {row['case']} | {'yes' if row['falsified'] else 'no'} | "
        f"{row['worst_robustness']:.4g} ({row['worst_status']}) | {row['cma_best']:.4g} | "
        f"{row['random_best']:.4g} | {firsts} | {row['sims_per_s']:g} | "
        f"{100 * row['search_overhead']:.1f} % | {row['seconds']:g} s |",
        flush=True,
    )


def _write(res, out_dir: Path | None, label: str) -> None:
    if out_dir is not None and res.worst_point is not None:
        from mtnftc.studies.falsify.output import write_outputs

        write_outputs(res, out_dir / label.replace(" ", "_").replace(",", ""))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", type=int, default=128)
    parser.add_argument("--t-final", type=float, default=None)
    parser.add_argument("--part", default="switching,faults")
    parser.add_argument("--systems", default=",".join(SYSTEMS))
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--out-dir", type=Path, default=None)
    args = parser.parse_args()
    systems = args.systems.split(",")
    rows: list[dict] = []
    head = (
        "| case | falsified | worst robustness (status) | CMA best | random best | "
        "sims to falsify (CMA / random) | sims/s | overhead | time |\n" + "|---" * 9 + "|"
    )
    start = time.perf_counter()
    if "switching" in args.part:
        print(f"\nadversarial switching, budget {args.budget} per optimiser\n{head}")
        for system in systems:
            for dwell in DWELLS:
                t_final = horizon(system, args.t_final)
                plan = falsify_plan_from_dict(switching_spec(system, dwell, t_final, args.budget))
                res = run_search(plan)
                rows.append(_row(f"{system}, min dwell {dwell:g} s", res))
                _print(rows[-1])
                _write(res, args.out_dir, rows[-1]["case"])
    if "faults" in args.part:
        print(f"\nadversarial fault schedules, budget {args.budget} per optimiser\n{head}")
        with tempfile.TemporaryDirectory() as tmp:
            for system in systems:
                t_final = horizon(system, args.t_final)
                base = mtnftc.load_scenario(system, _base(system, t_final))
                for name in STUDY_CONTROLLERS:
                    sc = CONTROLLERS[name].make(base)
                    path = Path(tmp) / f"{system}-{name}.toml"
                    path.write_text(scenario_to_toml(sc), encoding="utf-8")
                    spec = faults_spec(path, scenario_to_dict(sc), t_final, args.budget)
                    res = run_search(falsify_plan_from_dict(spec))
                    rows.append(_row(f"{system}, {name}", res))
                    _print(rows[-1])
                    _write(res, args.out_dir, rows[-1]["case"])
    print(f"\n{time.perf_counter() - start:.0f} s in all; load average {os.getloadavg()}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2, default=str) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
