"""Benchmark the compiled engine, side by side in one run on one machine.

1. Warm single runs, default tolerances (RK45, rtol 1e-6, atol 1e-9): the bare driver
   call, the whole ``mtnftc.simulate()`` (result and metrics ready), the reference
   engine, a generic ``solve_ivp`` over ``ClosedLoop.rhs`` and, for Example 1, the
   hand-written baseline of ``benchmarks/handwritten_ex1.py`` (what a user writes);
   accuracy against an rtol-1e-10 run; steps and evaluations; the floor (evaluations
   times the cost of one compiled right-hand side in a loop).
2. Cold start: a new process on a cache folder whose driver is compiled but which has
   never seen the structure (each built-in scenario and a new 4-state file), and once
   the driver's own compilation (a fresh installation).
3. The indirect call: the generated model through its address (the route chosen),
   through a numba first-class function, and inlined as a plain jitted function.
4. A batch of random Example-1 variants through ``simulate_many`` on 2 threads.

Usage::

    python benchmarks/run.py [--out benchmarks/RESULTS.md] [--quick]
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import scipy.integrate as si

import mtnftc
from mtnftc.simulation.engines import _kernels
from mtnftc.simulation.engines._cache import cache_dir
from mtnftc.simulation.engines._packing import pack, resolve_method
from mtnftc.simulation.engines.closed_loop import ClosedLoop
from mtnftc.simulation.engines.compiled import load_compiled, run_packed
from mtnftc.simulation.engines.reference import output_grid
from mtnftc.studies.compare import rhs_nanoseconds

sys.path.insert(0, str(Path(__file__).parent))
import handwritten_ex1

SCENARIOS = ("paper-example-1", "paper-example-2", "demo-4state")
TIGHT = {"rtol": 1e-10, "atol": 1e-13}
NEW_4STATE = """
name = "bench-new-4state"
[plant]
x0 = [0.05, 0.0, 0.0, 0.0]
[[plant.modes]]
h = ["1 + 0.2*sin(x1)", "1", "0.9 + 0.1*cos(x2)"]
l = ["0.1*x1", "0.05*x1*x2", "0.1*sin(x3)", "0.02*x1*x4**2"]
hbar = [3, 1.5]
[[plant.modes]]
h = ["1.1 + 0.1*cos(x1)", "1", "1"]
l = ["0.2*x1**2", "0.1*x2", "0.05*x3*x1", "0.1*tanh(x4)"]
hbar = [2, 2]
[actuators]
rho = [1, 1]
[[actuators.faults]]
actuator = 2
kind = "loss_of_effectiveness"
time = 8.0
w = 0.6
[reference]
y_d = "0.4*sin(0.6*t)"
[funnel]
xi_0 = 2.0
xi_inf = 0.1
a = 1.0
s_min = 1.0
s_max = 1.0
[controller]
q_m = 0.8
mu = [10, 8, 6, 4]
c = [1, 1, 1, 1]
Lambda = [1, 1, 1, 1]
[controller.mtn]
basis = "pure"
order = 2
inputs = "errors"
[switching]
kind = "periodic"
dwell = 3.0
sequence = [1, 2]
[simulation]
t_final = 20.0
"""


def timed(fn, repeat: int) -> tuple[float, object]:
    """Return the median wall time of ``repeat`` calls and the last result."""
    times, out = [], None
    for _ in range(repeat):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), out


def in_rounds(paths: dict, rounds: int) -> dict:
    """Time every path once per round, the paths in turn; return each one's median.

    ``paths`` maps a name to ``(call, calls per round)``: a round times each path's calls
    (their median), and the result is the median over the rounds. Taking the paths in
    turn, rather than each path's repeats together, spreads the other load of a shared
    machine over all of them alike, so that their ratios are measured side by side.
    """
    samples: dict[str, list[float]] = {name: [] for name in paths}
    for _ in range(rounds):
        for name, (call, count) in paths.items():
            samples[name].append(timed(call, count)[0])
    return {name: statistics.median(values) for name, values in samples.items()}


def generic_solve_ivp(loop: ClosedLoop) -> tuple[np.ndarray, np.ndarray, int]:
    """solve_ivp segment by segment over the NumPy closed-loop right-hand side."""
    o = loop.scenario.simulation
    grid = output_grid(o.t_final, o.output_dt)
    y, ts, ys, nfev = loop.initial_state(), [], [], 0
    for seg in loop.segments():
        inner = grid[(grid > seg.start) & (grid < seg.end)]
        sol = si.solve_ivp(
            lambda t, y, seg=seg: loop.rhs(t, y, seg),
            (seg.start, seg.end),
            y,
            rtol=o.rtol,
            atol=o.atol,
            t_eval=np.concatenate([[seg.start], inner, [seg.end]]),
        )
        y, nfev = sol.y[:, -1], nfev + sol.nfev
        ts.append(sol.t)
        ys.append(sol.y[0])
    return np.concatenate(ts), np.concatenate(ys), nfev


def max_diff(t, y, tight) -> float:
    """Max |y - y_tight| on the output grid (breakpoint duplicates removed)."""
    _, first = np.unique(t, return_index=True)
    _, first_tight = np.unique(tight.t, return_index=True)
    return float(np.max(np.abs(y[first] - tight["y"][first_tight])))


def rhs_cost_ns(sc) -> float:
    """Nanoseconds per compiled closed-loop right-hand side, in the driver's timing loop."""
    return rhs_nanoseconds(sc, count=1_000_000, repeat=5)


def scenario_row(name: str, repeat: int) -> dict:
    """Time every path on one scenario and measure its accuracy."""
    sc = mtnftc.load_scenario(name)
    loop = ClosedLoop(sc)
    loaded = load_compiled(sc)
    tab, step = resolve_method(sc)
    packed = pack(sc, tab, step, loaded.model, loop.segments())
    row = {"name": name, "t_final": sc.simulation.t_final, "n": sc.n, "p": sc.p, "s": sc.s}
    paths = {
        "kernel_s": (lambda: run_packed(packed, tab, loaded.address), 10),
        "simulate_s": (lambda: mtnftc.simulate(sc, engine="compiled"), 5),
        "reference_s": (lambda: mtnftc.simulate(sc, engine="reference"), 1),
        "generic_s": (lambda: generic_solve_ivp(loop), 1),
    }
    if name == "paper-example-1":
        paths["hand_s"] = (lambda: handwritten_ex1._run(sc.simulation.t_final), 1)
    row.update(in_rounds(paths, 3 * repeat))
    row.setdefault("hand_s", float("nan"))
    com = mtnftc.simulate(sc, engine="compiled")
    ref = mtnftc.simulate(sc, engine="reference")
    gt, gy, _ = generic_solve_ivp(loop)
    tight = mtnftc.simulate(sc, engine="reference", **TIGHT)
    row["err_compiled"] = max_diff(com.t, com["y"], tight)
    row["err_reference"] = max_diff(ref.t, ref["y"], tight)
    row["err_generic"] = max_diff(gt, gy, tight)
    row.update(steps=com.n_steps, rejected=com.n_rejected, rhs=com.n_rhs, ref_rhs=ref.n_rhs)
    row["rhs_ns"] = rhs_cost_ns(sc)
    return row


COLD = textwrap.dedent(
    """
    import sys, time
    t = time.perf_counter()
    import mtnftc
    sc = mtnftc.load_scenario(sys.argv[1])
    r = mtnftc.simulate(sc, engine="compiled")
    b = mtnftc.simulate_many(sc, {"controller.mu[0]": [sc.controller.mu[0]] * 2})
    print(time.perf_counter() - t, r.status, b["status"][0])
    """
)


def cold_starts(names: list[str]) -> dict:
    """New process, driver compiled, structure never seen: wall seconds to a finished run."""
    out = {}
    driver = cache_dir() / "driver"
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            cache = Path(tmp) / f"cache-{len(out)}"
            cache.mkdir(mode=0o700)
            shutil.copytree(driver, cache / "driver")
            env = {**os.environ, "MTNFTC_CACHE_DIR": str(cache)}
            start = time.perf_counter()
            text = subprocess.run([sys.executable, "-c", COLD, name], env=env, check=True,
                                  capture_output=True, text=True).stdout  # fmt: skip
            label = name if name in SCENARIOS else "a new 4-state file"
            out[label] = (time.perf_counter() - start, float(text.split()[0]))
    return out


def driver_compile_seconds() -> float:
    """A fresh installation: the driver's own compilation, in a new process."""
    code = "import mtnftc.simulation.engines._kernels as k, time; "
    code += "t = time.perf_counter(); k.driver(); "
    code += "print(time.perf_counter() - t)"
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "MTNFTC_CACHE_DIR": cache}
        text = subprocess.run([sys.executable, "-c", code], env=env, check=True,
                              capture_output=True, text=True).stdout  # fmt: skip
    return float(text.split()[-1])


def indirect_call() -> dict:
    """ns per model call: through its address (chosen), first-class function, inlined."""
    import numba

    sc = mtnftc.load_scenario("paper-example-1")
    loaded = load_compiled(sc)
    drv = _kernels.driver().module
    source = _kernels.model_source(loaded.model).replace(_kernels._MODEL_FOOT, "")
    namespace: dict = {}
    exec(compile(source, "<bench-model>", "exec"), namespace)  # our own generated text
    cf = numba.cfunc(namespace["SIGNATURE"], error_model="numpy")(namespace["model"])
    plain = numba.njit(inline="always", error_model="numpy")(namespace["model"])
    sg = (0.0, float(loaded.model.offsets[0]), 1.0, 1.0, 0.0, 1.0, 0.0)

    call_model, pointer, offset = drv.call_model, drv.data_pointer, int(sg[1])

    def timing_loop(call):
        """A compiled loop of model calls made by ``call(model, t, x, p, out)``."""

        @numba.njit
        def loop(count, x, p, out, model):
            acc = 0.0
            xp, pp, op = pointer(x), pointer(p), pointer(out)
            for k in range(count):
                x[0] = 0.01 + 1e-9 * k
                call(model, 1e-6 * k, xp, pp, op)
                acc += out[0] + out[4]
            return acc

        return loop

    by_address = timing_loop(
        numba.njit(lambda model, t, x, p, out: call_model(model, t, x, p, 0, offset, 6, out))
    )
    first_class = timing_loop(
        numba.njit(lambda model, t, x, p, out: model(t, x, p, 0, offset, 6, out))
    )
    inlined = timing_loop(
        numba.njit(lambda model, t, x, p, out: plain(t, x, p, 0, offset, 6, out))
    )

    x, p, out = np.array([0.01, 0.1, 0.1]), loaded.model.constants.copy(), np.zeros(10)
    result = {}
    for label, call in (
        ("address (chosen)", lambda c: by_address(c, x, p, out, loaded.address)),
        ("first-class function", lambda c: first_class(c, x, p, out, cf)),
        ("inlined njit", lambda c: inlined(c, x, p, out, 0)),
    ):
        start = time.perf_counter()
        call(10)
        compile_s = time.perf_counter() - start
        seconds, _ = timed(lambda call=call: call(1_000_000), 5)
        result[label] = (seconds * 1e3, compile_s)
    return result


def batch_rate(count: int) -> dict:
    """simulate_many over random variants of Example 1 on 2 threads."""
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
    mtnftc.simulate_many(base, {k: v[:2] for k, v in params.items()}, threads=2)
    seconds, batch = timed(lambda: mtnftc.simulate_many(base, params, threads=2), 1)
    statuses = {s: int(np.sum(batch["status"] == s)) for s in set(batch["status"])}
    return {"count": count, "seconds": seconds, "rate": count / seconds, "statuses": statuses,
            "steps": float(np.mean(batch["n_steps"]))}  # fmt: skip


def machine() -> str:
    """Return a one-line description of the machine and the versions."""
    import numba
    import scipy

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return (
        f"{cpu}, nproc = {os.cpu_count()}, load average {load:.2f} at the start; Python "
        f"{platform.python_version()}, NumPy {np.__version__}, SciPy {scipy.__version__}, "
        f"numba {numba.__version__}; mtnftc {mtnftc.__version__}"
    )


def report(rows, cold, driver_s, calls, batch, header) -> str:
    """Return the Markdown report."""
    ms = lambda s: f"{s * 1e3:.2f} ms"  # noqa: E731
    lines = [
        "# Benchmark results",
        "",
        "Output of `python benchmarks/run.py` (latest run).",
        "",
        f"Machine: {header}.",
        "",
        "### Warm single runs (RK45, rtol 1e-6, atol 1e-9)",
        "",
        "| scenario | n,p,s | horizon | driver call | simulate() | reference | generic "
        "solve_ivp | hand-written solve_ivp | hand / simulate() | hand / driver | generic / "
        "simulate() |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        hand = r["hand_s"]
        ratio = lambda a, b: f"**{a / b:.0f}x**" if np.isfinite(a) else "-"  # noqa: E731
        lines.append(
            f"| {r['name']} | {r['n']},{r['p']},{r['s']} | {r['t_final']:g} s "
            f"| {ms(r['kernel_s'])} | {ms(r['simulate_s'])} | {r['reference_s']:.2f} s "
            f"| {r['generic_s']:.2f} s | {hand:.3f} s | {ratio(hand, r['simulate_s'])} "
            f"| {ratio(hand, r['kernel_s'])} | {ratio(r['generic_s'], r['simulate_s'])} |"
        )
    lines += [
        "",
        "### Accuracy (max |y - y_tight| against rtol 1e-10), evaluations, the floor",
        "",
        "| scenario | compiled | reference | generic | steps (rejected) | evaluations compiled /"
        " reference | ns per RHS (compiled, in a loop) | floor = evaluations x RHS | driver "
        "call / floor |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        floor = r["rhs"] * r["rhs_ns"] * 1e-9
        lines.append(
            f"| {r['name']} | {r['err_compiled']:.2e} | {r['err_reference']:.2e} "
            f"| {r['err_generic']:.2e} | {r['steps']} ({r['rejected']}) | {r['rhs']} / "
            f"{r['ref_rhs']} | {r['rhs_ns']:.0f} | {ms(floor)} | {r['kernel_s'] / floor:.2f} |"
        )
    lines += ["", "### Cold start (new process; driver compiled, structure never seen)", ""]
    lines += ["| structure | wall, process start to finished run and batch | in-process |"]
    lines += ["|---|---|---|"]
    for name, (wall, inside) in cold.items():
        lines.append(f"| {name} | {wall:.2f} s | {inside:.2f} s |")
    lines += [
        "",
        f"The driver's own compilation (once per installation, new process): {driver_s:.1f} s.",
        "",
        "### The indirect call (generated model of Example 1, plant and y_d, 10^6 calls)",
        "",
        "| route | ns per call | first-call compile |",
        "|---|---|---|",
    ]
    for label, (ns, compile_s) in calls.items():
        lines.append(f"| {label} | {ns:.1f} | {compile_s:.2f} s |")
    lines += [
        "",
        f"### Batch: {batch['count']} random variants of paper-example-1, 2 threads",
        "",
        f"- {batch['seconds']:.2f} s = **{batch['rate']:.0f} variants/s** (mean "
        f"{batch['steps']:.0f} steps each); statuses {batch['statuses']}",
        "",
    ]
    return "\n".join(lines)


def main() -> int:
    """Run the benchmarks and write the report."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).with_name("RESULTS.md"))
    parser.add_argument("--quick", action="store_true", help="fewer repeats (a smoke test)")
    args = parser.parse_args()
    repeat = 1 if args.quick else 3
    header = machine()
    _kernels.driver()
    rows = [scenario_row(name, repeat) for name in SCENARIOS]
    with tempfile.NamedTemporaryFile("w", suffix=".toml", delete=False) as fh:
        fh.write(NEW_4STATE)
    cold = cold_starts([*SCENARIOS, fh.name])
    os.unlink(fh.name)
    driver_s = float("nan") if args.quick else driver_compile_seconds()
    calls = indirect_call()
    batch = batch_rate(200 if args.quick else 1000)
    text = report(rows, cold, driver_s, calls, batch, header)
    # Other scripts' sections (benchmarks/sweep_scaling.py's "## Sweeps") are kept.
    old = args.out.read_text(encoding="utf-8") if args.out.exists() else ""
    if "\n## " in old:
        text += "\n" + old[old.index("\n## ") + 1 :]
    args.out.write_text(text.rstrip("\n") + "\n", encoding="utf-8")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
