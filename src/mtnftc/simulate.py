"""The one entry point: :func:`simulate`."""

from __future__ import annotations

from .closed_loop import ClosedLoop
from .engines.reference import integrate_reference
from .errors import ScenarioError, SimulationError
from .result import SimulationResult
from .scenario import Scenario

__all__ = ["ENGINES", "simulate"]

ENGINES = ("reference",)


def simulate(
    scenario: Scenario, *, engine: str = "reference", throw: bool = False, **options
) -> SimulationResult:
    """Simulate a closed loop.

    Parameters
    ----------
    scenario
        What to simulate (see :func:`mtnftc.load_scenario`).
    engine
        ``"reference"`` (SciPy with a NumPy right-hand side).
    throw
        If true, raise :class:`~mtnftc.errors.SimulationError` when the run does not
        complete; by default the result carries the status and message.
    **options
        Overrides of :class:`~mtnftc.scenario.SimulationOptions` (``t_final``, ``rtol``...).

    Returns
    -------
    SimulationResult
    """
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be a Scenario, got {type(scenario).__name__}")
    if engine not in ENGINES:
        raise ScenarioError(f"must be one of {', '.join(ENGINES)}, got {engine!r}", key="engine")
    if options:
        scenario = scenario.with_options(**options)
    loop = ClosedLoop(scenario)
    traj = integrate_reference(loop)
    result = SimulationResult(scenario, loop, traj)
    if throw and not result.success:
        raise SimulationError(f"{scenario.name}: {result.status}: {result.message}")
    return result
