"""Build the portable driver: ``python -m mtnftc.simulation.engines._build CACHE [--out DIR]``.

Run with ``NUMBA_CPU_NAME=generic`` (:mod:`._portable`), by the package's build
(``setup.py``) and by :func:`._portable.compile_in_subprocess`.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from mtnftc.simulation.engines._portable import _clear, is_portable_process, seed_from


def _main(argv: list[str]) -> int:
    """Build the portable driver (``python -m mtnftc.simulation.engines._build --help``)."""
    import argparse

    parser = argparse.ArgumentParser(
        prog="python -m mtnftc.simulation.engines._build",
        description="Build the compiled driver for the generic CPU (NUMBA_CPU_NAME=generic).",
    )
    parser.add_argument("cache", type=Path, help="the private cache folder to build in")
    parser.add_argument("--out", type=Path, help="also copy the built entry to this folder")
    parser.add_argument(
        "--reuse", type=Path, help="copy a verified entry of this driver from here instead"
    )
    parser.add_argument(
        "--segment",
        action="store_true",
        help="build only the segment loop (the build's second process)",
    )
    args = parser.parse_args(argv)
    os.environ["MTNFTC_CACHE_DIR"] = str(args.cache)
    from mtnftc.simulation.engines._cache import _manifest_ok, cache_dir, load_module
    from mtnftc.simulation.engines._kernels import (
        _driver_name,
        build_segment,
        driver,
        driver_source,
    )

    name = _driver_name()
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        reuse = args.reuse
        if reuse is not None and (reuse / f"{name}.py").is_file() and _manifest_ok(reuse, name):
            if reuse.resolve() != args.out.resolve():
                _clear(args.out)
                seed_from(reuse, args.out, name)
            _clear(args.out, keep=name)
            print(f"mtnftc: driver {name} reused from {reuse}", file=sys.stderr)
            return 0
        _clear(args.out)
    if not is_portable_process():
        print("mtnftc: the portable driver is built with NUMBA_CPU_NAME=generic", file=sys.stderr)
        return 2
    if cache_dir() != args.cache:
        print(f"mtnftc: cannot build in {args.cache} (not a private folder)", file=sys.stderr)
        return 2
    if args.segment:
        load_module("driver", name, driver_source(), build_segment)
        return 0
    driver()
    if args.out is not None:
        if not seed_from(args.cache / "driver", args.out, name):
            print("mtnftc: the built driver does not verify", file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
