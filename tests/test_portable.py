"""The driver's portable machine code: built once for the generic CPU, loaded anywhere.

The package carries the driver compiled for numba's ``generic`` CPU (``setup.py``,
``mtnftc.simulation.engines._portable``); a fresh cache is seeded from it, so no process compiles
the driver after installing. These tests check the parts one by one: the cache class's
key (a process with another CPU configuration loads what a generic build stored), the
seeding (only an entry that verifies), and a new process on an empty cache folder.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from mtnftc.simulation.engines import _kernels, _portable
from mtnftc.simulation.engines._cache import _manifest_ok, _verify, _write_manifest

# A module of one jitted function, compiled with the portable cache in the process that
# runs it: with NUMBA_CPU_NAME=generic it stores its code, in any other it loads it.
TINY = textwrap.dedent(
    """
    import json, math, sys
    import numba
    from mtnftc.simulation.engines._portable import is_portable_process, portable_cache

    def curve(x):
        return math.exp(-1.7 * x) * math.cos(2.3 * x) + 0.4 * x * x

    jitted = numba.njit(curve)
    jitted._cache = portable_cache()(curve)
    value = jitted(0.37)
    print(json.dumps({"portable": is_portable_process(), "value": value.hex(),
                      "hits": sum(jitted.stats.cache_hits.values()),
                      "misses": sum(jitted.stats.cache_misses.values())}))
    """
)


def _python(script: Path, *, generic: bool) -> dict:
    env = dict(os.environ)
    for key in ("NUMBA_CPU_NAME", "NUMBA_CPU_FEATURES"):
        env.pop(key, None)
    if generic:
        env.update(NUMBA_CPU_NAME="generic", NUMBA_CPU_FEATURES="")
    proc = subprocess.run(
        [sys.executable, str(script)], env=env, capture_output=True, text=True, timeout=300,
        check=True,
    )  # fmt: skip
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_a_generic_build_is_loaded_by_a_host_process(tmp_path):
    script = tmp_path / "tiny.py"
    script.write_text(TINY)
    cache = tmp_path / "__pycache__"
    host = _python(script, generic=False)
    assert not host["portable"] and host["misses"] == 1
    assert not list(cache.glob("*.nbi"))  # compiled for this CPU: used, never stored
    built = _python(script, generic=True)
    assert built["portable"] and built["misses"] == 1
    assert list(cache.glob("tiny.curve-*.nbi"))  # the generic build is stored
    loaded = _python(script, generic=False)
    assert loaded["hits"] == 1 and loaded["misses"] == 0  # and found by the host process
    assert loaded["value"] == built["value"]


def _prebuilt() -> Path:
    """The installed package's driver entry of this source, or skip (a developer's tree)."""
    folder, name = _portable.prebuilt_folder(), _kernels._driver_name()
    if folder is not None and (folder / f"{name}.py").is_file():
        return folder
    if os.environ.get("CI"):
        pytest.fail(f"the package has no built driver {name} (the install must build it)")
    pytest.skip("the installed package's driver was built from other kernel sources")


def test_seeding_copies_a_verified_entry_only(tmp_path):
    name = _kernels._driver_name()
    source = tmp_path / "installed"
    shutil.copytree(_prebuilt(), source)
    # an installer byte-compiles the module beside numba's files: not part of the entry
    (source / "__pycache__" / f"{name}.cpython-311.pyc").write_bytes(b"\x00" * 16)
    good = tmp_path / "good"
    assert _portable.seed_from(source, good, name)
    assert _verify(good, name)
    assert not list((good / "__pycache__").glob("*.pyc"))  # numba's files, nothing else
    damaged = tmp_path / "damaged"
    shutil.copytree(good, damaged)
    nbc = sorted((damaged / "__pycache__").glob(f"{name}.*.nbc"))[3]
    nbc.write_bytes(nbc.read_bytes()[:-7] + b"garbage")
    target = tmp_path / "target"
    target.mkdir()
    assert not _portable.seed_from(damaged, target, name)
    assert not list(target.rglob("*"))  # nothing half-written
    _write_manifest(damaged, name)  # digests made to match: the copy then verifies
    assert _manifest_ok(damaged, name)


RUN = textwrap.dedent(
    """
    import json, logging, sys
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(message)s")
    import mtnftc
    from mtnftc.simulation.engines import _kernels
    sc = mtnftc.load_scenario("paper-example-2")
    res = mtnftc.simulate(sc, t_final=3.0)
    d = _kernels.driver()
    print(json.dumps({"engine": res.engine, "status": res.status, "from_cache": d.from_cache,
                      "misses": sum(d.module.run_one.stats.cache_misses.values())}))
    """
)


def test_a_new_process_on_an_empty_cache_compiles_no_driver(tmp_path):
    _prebuilt()
    cache = tmp_path / "cache"
    env = {**os.environ, "MTNFTC_CACHE_DIR": str(cache)}
    proc = subprocess.run(
        [sys.executable, "-c", RUN], env=env, capture_output=True, text=True, timeout=300,
        check=True,
    )  # fmt: skip
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out == {"engine": "compiled (RK45)", "status": "completed", "from_cache": True,
                   "misses": 0}  # fmt: skip
    assert "driver copied from the installed package" in proc.stderr
    assert "driver loaded" in proc.stderr and "driver compiled" not in proc.stderr
    assert _verify(cache / "driver", _kernels._driver_name())


def test_without_a_built_driver_it_is_built_in_a_process_of_its_own(tmp_path, monkeypatch):
    # The order of _ensure_portable: the cache, then the package, then a generic build in
    # a new process (never compiled in this one while that can succeed).
    calls = []
    monkeypatch.setenv("MTNFTC_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(_portable, "prebuilt_folder", lambda: None)
    monkeypatch.setattr(_portable, "is_portable_process", lambda: False)
    monkeypatch.setattr(
        _portable, "compile_in_subprocess", lambda root: calls.append(root) or (True, "")
    )
    _kernels._ensure_portable()
    assert calls == [tmp_path / "cache"]


def _overloads(folder: Path, name: str, function: str) -> list[tuple]:
    """Return the argument types of every overload numba stored for ``function``."""
    import pickle

    (index,) = (folder / "__pycache__").glob(f"{name}.{function}-*.nbi")
    with index.open("rb") as fh:
        pickle.load(fh)  # numba's version
        _stamp, overloads = pickle.loads(fh.read())
    return [tuple(key[0]) for key in overloads]


def test_the_build_compiled_the_shared_callees_once_for_their_types():
    # The build's second process compiles the segment loop, the first capture and the
    # metrics ahead of run_one, each for callee_signatures()' types: had run_one's tree
    # asked for other types, the driver would hold a second overload of it.
    folder, name = _prebuilt(), _kernels._driver_name()
    for function, signature in _kernels.callee_signatures().items():
        assert _overloads(folder, name, function) == [signature], function


def _side_build(tmp_path: Path, code: int) -> _portable.SegmentBuild:
    folder = tmp_path / ".segment-x"
    (folder / "driver" / "__pycache__").mkdir(parents=True)
    cmd = [sys.executable, "-c", f"import sys; sys.exit({code})"]
    return _portable.SegmentBuild(subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True), folder)


def test_a_failed_segment_build_is_said_and_leaves_nothing(tmp_path, caplog):
    build = _side_build(tmp_path, 3)
    entry = tmp_path / "driver" / "mtnftc_driver_x.py"
    assert not _portable.take_segment(build, entry)
    assert "segment loop's build failed (exit code 3)" in caplog.text
    assert not build.folder.exists() and not (tmp_path / "driver").exists()


def test_the_segment_build_adds_only_the_functions_not_held(tmp_path):
    name = "mtnftc_driver_x"
    build = _side_build(tmp_path, 0)
    side = build.folder / "driver" / "__pycache__"
    for f in ("run_segment-9.py311.nbi", "run_segment-9.py311.1.nbc", "bare-4.py311.nbi",
              "bare-4.py311.1.nbc", "bare-4.py311.2.nbc"):  # fmt: skip
        (side / f"{name}.{f}").write_text(f"side {f}")
    _write_manifest(build.folder / "driver", name)
    cache = tmp_path / "driver" / "__pycache__"
    cache.mkdir(parents=True)
    for f in ("bare-4.py311.nbi", "bare-4.py311.1.nbc"):  # this process's own
        (cache / f"{name}.{f}").write_text(f"own {f}")
    assert _portable.take_segment(build, cache.parent / f"{name}.py")
    files = {f.name[len(name) + 1 :]: f.read_text() for f in cache.iterdir()}
    assert files == {
        "run_segment-9.py311.nbi": "side run_segment-9.py311.nbi",
        "run_segment-9.py311.1.nbc": "side run_segment-9.py311.1.nbc",
        "bare-4.py311.nbi": "own bare-4.py311.nbi",  # an index and its data stay together
        "bare-4.py311.1.nbc": "own bare-4.py311.1.nbc",
    }
    assert not build.folder.exists()


BUILD_IMPORTS = textwrap.dedent(
    """
    import sys

    class Absent:  # the build environment has no SymPy (pyproject.toml's build-system)
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] == "sympy":
                raise ImportError(f"{name} is not in the build environment")

    sys.meta_path.insert(0, Absent())
    from mtnftc.simulation.engines import _build, _kernels

    source = _kernels.driver_source()
    _kernels._signatures(), _kernels.callee_signatures(), _kernels._driver_name()
    # the driver module's own imports, as the build executes it (its functions not jitted)
    exec(compile(source, "<driver>", "exec"), {"__name__": "mtnftc_driver_check"})
    print("ok")
    """
)


def test_the_build_needs_no_sympy():
    # pyproject.toml's build-system requires numba, NumPy and SciPy, not SymPy: the
    # driver's build (its module and source, the entry points' types, the driver
    # module's own imports) must not import it.
    proc = subprocess.run(
        [sys.executable, "-c", BUILD_IMPORTS], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr


def test_an_interrupted_wait_ends_the_segment_build(tmp_path, monkeypatch):
    folder = tmp_path / ".segment-x"
    folder.mkdir()
    proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    build = _portable.SegmentBuild(proc, folder)

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(proc, "communicate", interrupted)
    with pytest.raises(KeyboardInterrupt):
        _portable.take_segment(build, tmp_path / "driver" / "x.py")
    assert proc.poll() is not None and not folder.exists()


def test_one_core_starts_no_second_process(tmp_path, monkeypatch):
    monkeypatch.setattr(_portable, "_cores", lambda: 1)
    assert _portable.start_segment_build(tmp_path / "driver" / "mtnftc_driver_x.py") is None
    assert not list(tmp_path.iterdir())


def test_clearing_the_driver_removes_a_killed_builds_folder(tmp_path, monkeypatch):
    import mtnftc

    monkeypatch.setenv("MTNFTC_CACHE_DIR", str(tmp_path))
    left = tmp_path / ".segment-abc" / "driver" / "__pycache__"
    left.mkdir(parents=True)
    (left / "x.nbc").write_bytes(b"\x00" * 100)
    assert mtnftc.cache_clear() == 0 and left.exists()  # the models only
    assert mtnftc.cache_clear(driver=True) == 100 and not (tmp_path / ".segment-abc").exists()
