"""Integration engines.

Each turns a :class:`~mtnftc.closed_loop.ClosedLoop` into a
:class:`~mtnftc.engines._trajectory.Trajectory`.
"""

from ._cache import cache_clear, cache_info
from .compiled import precompile

__all__ = ["cache_clear", "cache_info", "precompile"]
