"""The structure-independent compiled driver, in four parts joined into one module.

``sampling`` (sample instants and actuator limits, shared with the reference engine),
``law`` (control law and closed-loop right-hand side, the model called through a
function pointer), ``rk`` (the Runge-Kutta stage loop, error norms, dense output),
``metrics`` (the one rule set of the run metrics), ``run`` (segments, events,
recording, single and batch entry points). :mod:`mtnftc.simulation.engines._cache` joins them
(their relative imports dropped: the joined module defines those names itself) and
jits every function; each part also imports on its own, and ``metrics`` and ``sampling``
without numba.
"""

PARTS = ("metrics", "sampling", "law", "rk", "run")
