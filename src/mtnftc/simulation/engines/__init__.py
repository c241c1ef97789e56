"""Integration engines.

Each turns a :class:`~mtnftc.simulation.engines.closed_loop.ClosedLoop` into a
:class:`~mtnftc.simulation.engines._trajectory.Trajectory`: ``compiled`` (numba, the
driver and a model per structure) and ``reference`` (SciPy). May import
:mod:`mtnftc.scenario` and below.

:func:`precompile`, :func:`is_compiled` and :func:`driver_is_compiled` are imported on
first use (PEP 562): the cache functions, and :mod:`mtnftc.cli._checked`'s use of the
cache folder, need none of SciPy, SymPy and numba.
"""

from mtnftc.simulation.engines._cache import cache_clear, cache_info, cache_subfolder

__all__ = [
    "cache_clear",
    "cache_info",
    "cache_subfolder",
    "driver_is_compiled",
    "is_compiled",
    "precompile",
]

_LAZY = {
    "precompile": "mtnftc.simulation.engines.compiled",
    "is_compiled": "mtnftc.simulation.engines._kernels",
    "driver_is_compiled": "mtnftc.simulation.engines._kernels",
}


def __getattr__(name: str):
    """Import :func:`precompile`, :func:`is_compiled` and :func:`driver_is_compiled` on use."""
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'mtnftc.simulation.engines' has no attribute {name!r}")
    import importlib

    return getattr(importlib.import_module(module), name)
