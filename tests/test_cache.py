"""The kernel cache: what it may execute, damaged entries, untrusted folders, concurrency.

Each run is a new process on a cache folder of its own, with the driver copied in from
the suite's cache (its source is the same, so its digests hold): a new model compiles
in about a second.
"""

from __future__ import annotations

import json
import os
import pickle
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from mtnftc.simulation.engines import _kernels
from mtnftc.simulation.engines._cache import cache_dir

RUN = textwrap.dedent(
    """
    import json, logging, sys, warnings
    logging.basicConfig(level=logging.INFO, stream=sys.stderr)
    import mtnftc
    sc = mtnftc.load_scenario("paper-example-1", sys.argv[1:])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = mtnftc.simulate(sc, t_final=2.0)
    print(json.dumps({"engine": res.engine, "status": res.status,
                      "margin": res.metrics["min_funnel_margin"],
                      "warnings": [str(w.message) for w in caught]}))
    """
)
# Only the model (its compile takes a second; the driver's, minutes, without a cache).
MODEL = textwrap.dedent(
    """
    import json, sys, warnings
    import mtnftc
    from mtnftc.simulation.engines import _kernels
    sc = mtnftc.load_scenario("paper-example-1", sys.argv[1:])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        loaded = _kernels.load_model(sc)
    print(json.dumps({"address": loaded.address != 0,
                      "warnings": [str(w.message) for w in caught]}))
    """
)
# A plant form no other test uses: a model of its own.
SHAPE = "plant.modes[0].l[0]=0.1*x1*sin(x1)*cos(x1)"


@pytest.fixture(scope="module")
def warm_driver() -> Path:
    _kernels.driver()  # compiled (or loaded) in the suite's cache
    return cache_dir() / "driver"


@pytest.fixture
def cache(tmp_path, warm_driver) -> Path:
    root = tmp_path / "cache"
    root.mkdir(mode=0o700)
    shutil.copytree(warm_driver, root / "driver")
    return root


@pytest.fixture(scope="module")
def shape_cache(tmp_path_factory, warm_driver) -> tuple[Path, dict]:
    """A cache folder holding SHAPE's model, and the run that compiled it (made once)."""
    root = tmp_path_factory.mktemp("shape") / "cache"
    root.mkdir(mode=0o700)
    shutil.copytree(warm_driver, root / "driver")
    return root, _run(root, SHAPE)


@pytest.fixture
def compiled(tmp_path, shape_cache) -> tuple[Path, dict]:
    """A copy of :func:`shape_cache` of its own, to damage, and the run that compiled it."""
    source, first = shape_cache
    root = tmp_path / "cache"
    shutil.copytree(source, root)  # the files' times too: the index's stamps hold
    return root, first


def _run(cache: Path, *overrides: str, extra_env: dict | None = None, script: str = RUN) -> dict:
    env = {**os.environ, "MTNFTC_CACHE_DIR": str(cache), **(extra_env or {})}
    proc = subprocess.run(
        [sys.executable, "-c", script, *overrides],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    out["log"] = proc.stderr
    return out


def _numba_files(cache: Path) -> list[Path]:
    return sorted((cache / "models" / "__pycache__").glob("mtnftc_model_*"))


def test_a_new_structure_compiles_then_loads(cache):
    first = _run(cache, SHAPE)
    assert first["engine"] == "compiled (RK45)"
    assert "compiled in" in first["log"] and "driver loaded" in first["log"]
    second = _run(cache, SHAPE)
    assert "loaded in" in second["log"] and "model" in second["log"]
    assert "compiled in" not in second["log"]
    assert second["margin"] == first["margin"]
    assert (cache / "models").stat().st_mode & 0o777 == 0o700


@pytest.mark.parametrize("damage", ["truncate", "garble", "delete-index"])
def test_a_damaged_entry_is_rebuilt_once(compiled, damage):
    cache, first = compiled
    files = _numba_files(cache)
    assert files
    for f in files:
        if damage == "truncate" and f.suffix == ".nbc":
            f.write_bytes(f.read_bytes()[:40])
        elif damage == "garble" and f.suffix == ".nbi":
            f.write_bytes(b"\x80\x04not a pickle at all")
        elif damage == "delete-index" and f.suffix == ".nbi":
            f.unlink()
    again = _run(cache, SHAPE)
    assert again["engine"] == "compiled (RK45)"  # no fallback to the reference engine
    assert again["margin"] == first["margin"]
    assert "compiled in" in again["log"]
    third = _run(cache, SHAPE)
    assert "compiled in" not in third["log"]  # rebuilt once, valid since


class _Payload:
    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def test_a_crafted_pickle_is_never_loaded(compiled, tmp_path):
    cache = compiled[0]
    marker = tmp_path / "pwned"
    for f in _numba_files(cache):
        f.write_bytes(pickle.dumps(_Payload(marker)))
    # and a crafted bytecode file beside the generated module
    source = next((cache / "models").glob("mtnftc_model_*.py"))
    pyc = cache / "models" / "__pycache__" / f"{source.stem}.cpython-311.pyc"
    pyc.write_bytes(b"\x00" * 16 + b"garbage")
    res = _run(cache, SHAPE)
    assert not marker.exists()
    assert res["engine"] == "compiled (RK45)"
    assert not list((cache / "models" / "__pycache__").glob("*.pyc")) or pyc.exists()


def test_an_untrusted_folder_is_refused(cache):
    # The compiled code is built in memory instead (the model here: the driver's is the
    # same path, and minutes long without a cache).
    cache.chmod(0o777)
    try:
        res = _run(cache, SHAPE, script=MODEL)
    finally:
        cache.chmod(0o700)
    assert res["address"]
    assert any("not using the cache folder" in w for w in res["warnings"])
    assert "other users can write to it" in " ".join(res["warnings"])
    assert not (cache / "models").exists()  # nothing compiled into it


def test_two_processes_compiling_one_new_structure(cache):
    env = {**os.environ, "MTNFTC_CACHE_DIR": str(cache)}
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", RUN, SHAPE],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for _ in range(2)
    ]
    outs = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0]
    results = [json.loads(out.strip().splitlines()[-1]) for out, _ in outs]
    assert {r["engine"] for r in results} == {"compiled (RK45)"}
    assert results[0]["margin"] == results[1]["margin"]
    assert len(list((cache / "models").glob("mtnftc_model_*.py"))) == 1
    third = _run(cache, SHAPE)
    assert "compiled in" not in third["log"]  # one valid entry


def test_least_recently_used_models_are_pruned(cache):
    _run(cache, SHAPE)
    _run(cache, "plant.modes[0].l[0]=0.1*x1*cos(x1)*cos(x1)", extra_env={"MTNFTC_CACHE_MB": "0"})
    sources = list((cache / "models").glob("mtnftc_model_*.py"))
    assert len(sources) == 1  # only the newest entry is kept under a zero limit
