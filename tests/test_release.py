"""The release: a wheel and an sdist built from the tree install in a fresh virtual environment.

The wheel is installed with pip into a new ``venv`` (reusing this interpreter's
site-packages for the dependencies, so that nothing large is downloaded; the build runs
in this environment, whose test extras hold its requirements), then a first run on an
empty cache loads the driver the wheel carries (no compiler), and its ``mtnftc`` command
runs ``list``, ``validate``, ``reproduce`` and ``report`` from outside the source tree.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import tarfile
import zipfile
from pathlib import Path

import pytest

import mtnftc
from mtnftc.simulation.engines import _kernels
from mtnftc.simulation.engines._cache import cache_dir

ROOT = Path(__file__).resolve().parents[1]
IGNORE = shutil.ignore_patterns(
    ".git", "build", "dist", "*.egg-info", "__pycache__", ".pytest_cache", ".hypothesis",
    ".ruff_cache", "mtnftc-output",
)  # fmt: skip

pytestmark = pytest.mark.slow

FIRST_RUN = """
import logging, sys
logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(message)s")
import mtnftc
from mtnftc.simulation.engines import _kernels
res = mtnftc.simulate(mtnftc.load_scenario("paper-example-1"), t_final=2.0)
d = _kernels.driver()
print(res.status, d.from_cache, sum(d.module.run_one.stats.cache_misses.values()))
"""


def _run(*command: str | Path, cwd: Path, env: dict | None = None) -> str:
    res = subprocess.run(
        [str(c) for c in command], cwd=cwd, env=env, capture_output=True, text=True,
        timeout=600, check=False,
    )  # fmt: skip
    assert res.returncode == 0, (
        f"{command}: {res.returncode}\n{res.stdout[-3000:]}\n{res.stderr[-3000:]}"
    )
    return res.stdout


def test_wheel_and_sdist_install_and_reproduce(tmp_path):
    pytest.importorskip("build")
    version = mtnftc.__version__
    src = tmp_path / "src-tree"  # a copy: the build writes build/ and *.egg-info beside it
    shutil.copytree(ROOT, src, ignore=IGNORE)
    dist = tmp_path / "dist"
    # The build compiles the driver for the generic CPU (setup.py), or reuses the entry of
    # the same driver text that the suite's cache holds (a build of the same numba).
    _kernels.driver()
    build_env = {**os.environ, "MTNFTC_DRIVER_FROM": str(cache_dir() / "driver")}
    # Without isolation (this environment has the build's requirements: the test extras):
    # the isolated build, which installs them first, is what `pip install` runs in CI.
    build = (sys.executable, "-m", "build", "--no-isolation", "--outdir", dist, src)
    _run(*build, cwd=tmp_path, env=build_env)
    # a platform wheel: it carries machine code for this Python and architecture
    tag = f"cp{sys.version_info.major}{sys.version_info.minor}"
    wheel = dist / f"mtnftc-{version}-{tag}-{tag}-{sysconfig.get_platform().replace('-', '_')}.whl"
    sdist = dist / f"mtnftc-{version}.tar.gz"
    assert sorted(p.name for p in dist.iterdir()) == sorted([sdist.name, wheel.name])
    with zipfile.ZipFile(wheel) as zf:
        names = zf.namelist()
        meta = zf.read(f"mtnftc-{version}.dist-info/METADATA").decode()
    assert "mtnftc/scenarios/paper-example-1.toml" in names and "mtnftc/py.typed" in names
    driver = _kernels._driver_name()
    assert f"mtnftc/simulation/engines/_prebuilt/{driver}.py" in names
    assert f"mtnftc/simulation/engines/_prebuilt/{driver}.sha256" in names
    assert any(
        n.startswith(f"mtnftc/simulation/engines/_prebuilt/__pycache__/{driver}.") for n in names
    )
    assert f"mtnftc-{version}.dist-info/licenses/LICENSE" in names
    assert "License-Expression: BSD-3-Clause" in meta and f"Version: {version}" in meta
    with tarfile.open(sdist) as tf:
        members = {Path(m).relative_to(f"mtnftc-{version}").as_posix() for m in tf.getnames()[1:]}
    assert {"LICENSE", "CHANGELOG.md", "README.md", "src/mtnftc/_version.py"} <= members

    venv = tmp_path / "venv"
    _run(sys.executable, "-m", "venv", "--system-site-packages", venv, cwd=tmp_path)
    py, exe = venv / "bin" / "python", venv / "bin" / "mtnftc"
    pip = (py, "-m", "pip", "install", "--quiet", "--disable-pip-version-check")
    _run(*pip, wheel, cwd=tmp_path)  # the dependencies, from the system site or the index
    # and the wheel itself, even where an mtnftc (this tree, editable) is in the system site
    _run(*pip, "--force-reinstall", "--no-deps", wheel, cwd=tmp_path)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    where = _run(
        py,
        "-c",
        "import mtnftc; print(mtnftc.__file__, mtnftc.__version__)",
        cwd=tmp_path,
        env=env,
    )
    assert where.startswith(str(venv)) and where.split()[1] == version  # the wheel, not the tree
    # A new environment and an empty cache: the driver comes from the wheel, not a compiler.
    fresh = {**env, "MTNFTC_CACHE_DIR": str(tmp_path / "empty-cache")}
    first = subprocess.run(
        [str(py), "-c", FIRST_RUN], cwd=tmp_path, env=fresh, capture_output=True, text=True,
        timeout=300, check=True,
    )  # fmt: skip
    assert first.stdout.split() == ["completed", "True", "0"], first.stderr
    assert "driver copied from the installed package" in first.stderr
    assert "driver compiled" not in first.stderr
    assert "paper-example-1" in _run(exe, "list", cwd=tmp_path, env=env)
    _run(exe, "validate", "paper-example-1", cwd=tmp_path, env=env)
    out = _run(exe, "reproduce", "--out", tmp_path / "out", cwd=tmp_path, env=env)
    assert out.count("claims held") == 2
    _run(exe, "report", tmp_path / "out", cwd=tmp_path, env=env)
    assert (tmp_path / "out" / "report.html").stat().st_size > 100_000
