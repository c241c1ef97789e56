"""The first runs after installing: no compiler (issue 18, part 1).

Builds the wheel (or takes one), installs it into a new virtual environment (reusing
this interpreter's site-packages for the dependencies), and times, as whole processes,
each on an empty ``MTNFTC_CACHE_DIR``:

* the first ``mtnftc run paper-example-1 --figures none``;
* the first ``mtnftc reproduce`` (figures included);
* a new structure (an expression no cache holds) on a cache that has the driver;
* a fresh ``dask worker`` process with an empty cache: a one-chunk sweep on it, then the
  same sweep again on the now warm worker (the difference is what the cold worker adds
  to its first chunk).

Usage::

    python benchmarks/first_run.py [--wheel dist/mtnftc-...whl] [--rounds 3]

Prints a Markdown table of medians (min-max) over the rounds; the machine's load at the
start is printed too, since the figures are wall times.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SWEEP = """scenario = "paper-example-1"
chunk = 8
set = ["simulation.t_final=5.0"]

[[axis]]
path = "actuators.faults[0].w"
range = {{start = 0.3, stop = 0.9, num = {num}}}
"""


def _wheel(args, work: Path) -> Path:
    if args.wheel:
        return Path(args.wheel).resolve()
    dist = work / "dist"
    subprocess.run(
        [sys.executable, "-m", "build", "--wheel", "--no-isolation", "--outdir", dist, ROOT],
        check=True,
        capture_output=True,
    )
    return next(dist.glob("mtnftc-*.whl"))


def _venv(wheel: Path, work: Path) -> Path:
    venv = work / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", venv], check=True)
    pip = [venv / "bin" / "python", "-m", "pip", "install", "--quiet", "--no-deps"]
    subprocess.run([*pip, "--force-reinstall", wheel], check=True)
    return venv


CPU: dict[str, list[float]] = {}


def _timed(cmd: list, env: dict, cwd: Path, name: str | None = None) -> float:
    """Return the wall time of ``cmd``; record its CPU time (user + system) under ``name``."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    done = subprocess.run(
        [str(c) for c in cmd], env=env, cwd=cwd, capture_output=True, text=True, check=False
    )
    seconds = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if name is not None:
        cpu = after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime
        CPU.setdefault(name, []).append(cpu)
    if done.returncode not in (0, 1):  # 1: a claim failed, still a finished run
        raise RuntimeError(f"{cmd}: exit {done.returncode}\n{done.stderr[-2000:]}")
    return seconds


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _dask(venv: Path, env: dict, work: Path) -> tuple[float, float]:
    """Return the cold and the warm one-chunk sweep on one new worker."""
    py = venv / "bin" / "python"
    port = _port()
    address = f"tcp://127.0.0.1:{port}"
    worker_env = {**env, "MTNFTC_CACHE_DIR": str(work / "worker-cache")}
    procs = [
        subprocess.Popen(
            [
                py,
                "-m",
                "distributed.cli.dask_scheduler",
                "--host",
                "127.0.0.1",
                "--port",
                str(port),
                "--no-dashboard",
            ],
            env=env,
            cwd=work,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
    ]
    try:
        time.sleep(2.0)
        procs.append(
            subprocess.Popen(
                [
                    py,
                    "-m",
                    "distributed.cli.dask_worker",
                    address,
                    "--nworkers",
                    "1",
                    "--nthreads",
                    "2",
                    "--no-dashboard",
                ],
                env=worker_env,
                cwd=work,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        )
        time.sleep(3.0)  # the worker registers (its imports are not part of a chunk)
        spec = work / "sweep.toml"
        spec.write_text(SWEEP.format(num=8))
        exe = venv / "bin" / "mtnftc"
        client_env = {**env, "MTNFTC_CACHE_DIR": str(work / "client-cache")}
        cold = _timed(
            [exe, "sweep", spec, "--out", work / "s1", "--scheduler", address], client_env, work
        )
        warm = _timed(
            [exe, "sweep", spec, "--out", work / "s2", "--scheduler", address], client_env, work
        )
        return cold, warm
    finally:
        for p in reversed(procs):
            p.terminate()
            p.wait(timeout=30)


RUN = "first `mtnftc run paper-example-1 --figures none`"
SHAPE = "then a new structure (an expression no cache holds)"
REPRODUCE = "first `mtnftc reproduce` (figures included)"
NEW_SHAPE = "plant.modes[0].l[0]=0.1*x1*sin(x1)*cos(x1)+{k}*x1**3"


def main() -> None:
    """Run the rounds and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--wheel", help="a built wheel (default: build one)")
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    print(f"load average at the start: {os.getloadavg()[0]:.2f}, nproc {os.cpu_count()}")
    rows: dict[str, list[float]] = {}
    with tempfile.TemporaryDirectory(prefix="mtnftc-first-") as tmp:
        work = Path(tmp)
        wheel = _wheel(args, work)
        venv = _venv(wheel, work)
        exe = venv / "bin" / "mtnftc"
        base = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
        for r in range(args.rounds):
            out = work / f"out-{r}"
            shape = ["--set", NEW_SHAPE.format(k=0.01 * (r + 1))]
            runs = [  # (what, command, cache folder): each cache starts empty
                (RUN, ["run", "paper-example-1", "--figures", "none", "--out", out / "a"], "a"),
                (SHAPE, ["run", "paper-example-1", *shape, "--figures", "none", "--out",
                         out / "b"], "a"),
                (REPRODUCE, ["reproduce", "--out", out / "rep"], "rep"),
            ]  # fmt: skip
            for what, cmd, cache in runs:
                env = {**base, "MTNFTC_CACHE_DIR": str(work / f"cache-{cache}-{r}")}
                rows.setdefault(what, []).append(_timed([exe, *cmd], env, work, what))
            shutil.rmtree(work / "worker-cache", ignore_errors=True)
            cold, warm = _dask(venv, base, work)
            for name in ("s1", "s2"):
                shutil.rmtree(work / name, ignore_errors=True)
            rows.setdefault("one-chunk sweep on a new `dask worker`, empty cache", []).append(cold)
            rows.setdefault("the same sweep on that worker, warm", []).append(warm)
            rows.setdefault("what the cold worker adds", []).append(cold - warm)
    print(
        f"\n{args.rounds} rounds: median (min-max), wall seconds and the command's CPU seconds\n"
    )
    print("| what | wall | CPU (user + system) |\n|---|---|---|")
    for name, values in rows.items():
        cpu = CPU.get(name)
        cell = f"{statistics.median(cpu):.2f} s" if cpu else "-"
        print(
            f"| {name} | {statistics.median(values):.2f} s ({min(values):.2f}-{max(values):.2f}) "
            f"| {cell} |"
        )


if __name__ == "__main__":
    main()
