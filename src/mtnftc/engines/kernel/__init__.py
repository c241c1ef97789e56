"""The structure-independent compiled driver, in four parts joined into one module.

``law`` (control law and closed-loop right-hand side, the model called through a
function pointer), ``rk`` (the Runge-Kutta stage loop, error norms, dense output),
``metrics`` (the one rule set of the run metrics), ``run`` (segments, events,
recording, single and batch entry points). :mod:`mtnftc.engines._cache` joins them
(their relative imports dropped: the joined module defines those names itself) and
jits every function; each part also imports on its own, and ``metrics`` without numba.
"""

PARTS = ("metrics", "law", "rk", "run")
