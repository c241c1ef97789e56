"""Integration engines.

Each turns a :class:`~mtnftc.simulation.closed_loop.ClosedLoop` into a
:class:`~mtnftc.simulation.engines._trajectory.Trajectory`.

:func:`precompile` is imported on first use (PEP 562): the cache functions, and
:mod:`mtnftc.cli._checked`'s use of the cache folder, need none of SciPy, SymPy and numba.
"""

from mtnftc.simulation.engines._cache import cache_clear, cache_info

__all__ = ["cache_clear", "cache_info", "precompile"]


def __getattr__(name: str):
    """Import :func:`precompile` on first use."""
    if name != "precompile":
        raise AttributeError(f"module 'mtnftc.simulation.engines' has no attribute {name!r}")
    from mtnftc.simulation.engines.compiled import precompile

    return precompile
