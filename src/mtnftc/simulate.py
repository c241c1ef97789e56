"""The one entry point: :func:`simulate`.

Engines:

``"compiled"``
    The whole closed loop and a Dormand-Prince 5(4) integrator in numba machine code
    (:mod:`mtnftc.engines.compiled`), generated and cached once per scenario structure.
``"reference"``
    SciPy's solvers with a NumPy right-hand side (:mod:`mtnftc.engines.reference`),
    the accuracy oracle.
``"auto"`` (default)
    The compiled engine when it applies; otherwise the reference engine, with a
    :class:`UserWarning` saying why, and ``result.engine`` saying so too.
"""

from __future__ import annotations

import warnings

from .closed_loop import ClosedLoop
from .engines.reference import integrate_reference
from .errors import ScenarioError, SimulationError
from .result import SimulationResult
from .scenario import Scenario

__all__ = ["ENGINES", "simulate"]

ENGINES = ("auto", "compiled", "reference")
COMPILED_METHODS = ("DOPRI5", "RK4")


def _compiled(loop: ClosedLoop, method: str | None, dt: float | None):
    from .engines.compiled import integrate_compiled

    return integrate_compiled(loop, method=method, dt=dt)


def _auto(loop: ClosedLoop, method: str | None, dt: float | None, stacklevel: int):
    from .engines.compiled import CompiledEngineUnavailable

    try:
        return _compiled(loop, method, dt)
    except (CompiledEngineUnavailable, ScenarioError) as exc:
        if method is not None or dt is not None:
            raise  # the caller asked for a compiled integrator explicitly
        warnings.warn(
            f"{loop.scenario.name}: falling back to the reference engine: {exc}",
            UserWarning,
            stacklevel=stacklevel,
        )
        traj = integrate_reference(loop)
        traj.engine = f"{traj.engine}, fallback: compiled engine unavailable ({exc})"
        return traj


def simulate(
    scenario: Scenario,
    *,
    engine: str = "auto",
    throw: bool = False,
    dt: float | None = None,
    **options,
) -> SimulationResult:
    """Simulate a closed loop.

    Parameters
    ----------
    scenario
        What to simulate (see :func:`mtnftc.load_scenario`).
    engine
        ``"auto"`` (compiled where it applies, else the reference with a warning),
        ``"compiled"`` or ``"reference"`` (SciPy with a NumPy right-hand side).
    throw
        If true, raise :class:`~mtnftc.errors.SimulationError` when the run does not
        complete; by default the result carries the status and message.
    dt
        Compiled engine only: a fixed step (with ``method="RK4"`` or ``"DOPRI5"``).
    **options
        Overrides of :class:`~mtnftc.scenario.SimulationOptions` (``t_final``, ``rtol``...).
        ``method`` may also name a compiled integrator, ``"DOPRI5"`` or ``"RK4"``.

    Returns
    -------
    SimulationResult

    Examples
    --------
    >>> import mtnftc
    >>> sc = mtnftc.load_scenario("paper-example-1")
    >>> res = mtnftc.simulate(sc, t_final=1.0)  # doctest: +SKIP
    >>> res.engine  # doctest: +SKIP
    'compiled (DOPRI5)'
    """
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be a Scenario, got {type(scenario).__name__}")
    if engine not in ENGINES:
        raise ScenarioError(f"must be one of {', '.join(ENGINES)}, got {engine!r}", key="engine")
    method = options.pop("method", None) if options.get("method") in COMPILED_METHODS else None
    if (method is not None or dt is not None) and engine == "reference":
        raise ScenarioError("method DOPRI5/RK4 and dt belong to the compiled engine", key="engine")
    if options:
        scenario = scenario.with_options(**options)
    loop = ClosedLoop(scenario)
    if engine == "reference":
        traj = integrate_reference(loop)
    elif engine == "compiled":
        traj = _compiled(loop, method, dt)
    else:
        traj = _auto(loop, method, dt, stacklevel=3)
    result = SimulationResult(scenario, loop, traj)
    if throw and not result.success:
        raise SimulationError(f"{scenario.name}: {result.status}: {result.message}")
    return result
