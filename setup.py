"""Build hook: the package carries the compiled driver, built for the generic CPU.

``build_py`` (run by ``pip install``, ``python -m build`` and editable installs)
compiles mtnftc's structure-independent driver once, for numba's ``generic`` CPU, in
a process of its own (``python -m mtnftc.simulation.engines._build``), and puts the entry in
``mtnftc/simulation/engines/_prebuilt/`` (of the wheel, or of the source tree for an editable
install), so that no machine compiles it after installing (docs/engines.md). An entry
already built for the same driver text is reused. ``MTNFTC_BUILD_DRIVER=0`` skips
the step: the driver is then compiled on first use, as for a numba other than the
build's. The wheel is tagged for one Python and platform, since the machine code is.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

from setuptools import Distribution, setup
from setuptools.command.build_py import build_py

HERE = Path(__file__).resolve().parent
SOURCE_PREBUILT = HERE / "src" / "mtnftc" / "simulation" / "engines" / "_prebuilt"


class BinaryDistribution(Distribution):
    """A distribution with platform-specific content (the driver's machine code)."""

    def has_ext_modules(self) -> bool:
        """Say so, for a wheel tagged with this Python and platform (unless not built)."""
        return os.environ.get("MTNFTC_BUILD_DRIVER", "1") != "0"


class BuildPyWithDriver(build_py):
    """``build_py``, then the portable driver into ``mtnftc/simulation/engines/_prebuilt``."""

    def run(self) -> None:
        """Copy the package as usual, then build (or reuse) the driver beside it."""
        super().run()
        if os.environ.get("MTNFTC_BUILD_DRIVER", "1") == "0":
            return
        if self.editable_mode:
            root, target = HERE / "src", SOURCE_PREBUILT
        else:
            root = Path(self.build_lib)
            target = root / "mtnftc" / "simulation" / "engines" / "_prebuilt"
        env = dict(os.environ, NUMBA_CPU_NAME="generic", NUMBA_CPU_FEATURES="")
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(root), env.get("PYTHONPATH")) if p)
        env.pop("MTNFTC_CACHE_DIR", None)
        with tempfile.TemporaryDirectory(prefix="mtnftc-build-") as tmp:
            cmd = [
                sys.executable,
                "-m",
                "mtnftc.simulation.engines._build",
                str(Path(tmp) / "cache"),
            ]
            cmd += ["--out", str(target)]
            reuse = os.environ.get("MTNFTC_DRIVER_FROM") or SOURCE_PREBUILT
            if Path(reuse).is_dir():
                cmd += ["--reuse", str(reuse)]
            print("mtnftc: building the compiled driver for the generic CPU", flush=True)
            subprocess.run(cmd, env=env, check=True)


setup(distclass=BinaryDistribution, cmdclass={"build_py": BuildPyWithDriver})
