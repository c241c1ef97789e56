"""Building and loading the compiled code: the driver once, a model per structure shape.

The driver is the four parts of :mod:`mtnftc.simulation.engines.kernel` joined into one generated
module (their imports of one another dropped) and jitted function by function; it
does not depend on any scenario, so it is compiled once, for the generic CPU, when the
package is built (:mod:`mtnftc.simulation.engines._portable`), and copied into the cache on first
use (else compiled then, in a process of its own). A model is the small ``cfunc`` of
:mod:`mtnftc.simulation.engines._model`. Both go through
:func:`mtnftc.simulation.engines._cache.load_module`.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import logging
import os
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING

import numpy as np

from mtnftc._version import __version__
from mtnftc.simulation.engines._cache import load_module

if TYPE_CHECKING:  # the driver's build imports neither (nor SymPy and SciPy with them)
    from mtnftc.scenario.core import Scenario
    from mtnftc.simulation.engines._model import Model

__all__ = ["Driver", "LoadedModel", "driver", "is_compiled", "load_model", "structure"]

log = logging.getLogger("mtnftc")
_LOCK = threading.RLock()
_DRIVER: Driver | None = None
_MODULES: dict[str, ModuleType] = {}
_MODELS: OrderedDict = OrderedDict()  # structure -> Model (printing costs milliseconds)
_MODELS_KEPT = 256

# Helpers inlined into their callers at numba's level: a call between jitted functions
# passes every array as seven values; the step, the right-hand side and the control law
# inlined let LLVM keep the stage loop in registers. Each inlined call site is typed and
# compiled again, so what only the baselines or the state-dependent switching run (the
# PPC and PID laws, the switching's event function) stays a call: the driver's compile
# time is part of the test suite's budget.
INLINE = (
    "py_max",
    "py_min",
    "spacing",
    "rms_norm",
    "sticky_max",
    "fold_margin",
    "fold_point",
    "mtn_add",
    "grid_add",
    "basis_add",
    "over",
    "xi_of",
    "margin_of",
    "event_margin",
    "model_offsets",
    "model_size",
    "model_at",
    "evaluate_model",
    "control_law",
    "closed_loop_rhs",
    "rk_step",
    "stage_input",
    "store_row",
    "error_norm",
    "dense_eval",
    "adaptive_step",
    "grid_time",
    "set_status",
    "first_bad",
    "segment_scalars",
    "law_of",
    "estimates_of",
    "emit_point",
    "record_step",
    "saturate",
    "slew",
    "sample_due",
    "next_stop",
    "effect",
    "delivered",
    "actuator_sum",
    "plant_terms",
    "controller_terms",
    "drive_scalars",
    "emit_grid",
    "limits",
    "rk45_stage_input",
    "rk45_solution",
    "rk45_dense",
    "rk45_dense_eval",
)
PARALLEL = ("run_many",)

_FOOTER = '''

def _jit_all(namespace, inline, parallel, cache_class):
    """Jit every function this module defines; inline and parallel ones as listed.

    Each function's numba cache is ``cache_class`` (the portable one, keyed by the
    generic CPU: :mod:`mtnftc.simulation.engines._portable`).
    """
    import types as _types

    import numba as _numba

    options = {"error_model": "numpy", "nogil": True}
    names = [
        k
        for k, f in namespace.items()
        if isinstance(f, _types.FunctionType) and f.__module__ == namespace["__name__"]
        and not k.startswith("_")
    ]
    missing = set(inline) - set(names)
    if missing:
        raise NameError(f"INLINE names functions the driver does not define: {sorted(missing)}")
    for name in names:
        extra = {"inline": "always"} if name in inline else {}
        if name in parallel:
            extra["parallel"] = True
        jitted = _numba.njit(**options, **extra)(namespace[name])
        jitted._cache = cache_class(jitted.py_func)
        namespace[name] = jitted
'''


def _version() -> str:
    # The package's own version (not its installed metadata): a build, before the
    # package is installed, generates the same driver text as the installed package.
    return __version__


def _without_part_imports(text: str) -> str:
    """Return ``text`` without its imports of the other driver parts (joined, they are local)."""
    drop: set[int] = set()
    for node in ast.parse(text).body:
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith(
            "mtnftc.simulation.engines.kernel"
        ):
            drop.update(range(node.lineno, node.end_lineno + 1))
    lines = text.splitlines()
    return "\n".join(ln for i, ln in enumerate(lines, start=1) if i not in drop)


def driver_source() -> str:
    """Return the text of the generated driver module."""
    import numba

    from mtnftc.simulation.engines.kernel import PARTS

    root = resources.files("mtnftc.simulation.engines.kernel")
    parts = [_without_part_imports(root.joinpath(f"{p}.py").read_text("utf-8")) for p in PARTS]
    layout = resources.files("mtnftc.simulation.engines").joinpath("_layout.py").read_text("utf-8")
    head = (
        f"# Generated by mtnftc {_version()} for numba {numba.__version__}: the compiled "
        "driver (mtnftc.simulation.engines.kernel).\n"
        f"# layout digest {hashlib.sha256(layout.encode()).hexdigest()[:16]}\n"
    )
    return head + "\n\n".join(parts) + _FOOTER


def _example(shape, dtype=float):
    return np.zeros(shape, dtype=dtype)


def _stacked(value) -> np.ndarray:
    """One variant's argument as the batch's: a leading variant axis (a scalar: 1-D)."""
    return np.expand_dims(value, 0) if isinstance(value, np.ndarray) else np.array([value])


def _signatures():
    """Return the argument types of the driver's entry points (contiguous arrays)."""
    import numba

    f1, f2, f3, i1 = _example(1), _example((1, 1)), _example((1, 1, 1)), _example(1, np.int64)
    # run_one: the variant's arrays (y0, fpar, gains, ipar, segs, nseg, act, mpar, opt,
    # windows), the method's tableau (A, B, C, E, E3, P) and the model's address, its
    # records (counters, info, metrics) and the first step-buffer size.
    variant = (f1, f1, f2, i1, f2, np.int64(1), f3, f1, f1, f1)
    shared = (f2, f1, f1, f1, f1, f2, np.int64(0))
    records = (i1, f1, f1)
    one = (*variant, *shared, *records, np.int64(1))
    # run_many: the same, one row per variant, without the buffer size.
    many = (*map(_stacked, variant), *shared, *map(_stacked, records))
    # fold_run: t, gamma, margin, u, v, y, step margins, inner ratios (points, steps),
    # the samples' fold, n, settle, windows, t_end, metrics.
    fold = (f1, f1, f1, f2, f2, f2, f1, f2, f2, f1, np.int64(1), 0.0, f1, 0.0, f1)
    rhs = (0.0, f1, f1, f2, i1, f2, f3, np.int64(0), f1, np.int64(0), f2)
    timing = (np.int64(1), *rhs)  # rhs_loop: a count, then rhs_at's arguments
    return {
        name: tuple(numba.typeof(a) for a in args)
        for name, args in (
            ("run_one", one),
            ("run_many", many),
            ("fold_run", fold),
            ("rhs_at", rhs),
            ("rhs_loop", timing),
        )
    }


@dataclass
class Driver:
    """The loaded driver module and whether it came from the cache."""

    module: ModuleType
    from_cache: bool
    seconds: float


def callee_signatures() -> dict[str, tuple]:
    """Return the argument types with which ``run_one``'s tree calls three functions.

    ``run_segment`` (from ``integrate``), ``capture`` (from ``integrate``) and
    ``run_metrics`` (from ``run_one``): the types of :func:`_signatures`' ``run_one``
    (contiguous arrays), ``y0.copy()``, the record of ``new_record`` and the work
    arrays of ``work_arrays``. The build compiles them for exactly these ahead of
    ``run_one`` (:func:`_build_driver`); a test checks that the driver holds one
    overload of each, so that none was compiled again for other types.
    """
    from numba import types

    f1, f2, f3 = types.float64[::1], types.float64[:, ::1], types.float64[:, :, ::1]
    i1, i8, f8 = types.int64[::1], types.int64, types.float64
    rec = types.Tuple((f2, i1, f2, i1, i1, f1, f1))  # new_record's
    work = types.Tuple((f1, f1, f2, f2, f2, f1, f1, f2, i1, f1, f1))  # work_arrays'
    tableau = (f2, f1, f1, f1, f1, f2)  # A, B, C, E, E3, P
    arrays = (f2, f3, f1, f2, i1, f1, f1)  # segs, act, fpar, gains, ipar, mpar, opt
    piece = (f1, i8, f8, f8, types.boolean, i8)  # y, row, start, end, check, grid index
    return {
        "run_segment": (*piece, *arrays, *tableau, i8, rec, work),
        "capture": (f8, f1, i8, i8, *arrays, i8, work),
        "run_metrics": (f1, f2, i1, f2, f3, f1, f1, f1, i8, rec, work, f1),
    }


# The entry points that do not call the segment loop, and two functions that run_one's
# tree calls beside it: the build compiles them while its second process compiles the
# loop (:func:`_build_driver`).
_BESIDE_SEGMENT = ("fold_run", "rhs_at", "rhs_loop")
_CALLEES_BESIDE = ("run_metrics", "capture")


def build_segment(module: ModuleType) -> None:
    """Compile only the segment loop of the driver ``module`` (the build's second process)."""
    from mtnftc.simulation.engines._portable import portable_cache

    module._jit_all(vars(module), INLINE, PARALLEL, portable_cache())
    module.run_segment.compile(callee_signatures()["run_segment"])


def _compile_entry(module: ModuleType, name: str, signature: tuple) -> None:
    start = time.perf_counter()
    getattr(module, name).compile(signature)
    log.debug("mtnftc: driver entry %s ready in %.1f s", name, time.perf_counter() - start)


def _build_driver(module: ModuleType) -> None:
    """Compile (or load from numba's cache) every entry point of the driver ``module``.

    The build of the portable driver uses two cores: the segment loop, ``run_segment``
    (everything the step inlines: about half of the compile), is compiled by a second
    process (:func:`_portable.start_segment_build`) while this one compiles the entry
    points that do not call it; its numba files are then taken into this entry
    (:func:`_portable.take_segment`), so that ``run_one`` loads the loop instead of
    compiling it. Should the second process fail, this one compiles the loop itself.
    """
    from mtnftc.simulation.engines import _portable

    module._jit_all(vars(module), INLINE, PARALLEL, _portable.portable_cache())
    signatures = _signatures()
    entry = Path(module.__file__)
    side = _portable.start_segment_build(entry) if _portable.is_portable_process() else None
    callees = callee_signatures()
    try:
        for name in _BESIDE_SEGMENT:
            _compile_entry(module, name, signatures[name])
        for name in _CALLEES_BESIDE if side is not None else ():
            _compile_entry(module, name, callees[name])
    except BaseException:
        if side is not None:
            _portable.take_segment(side, entry, cancel=True)
        raise
    if side is not None:
        start = time.perf_counter()
        if _portable.take_segment(side, entry):
            module.run_segment.compile(callees["run_segment"])  # from the files just taken
        log.debug("mtnftc: segment loop taken in %.1f s", time.perf_counter() - start)
    # Every entry point called from Python, compiled now: numba adds nothing to the
    # cache later, so the digests recorded after this stay valid.
    for name, signature in signatures.items():
        if name not in _BESIDE_SEGMENT:
            _compile_entry(module, name, signature)


def _ensure_portable() -> None:
    """Put the portable driver into the cache: from the installed package, else compiled.

    A process whose numba compiles for its own CPU never compiles the driver itself:
    it copies the entry the wheel was built with (:func:`_portable.prebuilt_folder`)
    or, without one (a source tree, another numba), builds it in a new process for
    the generic CPU (:func:`_portable.compile_in_subprocess`). Should that fail, the
    driver is compiled here for this CPU, used and not stored, with a warning.
    """
    from mtnftc.simulation.engines import _portable
    from mtnftc.simulation.engines._cache import _locked, _manifest_ok, cache_dir

    if _portable.is_portable_process():
        return  # this process builds it (load_module below)
    root = cache_dir()
    folder, name = root / "driver", _driver_name()
    folder.mkdir(mode=0o700, exist_ok=True)
    with _locked(folder, name):
        if _manifest_ok(folder, name):
            return
        prebuilt = _portable.prebuilt_folder()
        if prebuilt is not None and _portable.seed_from(prebuilt, folder, name):
            log.info("mtnftc: driver copied from the installed package")
            return
    ok, why = _portable.compile_in_subprocess(root)
    if not ok:
        log.warning(
            "mtnftc: could not build the portable driver (%s); compiling it for this "
            "machine in this process, not cached",
            why,
        )


def driver() -> Driver:
    """Return the compiled driver, compiling it on first use in this installation.

    Raises
    ------
    ImportError
        If numba is not installed.
    """
    global _DRIVER
    with _LOCK:
        if _DRIVER is None:
            # numba's OpenMP threads sleep, not spin, once a parallel call ends (unless the
            # user says otherwise): spinning, they held both cores of a two-core machine
            # after each batch call, and the Python around the calls (the next call's
            # variants, a search's optimiser) ran at a third of its speed. Read by the
            # OpenMP runtime when numba first loads it, at the first parallel call.
            os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
            import numba  # noqa: F401 - ImportError here means "no compiled engine"

            start = time.perf_counter()
            _ensure_portable()
            module, valid = load_module("driver", _driver_name(), driver_source(), _build_driver)
            misses = sum(module.run_one.stats.cache_misses.values())
            seconds = time.perf_counter() - start
            _DRIVER = Driver(module, valid and misses == 0, seconds)
            log.info(
                "mtnftc: driver %s in %.1f s",
                "loaded" if _DRIVER.from_cache else "compiled",
                seconds,
            )
        return _DRIVER


def structure(sc: Scenario) -> tuple:
    """Return what a scenario's model depends on: n and the expressions (switching's too)."""
    from mtnftc.simulation.engines._model import region_conditions

    ext = sc.plant.external_fault
    modes = tuple((m.h, m.l) for m in sc.plant.modes)
    conditions = region_conditions(sc)
    return (sc.n, modes, None if ext is None else ext.E, sc.reference.y_d, conditions)


def model_for(sc: Scenario) -> Model:
    """Return the model (shape source and constants) of ``sc``, memoised by expressions."""
    key = structure(sc)
    with _LOCK:
        if key in _MODELS:
            _MODELS.move_to_end(key)
            return _MODELS[key]
    from mtnftc.simulation.engines._model import model_of

    model = model_of(sc)
    with _LOCK:
        _MODELS[key] = model
        if len(_MODELS) > _MODELS_KEPT:
            _MODELS.popitem(last=False)
    return model


_MODEL_HEAD = """\
import math

from numba import cfunc, types

_F64P = types.CPointer(types.float64)
SIGNATURE = types.void(
    types.float64, _F64P, _F64P, types.int64, types.int64, types.int64, _F64P
)

"""
_MODEL_FOOT = """
model = cfunc(SIGNATURE, cache=True, error_model="numpy")(model)
"""


def model_source(model: Model) -> str:
    """Return the text of the generated module of a model's shape."""
    import numba

    head = f"# Generated by mtnftc {_version()} for numba {numba.__version__}: a model shape.\n"
    return head + _MODEL_HEAD + model.source + _MODEL_FOOT


@functools.lru_cache(maxsize=1024)
def _name_of(source: str) -> str:
    return f"mtnftc_model_{hashlib.sha256(source.encode()).hexdigest()[:24]}"


def _model_name(model: Model) -> str:
    return _name_of(model_source(model))


@dataclass
class LoadedModel:
    """A scenario's model: its constants and the compiled function's address."""

    model: Model
    address: int
    name: str


def load_model(sc: Scenario) -> LoadedModel:
    """Return the compiled model of ``sc``'s shape (compiled on first use, then cached)."""
    model = model_for(sc)
    name = _model_name(model)
    with _LOCK:
        module = _MODULES.get(name)
        if module is None:
            start = time.perf_counter()
            module, _ = load_module("models", name, model_source(model))
            _MODULES[name] = module
            state = "loaded" if module.model.cache_hits else "compiled"
            log.info("mtnftc: model %s %s in %.2f s", name, state, time.perf_counter() - start)
    return LoadedModel(model, int(module.model.address), name)


@functools.cache
def _driver_name() -> str:
    return f"mtnftc_driver_{hashlib.sha256(driver_source().encode()).hexdigest()[:24]}"


def driver_is_compiled() -> bool:
    """Return whether the driver is loaded, valid in the cache or shipped (no compile due)."""
    from mtnftc.simulation.engines._cache import _manifest_ok, cache_dir
    from mtnftc.simulation.engines._portable import prebuilt_folder

    with _LOCK:
        if _DRIVER is not None:
            return True
    name = _driver_name()
    if _manifest_ok(cache_dir() / "driver", name):
        return True
    prebuilt = prebuilt_folder()
    return prebuilt is not None and _manifest_ok(prebuilt, name)


def is_compiled(sc: Scenario) -> bool:
    """Return whether running ``sc`` needs no compilation (driver and model ready)."""
    from mtnftc.simulation.engines._cache import _manifest_ok, cache_dir

    with _LOCK:
        name = _model_name(model_for(sc))
        model_ready = name in _MODULES
        driver_ready = _DRIVER is not None
    root = cache_dir()
    if not model_ready:
        model_ready = _manifest_ok(root / "models", name)
    return model_ready and (driver_ready or driver_is_compiled())
