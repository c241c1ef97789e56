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
import logging
import os
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

__all__ = [
    "PORTABLE_CPU",
    "compile_in_subprocess",
    "is_portable_process",
    "portable_cache",
    "prebuilt_folder",
    "seed_from",
    "start_segment_build",
    "take_segment",
]

PORTABLE_CPU = "generic"
log = logging.getLogger("mtnftc")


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


def _build_command(root: Path, *extra: str) -> tuple[list[str], dict]:
    """Return the command and environment of a portable build into the cache ``root``."""
    env = dict(os.environ, MTNFTC_CACHE_DIR=str(root), NUMBA_CPU_NAME=PORTABLE_CPU)
    env["NUMBA_CPU_FEATURES"] = ""
    src = str(Path(__file__).resolve().parents[3])  # this mtnftc, wherever it is imported from
    env["PYTHONPATH"] = os.pathsep.join(p for p in (src, env.get("PYTHONPATH")) if p)
    return [sys.executable, "-m", "mtnftc.simulation.engines._build", str(root), *extra], env


def _last_line(text: str | None, code: int) -> str:
    lines = (text or "").strip().splitlines()
    return lines[-1] if lines else f"exit code {code}"


def compile_in_subprocess(root: Path) -> tuple[bool, str]:
    """Compile the portable driver into the cache folder ``root`` in a new process.

    Returns whether it succeeded and the process's last line of error output.
    """
    cmd, env = _build_command(root)
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    return done.returncode == 0, _last_line(done.stderr or done.stdout, done.returncode)


@dataclass
class SegmentBuild:
    """The second process of a driver build, compiling the segment loop into ``folder``."""

    process: subprocess.Popen
    folder: Path


def _function_of(file: Path, name: str) -> str:
    """Return the function part (``run_segment-1650``) of a numba file of entry ``name``."""
    return file.name[len(name) + 1 :].split(".")[0]


def _cores() -> int:
    """Return the number of cores this process may run on (all of them where not known)."""
    affinity = getattr(os, "sched_getaffinity", None)  # Linux; not macOS
    return len(affinity(0)) if affinity is not None else os.cpu_count() or 1


def start_segment_build(entry: Path) -> SegmentBuild | None:
    """Start compiling the segment loop of the driver module file ``entry`` in a new process.

    The process builds into a new folder beside ``entry``'s (``python -m
    mtnftc.simulation.engines._build FOLDER --segment``); :func:`take_segment` waits
    for it. None (nothing started) on a single core, or where the loop is cached.
    """
    name, cache = entry.stem, entry.parent / "__pycache__"
    if _cores() < 2 or any(cache.glob(f"{name}.run_segment-*.nbi")):
        return None
    folder = Path(tempfile.mkdtemp(prefix=".segment-", dir=entry.parent.parent))
    cmd, env = _build_command(folder, "--segment")
    try:
        process = subprocess.Popen(
            cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
        )
    except OSError:
        shutil.rmtree(folder, ignore_errors=True)
        return None
    return SegmentBuild(process, folder)


def take_segment(build: SegmentBuild, entry: str | Path, cancel: bool = False) -> bool:
    """Wait for ``build``, copy its numba files into ``entry``'s cache, remove its folder.

    Only the files of functions the entry does not hold yet are copied (the loop and
    what only it calls); those of the others stay as this process compiled them. Each
    function's index and data files go together, so that no index names another
    process's data. Returns whether the loop was taken (False: the build failed, was
    cancelled with ``cancel``, or does not verify; the caller then compiles it).
    """
    from mtnftc.simulation.engines._cache import _manifest_ok

    name = Path(entry).stem
    try:
        if cancel:
            build.process.kill()
        try:
            _, err = build.process.communicate()
        except BaseException:  # a Ctrl-C while waiting: the second process goes too
            build.process.kill()
            build.process.wait()
            raise
        side = build.folder / "driver"
        if cancel or build.process.returncode != 0 or not _manifest_ok(side, name):
            if not cancel:
                why = _last_line(err, build.process.returncode)
                log.warning("mtnftc: the segment loop's build failed (%s); compiling it here", why)
            return False
        cache = Path(entry).parent / "__pycache__"
        cache.mkdir(mode=0o700, exist_ok=True)
        held = {_function_of(f, name) for f in cache.glob(f"{name}.*.nbi")}
        for f in sorted((side / "__pycache__").glob(f"{name}.*")):
            if _function_of(f, name) not in held:
                shutil.copyfile(f, cache / f.name)
        return True
    finally:
        shutil.rmtree(build.folder, ignore_errors=True)
