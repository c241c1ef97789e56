"""The compiled engine's results as hashes: a speed change must leave every bit as it was.

Each run of :func:`runs` (both paper examples, and the 4-state demo: RK45, DOP853, RK4
with a fixed step, a sampled run, a saturated one, stuck faults with a ramp, state-
dependent switching, the PPC and PID baselines, a run that leaves the funnel, and a
batch) is reduced to the sha256 of the bytes of every array of its result: ``t``, every
named series, ``step_t``, the step margins, the counts, the status and the metrics
(JSON, floats by ``repr``). ``benchmarks/result_hashes.json`` holds the expected hashes.

Usage::

    python benchmarks/result_hashes.py           # check against result_hashes.json
    python benchmarks/result_hashes.py --write   # record them (only before a change)
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

import mtnftc
from mtnftc.control.baselines import PIDController, PPCController
from mtnftc.scenario.files import scenario_from_dict, scenario_to_dict
from mtnftc.system.implementation import Implementation

EXPECTED = Path(__file__).with_name("result_hashes.json")
EXAMPLES = ("paper-example-1", "paper-example-2")
STATE = {  # a region on x1 and x2 (both examples have them), hysteresis and a dwell time
    "kind": "state",
    "regions": [{"mode": 2, "when": "x1 + 0.5*x2 > 0.2"}, {"mode": 1}],
    "hysteresis": 0.035,
    "min_dwell": 0.3,
}
STUCK = [
    {"actuator": 1, "kind": "loss_of_effectiveness", "time": 1.5, "w": 0.35, "ramp": 2.0},
    {"actuator": 2, "kind": "loss_of_effectiveness", "time": 0.5, "w": 0.6},
    {"actuator": 2, "kind": "stuck", "time": 2.0},
]


def _edited(sc: mtnftc.Scenario, **sections) -> mtnftc.Scenario:
    data = scenario_to_dict(sc)
    for key, value in sections.items():
        if key == "faults":
            data["actuators"]["faults"] = value
        else:
            data[key] = value
    return scenario_from_dict(data, f"{sc.name} (edited)")


def runs() -> dict:
    """Return ``{label: scenario}`` of the single runs hashed."""
    out = {}
    for name in EXAMPLES:
        sc = mtnftc.load_scenario(name)
        k = name[-1]
        out[f"ex{k} RK45"] = sc
        out[f"ex{k} DOP853"] = sc.with_options(method="DOP853", t_final=20.0)
        out[f"ex{k} RK4 dt"] = sc.with_options(method="RK4", dt=2e-3, t_final=8.0)
        out[f"ex{k} sampled"] = replace(
            sc, implementation=Implementation(sample_time=0.01)
        ).with_options(t_final=5.0)
        out[f"ex{k} sampled measured"] = replace(
            sc,
            implementation=Implementation(
                sample_time=0.005, saturation=30.0, rate_limit=500.0, noise=0.001, noise_seed=3
            ),
        ).with_options(t_final=2.0)
        out[f"ex{k} saturated"] = replace(
            sc, implementation=Implementation(saturation=12.0)
        ).with_options(t_final=20.0)
        out[f"ex{k} stuck"] = _edited(sc, faults=STUCK).with_options(t_final=6.0)
        out[f"ex{k} state switching"] = _edited(sc, switching=STATE).with_options(t_final=15.0)
        ppc = PPCController(k=tuple(2.0 * 4.0**i for i in range(sc.n)))
        out[f"ex{k} ppc"] = replace(sc, controller=ppc).with_options(t_final=20.0)
        pid = PIDController(kp=40.0, ki=5.0, kd=3.0, tf=0.01)
        out[f"ex{k} pid"] = replace(sc, controller=pid).with_options(t_final=20.0)
        weak = replace(sc.controller, mu=(0.3,) * sc.n)
        out[f"ex{k} funnel left"] = replace(sc, controller=weak).with_options(t_final=20.0)
    out["demo-4state RK45"] = mtnftc.load_scenario("demo-4state")
    return out


def _digest(*arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        if isinstance(a, str):
            h.update(a.encode())
        else:
            a = np.ascontiguousarray(a)
            h.update(str((a.dtype, a.shape)).encode())
            h.update(a.tobytes())
    return h.hexdigest()


def _metrics_text(metrics: dict) -> str:
    return json.dumps(metrics, sort_keys=True, default=repr)


def result_hash(res) -> str:
    """Return the hash of one result: every array, the counts, the status, the metrics."""
    series = [res[name] for name in res.names]
    counts = np.array([res.n_steps, res.n_rejected, res.n_rhs], np.int64)
    return _digest(
        res.status, res.message, ",".join(res.names), res.t, *series, res.step_t,
        res.step_margin, counts, _metrics_text(res.metrics),
    )  # fmt: skip


def batch_hash() -> str:
    """Return the hash of a small batch (``simulate_many``: the driver's ``run_many``)."""
    sc = mtnftc.load_scenario("paper-example-1").with_options(t_final=10.0)
    batch = mtnftc.simulate_many(sc, {"controller.mu[0]": [9.0, 15.0, 22.0]}, threads=1)
    arrays = []
    inputs = {"fault_time", "external_fault_time"}  # the variants' fault times, not results
    for name in sorted(set(batch.metrics) - inputs):
        values = np.asarray(batch.metrics[name])
        arrays += [name, values.astype(str) if values.dtype.kind in "OU" else values]
    return _digest(*arrays)


def all_hashes() -> dict:
    """Return ``{label: hash}`` of every run."""
    out = {}
    for label, sc in runs().items():
        res = mtnftc.simulate(sc, engine="compiled")
        out[label] = f"{result_hash(res)} {res.status} {res.n_rhs}"
    out["batch"] = batch_hash()
    return out


def main() -> int:
    """Check (or, with ``--write``, record) the hashes."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", action="store_true", help="record the hashes")
    args = parser.parse_args()
    hashes = all_hashes()
    if args.write:
        EXPECTED.write_text(json.dumps(hashes, indent=1) + "\n", encoding="utf-8")
        print(f"wrote {len(hashes)} hashes to {EXPECTED}")
        return 0
    expected = json.loads(EXPECTED.read_text(encoding="utf-8"))
    bad = [k for k in expected if hashes.get(k) != expected[k]]
    for label, value in hashes.items():
        print(f"{'ok  ' if label not in bad else 'DIFF'} {label}: {value}")
    print("all identical" if not bad else f"{len(bad)} differ: {', '.join(bad)}")
    return 0 if not bad and set(hashes) == set(expected) else 1


if __name__ == "__main__":
    sys.exit(main())
