"""Benchmark the compiled engine against SciPy with a Python right-hand side.

Everything is measured side by side in one run, on one machine:

1. per scenario (Example 1, Example 2, demo-4state), default tolerances: the compiled
   engine (warm: integration alone, and the whole ``simulate`` call), the reference
   engine, a plain ``solve_ivp`` of the same closed loop with its Python
   right-hand side (restarted at every breakpoint), and python-control's
   ``input_output_response`` on the same closed loop; the accuracy of each against
   a reference-engine run at ``rtol = 1e-10``; steps and right-hand-side evaluations;
2. the cost of one compiled right-hand-side evaluation against a flop count;
3. the first run of a structure in a fresh cache (code generation + numba compile),
   a fresh process on a warm disk cache, and a second run with new numbers;
4. a batch of 1,000 variants of Example 1 through ``simulate_many`` on 2 threads,
   against serial reference runs (estimated from a sample).

Usage::

    python benchmarks/run.py [--out benchmarks/RESULTS.md] [--quick]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import scipy
import scipy.integrate as si

import mtnftc
from mtnftc.closed_loop import ClosedLoop
from mtnftc.engines.compiled import integrate_compiled, load_kernel
from mtnftc.engines.reference import output_grid

SCENARIOS = ("paper-example-1", "paper-example-2", "demo-4state")
TIGHT = {"rtol": 1e-10, "atol": 1e-13}


def timed(fn, repeat: int) -> tuple[float, object]:
    """Return the median wall time of ``repeat`` calls and the last result."""
    times, out = [], None
    for _ in range(repeat):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), out


def _grid_of(loop: ClosedLoop, seg) -> np.ndarray:
    o = loop.scenario.simulation
    grid = output_grid(o.t_final, o.output_dt)
    inner = grid[(grid > seg.start) & (grid < seg.end)]
    return np.concatenate([[seg.start], inner, [seg.end]])


def plain_solve_ivp(loop: ClosedLoop) -> tuple[np.ndarray, np.ndarray, int]:
    """The baseline: solve_ivp segment by segment with the Python closed-loop RHS."""
    o = loop.scenario.simulation
    y, ts, ys, nfev = loop.initial_state(), [], [], 0
    for seg in loop.segments():
        sol = si.solve_ivp(
            lambda t, y, seg=seg: loop.rhs(t, y, seg),
            (seg.start, seg.end),
            y,
            rtol=o.rtol,
            atol=o.atol,
            t_eval=_grid_of(loop, seg),
        )
        y, nfev = sol.y[:, -1], nfev + sol.nfev
        ts.append(sol.t)
        ys.append(sol.y[0])
    return np.concatenate(ts), np.concatenate(ys), nfev


def python_control(loop: ClosedLoop) -> tuple[np.ndarray, np.ndarray]:
    """python-control's input_output_response on the same closed loop, per segment."""
    import control

    o = loop.scenario.simulation
    y, ts, ys = loop.initial_state(), [], []
    for index, seg in enumerate(loop.segments()):
        system = control.nlsys(
            lambda t, x, u, params, seg=seg: loop.rhs(t, x, seg),
            None,
            inputs=0,
            states=loop.dim,
            outputs=loop.dim,
            name=f"segment{index}",
        )
        resp = control.input_output_response(
            system,
            _grid_of(loop, seg),
            0.0,
            y,
            solve_ivp_kwargs={"rtol": o.rtol, "atol": o.atol},
            solve_ivp_method="RK45",
        )
        y = resp.states[:, -1]
        ts.append(resp.time)
        ys.append(resp.states[0])
    return np.concatenate(ts), np.concatenate(ys)


def max_diff(t, y, tight) -> float:
    """Max |y - y_tight| on the output grid (breakpoint duplicates removed)."""
    _, first = np.unique(t, return_index=True)
    _, first_tight = np.unique(tight.t, return_index=True)
    return float(np.max(np.abs(y[first] - tight["y"][first_tight])))


def scenario_rows(name: str, repeat: int) -> dict:
    """Time every engine on one scenario and measure its accuracy."""
    sc = mtnftc.load_scenario(name)
    loop = ClosedLoop(sc)
    mtnftc.simulate(sc, engine="compiled")  # compile (or load) first: warm timings only
    row = {"name": name, "t_final": sc.simulation.t_final, "n": sc.n, "p": sc.p, "s": sc.s}
    row["engine_s"], traj = timed(lambda: integrate_compiled(loop), 3 * repeat + 5)
    row["simulate_s"], com = timed(lambda: mtnftc.simulate(sc, engine="compiled"), repeat + 2)
    row["reference_s"], ref = timed(lambda: mtnftc.simulate(sc, engine="reference"), repeat)
    row["baseline_s"], (bt, by, bfev) = timed(lambda: plain_solve_ivp(loop), repeat)
    try:
        row["control_s"], (ct, cy) = timed(lambda: python_control(loop), 1)
    except ImportError:
        row["control_s"], ct, cy = float("nan"), None, None
    tight = mtnftc.simulate(sc, engine="reference", **TIGHT)
    row["err_compiled"] = max_diff(com.t, com["y"], tight)
    row["err_reference"] = max_diff(ref.t, ref["y"], tight)
    row["err_baseline"] = max_diff(bt, by, tight)
    row["err_control"] = max_diff(ct, cy, tight) if ct is not None else float("nan")
    row.update(
        steps=com.n_steps,
        rejected=com.n_rejected,
        rhs=com.n_rhs,
        ref_rhs=ref.n_rhs,
        baseline_rhs=bfev,
        status=com.status,
        traj_steps=traj.n_steps,
    )
    row["rhs_ns"] = rhs_cost_ns(sc)
    row["flops"] = flop_estimate(sc)
    return row


def rhs_cost_ns(sc) -> float:
    """Nanoseconds per compiled right-hand-side evaluation, in a compiled loop."""
    import numba

    from mtnftc.engines._packing import pack

    module, packed = load_kernel(sc).module, pack(sc)
    rhs_row, workspace = module.rhs_row, module.new_workspace  # the integrator's form

    @numba.njit
    def loop(y, fpar, ipar, seg, count):
        n = (y.size - 1) // 2
        ws = workspace(n, ipar[1])
        out = np.empty((1, y.size))
        acc = 0.0
        for i in range(count):
            rhs_row(0.5 + 1e-7 * i, y, n, seg, fpar, ipar, ws, out, 0)
            acc += out[0, 0]
        return acc

    args = (packed.y0 + 0.01, packed.fpar, packed.ipar, packed.segs[-1])
    loop(*args, 10)
    seconds, _ = timed(lambda: loop(*args, 1_000_000), 5)
    return seconds * 1e3  # 1e6 calls: s -> ns per call


def flop_estimate(sc) -> int:
    """Rough flops of one evaluation: arithmetic counted by SymPy, libm calls as 20 each."""
    import sympy as sp

    def ops(expr) -> int:
        calls = sum(1 for _ in sp.preorder_traversal(expr) if isinstance(_, sp.Function))
        return int(sp.count_ops(expr)) + 19 * calls

    mode = sc.plant.modes[-1]
    plant = sum(ops(e) for e in (*mode.h, *mode.l))
    external = ops(sc.plant.external_fault.E) if sc.plant.external_fault else 0
    n, m = sc.n, sc.controller.basis.order
    # exp + 2 log (60), ~14 for the funnel, per step: MTN 2m + gains/adaptive law ~14.
    controller = 60 + 14 + n * (2 * m + 14) + 10
    return plant + external + ops(sc.reference.y_d) + controller + 3 * n


def first_run_costs() -> dict:
    """First run in a fresh cache, a fresh process on that cache, new numbers in-process."""
    code = (
        "import time, mtnftc; t = time.perf_counter(); "
        "sc = mtnftc.load_scenario('paper-example-1'); "
        "r = mtnftc.simulate(sc, engine='compiled'); print(time.perf_counter() - t)"
    )
    out = {}
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "MTNFTC_CACHE_DIR": cache}
        for key in ("fresh_cache_s", "warm_disk_s"):
            text = subprocess.run(
                [sys.executable, "-c", code], env=env, check=True, capture_output=True, text=True
            ).stdout
            out[key] = float(text.split()[-1])
    sc = mtnftc.load_scenario("paper-example-1")
    kernel = load_kernel(sc)
    before = kernel.compilations()
    other = replace(
        sc,
        controller=replace(sc.controller, mu=(12.0, 6.0, 4.0)),
        actuators=replace(
            sc.actuators,
            faults=(mtnftc.LossOfEffectiveness(1, 11.0, 0.6), mtnftc.LockInPlace(2, 17.0, 6.0)),
        ),
        switching=mtnftc.RandomSwitching(2.0, 6.0, seed=3),
    )
    out["new_numbers_s"], _ = timed(lambda: mtnftc.simulate(other, engine="compiled"), 1)
    out["recompiled"] = kernel.compilations() != before
    return out


def batch_costs(count: int, sample: int) -> dict:
    """simulate_many over random variants of Example 1 against serial reference runs."""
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
    start = time.perf_counter()
    mtnftc.simulate_many(base, {k: v[:2] for k, v in params.items()}, threads=2)
    first = time.perf_counter() - start
    seconds, batch = timed(lambda: mtnftc.simulate_many(base, params, threads=2), 1)
    serial = []
    for i in range(sample):
        sc = replace(
            base,
            switching=mtnftc.RandomSwitching(2.0, 6.0, seed=i),
            actuators=replace(
                base.actuators,
                faults=(
                    mtnftc.LossOfEffectiveness(
                        1,
                        params["actuators.faults[0].time"][i],
                        params["actuators.faults[0].w"][i],
                    ),
                    mtnftc.LockInPlace(
                        2,
                        params["actuators.faults[1].time"][i],
                        params["actuators.faults[1].value"][i],
                    ),
                ),
            ),
        )
        t, _ = timed(lambda sc=sc: mtnftc.simulate(sc, engine="reference"), 1)
        serial.append(t)
    statuses = {s: int(np.sum(batch["status"] == s)) for s in set(batch["status"])}
    return {
        "count": count,
        "seconds": seconds,
        "first_call_s": first,
        "statuses": statuses,
        "serial_each_s": float(np.mean(serial)),
        "sample": sample,
        "steps_mean": float(np.mean(batch["n_steps"])),
    }


def machine() -> str:
    """One paragraph on the machine and the versions."""
    import numba

    model = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        import control

        ctl = control.__version__
    except ImportError:
        ctl = "not installed"
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return (
        f"{model}, nproc = {os.cpu_count()}, load average {load:.2f} at the start; "
        f"Python {platform.python_version()}, NumPy {np.__version__}, "
        f"SciPy {scipy.__version__}, "
        f"numba {numba.__version__}, python-control {ctl}; mtnftc {mtnftc.__version__}."
    )


def report(rows: list, first: dict, batch: dict, header: str) -> str:
    """The Markdown report."""
    lines = [
        header,
        "",
        "### Single runs (default tolerances rtol 1e-6, atol 1e-9)",
        "",
        "| scenario | n,p,s | horizon | compiled engine | compiled simulate() | reference "
        "| plain solve_ivp | python-control | baseline / compiled engine "
        "| baseline / compiled simulate() |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['name']} | {r['n']},{r['p']},{r['s']} | {r['t_final']:g} s "
            f"| {r['engine_s'] * 1e3:.2f} ms | {r['simulate_s'] * 1e3:.1f} ms "
            f"| {r['reference_s']:.2f} s | {r['baseline_s']:.2f} s | {r['control_s']:.2f} s "
            f"| **{r['baseline_s'] / r['engine_s']:.0f}x** "
            f"| {r['baseline_s'] / r['simulate_s']:.0f}x |"
        )
    lines += [
        "",
        "### Accuracy against the reference engine at rtol 1e-10 (max |y - y_tight| "
        "on the output grid), steps and right-hand-side cost",
        "",
        "| scenario | compiled | reference | plain solve_ivp | python-control | steps "
        "(rejected) | RHS evals compiled / reference / baseline | ns per RHS "
        "(compiled, in a loop) | engine ns per RHS incl. integrator "
        "| flops per RHS (est.) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['name']} | {r['err_compiled']:.2e} | {r['err_reference']:.2e} "
            f"| {r['err_baseline']:.2e} | {r['err_control']:.2e} "
            f"| {r['steps']} ({r['rejected']}) | {r['rhs']} / {r['ref_rhs']} / "
            f"{r['baseline_rhs']} | {r['rhs_ns']:.0f} | {r['engine_s'] / r['rhs'] * 1e9:.0f} "
            f"| ~{r['flops']} |"
        )
    lines += [
        "",
        "### Compilation (paper-example-1)",
        "",
        f"- first run in a fresh cache directory, new process (code generation + numba "
        f"compile + run): {first['fresh_cache_s']:.1f} s",
        f"- new process, warm disk cache (load + run): {first['warm_disk_s']:.2f} s",
        f"- same process, same structure, new gains / fault times / switching seed: "
        f"{first['new_numbers_s'] * 1e3:.1f} ms, recompiled: {first['recompiled']}",
        "",
        f"### Batch: {batch['count']} random variants of paper-example-1 (switching seeds, "
        "fault times and severities), simulate_many on 2 threads",
        "",
        f"- first simulate_many call (loads or compiles the parallel kernel): "
        f"{batch['first_call_s']:.1f} s",
        f"- {batch['count']} variants: {batch['seconds']:.2f} s = "
        f"**{batch['count'] / batch['seconds']:.0f} variants/s** "
        f"(mean {batch['steps_mean']:.0f} steps each); statuses {batch['statuses']}",
        f"- serial reference engine: {batch['serial_each_s']:.2f} s per variant (mean of "
        f"{batch['sample']}), so {batch['count']} would take about "
        f"{batch['serial_each_s'] * batch['count'] / 60:.0f} min: ratio "
        f"**{batch['serial_each_s'] * batch['count'] / batch['seconds']:.0f}x**",
    ]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, help="also write the report here")
    parser.add_argument("--quick", action="store_true", help="fewer repeats and variants")
    args = parser.parse_args()
    header = f"Machine: {machine()}"
    print(header, flush=True)
    repeat = 1 if args.quick else 3
    rows = []
    for name in SCENARIOS:
        rows.append(scenario_rows(name, repeat))
        print(f"  {rows[-1]}", flush=True)
    first = first_run_costs()
    batch = batch_costs(100 if args.quick else 1000, 2 if args.quick else 5)
    text = report(rows, first, batch, header)
    print(text)
    if args.out:
        args.out.write_text(
            "# Benchmark results\n\nOutput of `python benchmarks/run.py` (latest run).\n\n" + text
        )


if __name__ == "__main__":
    main()
