"""The driver's machine code for the generic CPU: built once, with the wheel, loaded anywhere.

numba compiles for the CPU it runs on and keys its cache by that CPU's name and
features, so a cache built on one machine is rebuilt on the next, and a wheel could
not carry one. The driver is therefore always compiled for the architecture's
baseline (numba's ``generic`` CPU: x86-64 with SSE2 only), in a process of its own
(``python -m mtnftc.simulation.engines._build FOLDER``, started with
``NUMBA_CPU_NAME=generic``),
and loaded by any process through :func:`portable_cache`'s class, whose index key names that
baseline instead of the loading machine's CPU. The same machine code then runs on
every x86-64 machine: the wheel ships it (``_prebuilt/``, built by ``setup.py``), a
fresh cache is seeded from it, and no machine compiles the driver after installing.

Only the driver is portable. A model (a few lines per scenario structure, compiled in
about a second) stays numba's ordinary, host-CPU cache entry.
"""

from __future__ import annotations

import functools
import os
import shutil
import subprocess
import sys
from importlib import resources
from pathlib import Path

__all__ = [
    "PORTABLE_CPU",
    "compile_in_subprocess",
    "is_portable_process",
    "portable_cache",
    "prebuilt_folder",
    "seed_from",
]

PORTABLE_CPU = "generic"


def is_portable_process() -> bool:
    """Return whether this process's numba compiles for the generic CPU."""
    from numba.core import config

    return config.CPU_NAME == PORTABLE_CPU and not config.CPU_FEATURES


def _magic(codegen) -> tuple:
    """Return the codegen description of the portable build on this architecture and OS."""
    return (codegen._llvm_module.triple, PORTABLE_CPU, "")


@functools.cache
def portable_cache() -> type:
    """Return the class ``PortableCache`` (numba is imported only when the driver loads).

    ``PortableCache`` is numba's ``FunctionCache`` whose index key names the generic
    CPU instead of this machine's, and which stores only code compiled for it.
    """
    from numba.core.caching import CompileResultCacheImpl, FunctionCache, InTreeCacheLocator

    class _InTree(CompileResultCacheImpl):
        # The entry's own __pycache__, never NUMBA_CACHE_DIR or a user-wide folder:
        # the digests of mtnftc's cache cover exactly those files.
        _locator_classes = (InTreeCacheLocator,)

    class PortableCache(FunctionCache):
        """numba's function cache keyed by the generic CPU, saved only when compiled for it."""

        _impl_class = _InTree

        def _index_key(self, sig, codegen):
            sig, _host, hashes = super()._index_key(sig, codegen)
            return sig, _magic(codegen), hashes

        def _save_overload(self, sig, data):
            # Code compiled here for this machine's CPU (the fallback when no portable
            # build could be made) is used, never stored under the portable key.
            if data.codegen.magic_tuple() == _magic(data.codegen):
                super()._save_overload(sig, data)

    return PortableCache


def prebuilt_folder() -> Path | None:
    """Return the folder of the driver built with the installed package, if it has one."""
    try:
        folder = Path(str(resources.files("mtnftc.simulation.engines").joinpath("_prebuilt")))
    except (ModuleNotFoundError, TypeError):
        return None
    return folder if folder.is_dir() else None


def seed_from(source: Path, folder: Path, name: str) -> bool:
    """Copy the driver entry ``name`` from ``source`` into the cache ``folder``.

    Copies only an entry whose numba files all match the digests it was built with
    (``<name>.sha256``): a damaged or partial build is never installed. The caller
    holds the entry's lock. Returns whether the entry was copied.
    """
    from mtnftc.simulation.engines._cache import _manifest_ok, _purge_numba, _recorded

    if not ((source / f"{name}.py").is_file() and _manifest_ok(source, name)):
        return False
    (folder / "__pycache__").mkdir(mode=0o700, parents=True, exist_ok=True)
    _purge_numba(folder, name)
    for f in _recorded(source, name):  # numba's files only (an installer adds a .pyc)
        shutil.copyfile(source / "__pycache__" / f, folder / "__pycache__" / f)
    shutil.copyfile(source / f"{name}.py", folder / f"{name}.py")
    # The digests last: an interrupted copy leaves an entry that does not verify.
    shutil.copyfile(source / f"{name}.sha256", folder / f"{name}.sha256")
    return True


def _clear(folder: Path, keep: str | None = None) -> None:
    """Remove every driver entry from ``folder`` but ``keep``."""
    for f in [*folder.glob("mtnftc_driver_*"), *folder.glob("__pycache__/mtnftc_driver_*")]:
        if keep is None or not f.name.startswith(f"{keep}."):
            f.unlink(missing_ok=True)


def compile_in_subprocess(root: Path) -> tuple[bool, str]:
    """Compile the portable driver into the cache folder ``root`` in a new process.

    Returns whether it succeeded and the process's last line of error output.
    """
    env = dict(os.environ, MTNFTC_CACHE_DIR=str(root), NUMBA_CPU_NAME=PORTABLE_CPU)
    env["NUMBA_CPU_FEATURES"] = ""
    src = str(Path(__file__).resolve().parents[2])  # this mtnftc, wherever it is imported from
    env["PYTHONPATH"] = os.pathsep.join(p for p in (src, env.get("PYTHONPATH")) if p)
    cmd = [sys.executable, "-m", "mtnftc.simulation.engines._build", str(root)]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    lines = (done.stderr or done.stdout or "").strip().splitlines()
    return done.returncode == 0, (lines[-1] if lines else f"exit code {done.returncode}")
