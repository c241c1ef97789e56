"""Time the command line's start-up: wall time of fresh processes, median of N runs each.

Each command runs in a new ``python`` process (``subprocess.run``, output discarded),
all commands interleaved round by round so that a busy moment of the machine spreads
over all of them. ``show`` and ``validate`` are timed twice: as they run again on an
input already checked (its record in the cache folder, :mod:`mtnftc.cli._checked`), and
as they run the first time (``cold``: a new, empty ``MTNFTC_CACHE_DIR`` every run).
The table gives the median and the minimum of this tree (``src/`` beside this
folder) and, with ``--baseline SRC``, the median of another tree (say
``/work/main/src``) and the ratio of the two, timed in the same rounds.

Usage::

    python benchmarks/startup.py [--runs N] [--file SCENARIO.toml] [--baseline SRC]

``--file`` defaults to a copy of ``paper-example-2`` written to a temporary folder
(a user's file, not a built-in name).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"


def commands(user_file: str) -> dict[str, list[str]]:
    """Return the label -> argv of every command timed (``cold`` rows: a new cache)."""
    cli = [sys.executable, "-m", "mtnftc"]
    return {
        "python -c pass": [sys.executable, "-c", "pass"],
        "python -c 'import mtnftc'": [sys.executable, "-c", "import mtnftc"],
        "mtnftc --help": [*cli, "--help"],
        "mtnftc list": [*cli, "list"],
        "mtnftc show paper-example-1": [*cli, "show", "paper-example-1"],
        "mtnftc validate paper-example-1": [*cli, "validate", "paper-example-1"],
        "mtnftc validate paper-example-1 --set": [
            *cli,
            "validate",
            "paper-example-1",
            "--set",
            "controller.q_m=0.7",
            "--set",
            "simulation.t_final=20",
        ],
        "mtnftc show FILE": [*cli, "show", user_file],
        "mtnftc validate FILE": [*cli, "validate", user_file],
        "mtnftc validate FILE --set": [*cli, "validate", user_file, "--set", "funnel.a=1.5"],
        "cold: mtnftc show paper-example-1": [*cli, "show", "paper-example-1"],
        "cold: mtnftc validate paper-example-1": [*cli, "validate", "paper-example-1"],
        "cold: mtnftc validate FILE --set": [
            *cli,
            "validate",
            user_file,
            "--set",
            "funnel.a=1.5",
        ],
    }


def wall(argv: list[str], env: dict[str, str]) -> float:
    """Return the wall time of one run of ``argv``; fail loudly if it fails."""
    start = time.perf_counter()
    done = subprocess.run(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    elapsed = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} failed: {done.stderr.decode().strip()}")
    return elapsed


def environment(src: str, cache: str) -> dict[str, str]:
    """Return the environment that runs the tree ``src`` with the cache folder ``cache``."""
    path = os.pathsep.join(p for p in (src, os.environ.get("PYTHONPATH")) if p)
    return {**os.environ, "PYTHONPATH": path, "MTNFTC_CACHE_DIR": cache}


def run_rounds(table: dict, trees: dict[str, str], runs: int, tmp: str) -> dict:
    """Return ``{(tree, label): [seconds, ...]}``, every command of every tree per round."""
    warm = {tree: str(Path(tmp) / f"cache-{tree}") for tree in trees}
    times: dict = {(tree, label): [] for tree in trees for label in table}
    for round_ in range(runs + 1):  # round 0: warm-up (file system caches, records)
        for (tree, label), values in times.items():
            cache = warm[tree]
            if label.startswith("cold"):
                cache = tempfile.mkdtemp(dir=tmp, prefix="cold-")
            seconds = wall(table[label], environment(trees[tree], cache))
            if round_:
                values.append(seconds)
    return times


def user_file(tmp: str) -> str:
    """Write paper-example-2, as ``show`` prints it, to a file of ``tmp``; return its path."""
    path = Path(tmp) / "my-system.toml"
    argv = [sys.executable, "-m", "mtnftc", "show", "paper-example-2"]
    env = environment(str(SRC), str(Path(tmp) / "cache-file"))
    path.write_bytes(subprocess.run(argv, env=env, check=True, capture_output=True).stdout)
    return str(path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=7, help="runs per command (default 7)")
    parser.add_argument("--file", help="a scenario file for the FILE rows")
    parser.add_argument("--baseline", help="another tree's src folder, timed beside this one")
    args = parser.parse_args()
    trees = {"this": str(SRC)}
    if args.baseline:
        trees["baseline"] = str(Path(args.baseline).resolve())
    with tempfile.TemporaryDirectory() as tmp:
        table = commands(args.file or user_file(tmp))
        times = run_rounds(table, trees, args.runs, tmp)
    width = max(map(len, table))
    head = f"{'command':<{width}}  median [s]  min [s]"
    print(head + ("  baseline [s]  this / baseline" if args.baseline else ""))
    for label in table:
        median = statistics.median(times["this", label])
        line = f"{label:<{width}}  {median:10.3f}  {min(times['this', label]):7.3f}"
        if args.baseline:
            base = statistics.median(times["baseline", label])
            line += f"  {base:12.3f}  {median / base:15.2f}"
        print(line)
    print(f"({args.runs} runs each, {os.cpu_count()} cores, Python {sys.version.split()[0]})")


if __name__ == "__main__":
    main()
