"""Generated, disk-cached numba kernels: one per scenario *structure*.

The structure of a scenario is what changes the code: the plant's expressions
(``h_{i,k}``, ``l_{i,k}`` per mode), the external fault ``E(x)`` and the reference
``y_d(t)`` with its first n derivatives. They are printed to plain Python with
``math.`` calls (SymPy's :class:`~sympy.printing.pycode.PythonCodePrinter`, after
common-subexpression elimination) from the already validated SymPy objects; no
user text is evaluated. The printed functions replace the stub block of
:mod:`mtnftc.engines._kernel`, and the result is written to
``<cache dir>/mtnftc_kernel_<hash>.py``, where ``<hash>`` is the SHA-256 of that
text (so it covers the template, the expressions, n, s and the numba version).
numba's own ``cache=True`` keeps the machine code next to it, so a new process pays
only the loading, and a new set of numbers (gains, funnel, MTN basis, inputs,
faults, switching, tolerances) never recompiles: all of those are run-time arrays.

The cache directory is ``$MTNFTC_CACHE_DIR`` if set, else
``$XDG_CACHE_HOME/mtnftc`` or ``~/.cache/mtnftc``.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import sys
import threading
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from types import ModuleType

import sympy as sp
from sympy.printing.pycode import PythonCodePrinter

from ..scenario import Scenario

__all__ = ["Kernel", "cache_dir", "kernel_for", "kernel_source", "structure"]

_BEGIN = "# --- generated: begin"
_END = "# --- generated: end ---"
_LOCK = threading.Lock()
_LOADED: dict[str, Kernel] = {}
_KEYS: dict[tuple, str] = {}  # structure -> hash: printing the source costs milliseconds


class _MathPrinter(PythonCodePrinter):
    """``math.`` calls, and floats printed so that they read back bit for bit."""

    def __init__(self):
        super().__init__({"fully_qualified_modules": True})

    def _print_Float(self, expr) -> str:
        return repr(float(expr))

    def _print_Pow(self, expr, rational=False) -> str:
        # Small integer powers as products: a call to pow costs ten multiplications.
        base, exp = expr.as_base_exp()
        if exp.is_Integer and 2 <= abs(int(exp)) <= 4:
            factor = self._print(base) if base.is_Symbol else f"({self._print(base)})"
            product = "*".join([factor] * abs(int(exp)))
            return f"({product})" if exp > 0 else f"(1.0/({product}))"
        return super()._print_Pow(expr, rational=rational)


def cache_dir() -> Path:
    """Return the directory that holds the generated kernels."""
    env = os.environ.get("MTNFTC_CACHE_DIR")
    if env:
        return Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "mtnftc"


def _assignments(exprs, targets, indent: str) -> list[str]:
    """``target = expr`` lines with the common subexpressions hoisted."""
    printer = _MathPrinter()
    subs, reduced = sp.cse(list(exprs), symbols=sp.numbered_symbols("_c"))
    lines = [f"{indent}{sym} = {printer.doprint(val)}" for sym, val in subs]
    lines += [
        f"{indent}{tgt} = float({printer.doprint(e)})"
        for tgt, e in zip(targets, reduced, strict=True)
    ]
    return lines


def _plant_source(sc: Scenario) -> list[str]:
    n = sc.n
    lines = ["def plant_rhs(mode, x, inp, out, row):", '    """Generated."""']
    lines += [f"    x{i + 1} = x[{i}]" for i in range(n)]
    for k, mode in enumerate(sc.plant.modes, start=1):
        lines.append(f"    {'if' if k == 1 else 'elif'} mode == {k}:")
        targets = [f"_h{i}" for i in range(n - 1)] + [f"_l{i}" for i in range(n)]
        lines += _assignments([*mode.h, *mode.l], targets, " " * 8)
        # The order of operations of ClosedLoop.rhs: h * x + l, (input + l) + E.
        lines += [f"        out[row, {i}] = _h{i} * x{i + 2} + _l{i}" for i in range(n - 1)]
        lines.append(f"        out[row, {n - 1}] = inp + _l{n - 1}")
    lines += ["", "", "def external_term(x):", '    """Generated."""']
    lines += [f"    x{i + 1} = x[{i}]" for i in range(n)]
    ext = sc.plant.external_fault
    lines += _assignments([ext.E if ext is not None else sp.Integer(0)], ["value"], "    ")
    lines.append("    return value")
    return lines


def _reference_source(sc: Scenario) -> list[str]:
    ref = sc.reference
    lines = ["def reference_value(t):", '    """Generated."""']
    lines += _assignments([ref.expression(0)], ["value"], "    ")
    lines += ["    return value", "", "", "def reference_terms(t, out):", '    """Generated."""']
    orders = [ref.expression(k) for k in range(sc.n + 1)]
    lines += _assignments(orders, [f"out[{k}]" for k in range(sc.n + 1)], "    ")
    return lines


def kernel_source(sc: Scenario) -> str:
    """Return the full source of the compiled closed loop of ``sc``'s structure."""
    template = resources.files("mtnftc.engines").joinpath("_kernel.py").read_text("utf-8")
    head, rest = template.split(_BEGIN, 1)
    tail = rest.split(_END, 1)[1]
    import numba

    generated = [
        f"# Generated by mtnftc for n = {sc.n}, s = {sc.s}; numba {numba.__version__}.",
        *_plant_source(sc),
        "",
        "",
        *_reference_source(sc),
    ]
    footer = "\n\nimport numba as _numba  # noqa: E402\n\njit_all(globals(), _numba.njit)\n"
    return head + "\n".join(generated) + "\n\n" + tail + footer


@dataclass
class Kernel:
    """A loaded compiled closed loop.

    Attributes
    ----------
    key
        The structure hash.
    path
        The generated module file.
    module
        The imported module; ``module.run_one`` and ``module.run_many`` are the entry points.
    """

    key: str
    path: Path
    module: ModuleType

    def compilations(self) -> int:
        """Return how many signatures the entry points hold (compiled or loaded from disk)."""
        return sum(len(getattr(self.module, f).signatures) for f in ("run_one", "run_many"))

    def cache_misses(self) -> int:
        """Return how many times numba had to compile rather than load from its disk cache."""
        return sum(
            sum(getattr(self.module, f).stats.cache_misses.values())
            for f in ("run_one", "run_many")
        )


def _write_once(path: Path, text: str) -> None:
    # Never rewrite an existing file: numba's disk cache is keyed on its mtime.
    if path.exists() and path.read_text("utf-8") == text:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".tmp{os.getpid()}")
    tmp.write_text(text, "utf-8")
    os.replace(tmp, path)


def structure(sc: Scenario) -> tuple:
    """Return what the generated code depends on: n and the expressions."""
    ext = sc.plant.external_fault
    modes = tuple((m.h, m.l) for m in sc.plant.modes)
    return (sc.n, modes, None if ext is None else ext.E, sc.reference.y_d)


def is_compiled(sc: Scenario) -> bool:
    """Return whether ``sc``'s structure is loaded or in numba's disk cache (no compile due)."""
    with _LOCK:
        if structure(sc) in _KEYS:
            return True
    key = hashlib.sha256(kernel_source(sc).encode("utf-8")).hexdigest()[:24]
    return any((cache_dir() / "__pycache__").glob(f"mtnftc_kernel_{key}.run_one-*.nbi"))


def kernel_for(sc: Scenario) -> Kernel:
    """Return the compiled kernel of ``sc``'s structure (generated and loaded once).

    Raises
    ------
    ImportError
        If numba is not installed.
    OSError
        If the cache directory cannot be written.
    """
    shape = structure(sc)
    with _LOCK:
        if shape in _KEYS:
            return _LOADED[_KEYS[shape]]
    source = kernel_source(sc)
    key = hashlib.sha256(source.encode("utf-8")).hexdigest()[:24]
    with _LOCK:
        if key in _LOADED:
            _KEYS[shape] = key
            return _LOADED[key]
        name = f"mtnftc_kernel_{key}"
        path = cache_dir() / f"{name}.py"
        _write_once(path, source)
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
        kernel = Kernel(key, path, module)
        _LOADED[key], _KEYS[shape] = kernel, key
        return kernel
