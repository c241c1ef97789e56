"""The one entry point: :func:`simulate`.

Engines:

``"compiled"``
    The whole closed loop and a Dormand-Prince 5(4) integrator in numba machine code
    (:mod:`mtnftc.simulation.engines.compiled`), generated and cached once per scenario structure.
``"reference"``
    SciPy's solvers with a NumPy right-hand side (:mod:`mtnftc.simulation.engines.reference`),
    the accuracy oracle.
``"auto"`` (default)
    The compiled engine when it applies; otherwise the reference engine, with a
    :class:`UserWarning` saying why, and ``result.engine`` saying so too.
"""

from __future__ import annotations

import warnings

from mtnftc.errors import SampleTimeWarning, ScenarioError, SimulationError
from mtnftc.scenario.core import Scenario
from mtnftc.simulation.engines.closed_loop import ClosedLoop
from mtnftc.simulation.engines.reference import integrate_reference
from mtnftc.simulation.result import SimulationResult
from mtnftc.system.implementation import FIRST_SAMPLE_FACTOR

__all__ = ["ENGINES", "first_sample_warning", "simulate"]

ENGINES = ("auto", "compiled", "reference")
_ALIASES = {"DOPRI5": "RK45"}  # the compiled engine's former name for SciPy's RK45 pair


def option_changes(options: dict, method: str | None = None, dt: float | None = None) -> dict:
    """Return the :class:`SimulationOptions` changes of a call.

    ``options`` with the method (its former names mapped) and a fixed step ``dt``
    folded in; :func:`simulate` and :func:`mtnftc.simulate_many` share it.
    """
    changes = dict(options)
    if method is not None:
        changes["method"] = method
    if "method" in changes:
        changes["method"] = _ALIASES.get(changes["method"], changes["method"])
    if dt is not None:
        changes["dt"] = dt
    return changes


def _compiled(loop: ClosedLoop):
    from mtnftc.simulation.engines.compiled import integrate_compiled

    return integrate_compiled(loop)


def _auto(loop: ClosedLoop, stacklevel: int):
    from mtnftc.simulation.engines.compiled import CompiledEngineUnavailable

    try:
        return _compiled(loop)
    except (CompiledEngineUnavailable, ScenarioError) as exc:
        if loop.scenario.simulation.dt is not None:
            raise  # a fixed step: only the compiled engine has one
        warnings.warn(
            f"{loop.scenario.name}: falling back to the reference engine: {exc}",
            UserWarning,
            stacklevel=stacklevel,
        )
        traj = integrate_reference(loop)
        traj.engine = f"{traj.engine}, fallback: compiled engine unavailable ({exc})"
        return traj


def first_sample_warning(loop: ClosedLoop | Scenario) -> str | None:
    """Return the warning of a sample time the first sample already jumps beyond, or None.

    The paper's controller, sampled (``implementation.sample_time``), whose first held
    update of the estimates changes the command so much that, held for one sample, the
    change alone would drive the last state more than
    :data:`~mtnftc.system.implementation.FIRST_SAMPLE_FACTOR` times ``|z_n|``
    (:meth:`~.closed_loop.ClosedLoop.first_sample_change`). The zero-order-hold
    update of (48), (49) is an explicit step, and the continuous law would have crushed
    ``z_n`` long before the sample ends. Such runs are likely to fail: a warning, not a
    verdict (the run's status is).
    """
    if isinstance(loop, Scenario):
        loop = ClosedLoop(loop)
    sc = loop.scenario
    if not sc.implementation.sampled or sc.controller.kind != "mtn-ftc":
        return None
    v0_0, v0_1, m = loop.first_sample_change()
    if m <= FIRST_SAMPLE_FACTOR:
        return None
    T = sc.implementation.sample_time
    return (
        f"{sc.name}: at implementation.sample_time = {T:g} s the first sample's update of "
        f"the estimates changes the command from {v0_0:.3g} to {v0_1:.3g}, which held for "
        f"one sample drives the last state {m:.3g} times |z_n| (above "
        f"{FIRST_SAMPLE_FACTOR:g}): the zero-order-hold update is an explicit step on a "
        "loop the continuous law settles within a fraction of a sample, and the sampled "
        "run is likely to diverge; a shorter sample time or smaller gains may hold it "
        "(docs/implementation.md)"
    )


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
        A fixed step (compiled engine): ``simulation.dt``.
    **options
        Overrides of :class:`~mtnftc.scenario.core.SimulationOptions` (``t_final``, ``rtol``,
        ``method`` (``RK45``, ``DOP853``, ``RK4`` with ``dt``, or a SciPy method)...).

    Returns
    -------
    SimulationResult

    Examples
    --------
    >>> import mtnftc
    >>> sc = mtnftc.load_scenario("paper-example-1")
    >>> res = mtnftc.simulate(sc, t_final=1.0)  # doctest: +SKIP
    >>> res.engine  # doctest: +SKIP
    'compiled (RK45)'
    """
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be a Scenario, got {type(scenario).__name__}")
    if engine not in ENGINES:
        raise ScenarioError(f"must be one of {', '.join(ENGINES)}, got {engine!r}", key="engine")
    options = option_changes(options, dt=dt)
    if options:
        scenario = scenario.with_options(**options)
    loop = ClosedLoop(scenario)
    text = first_sample_warning(loop)
    if text is not None:
        warnings.warn(text, SampleTimeWarning, stacklevel=2)
    if engine == "reference":
        traj = integrate_reference(loop)
    elif engine == "compiled":
        traj = _compiled(loop)
    else:
        traj = _auto(loop, stacklevel=3)
    result = SimulationResult(scenario, loop, traj)
    if throw and not result.success:
        raise SimulationError(f"{scenario.name}: {result.status}: {result.message}")
    return result
