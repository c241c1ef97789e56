"""Scenarios: everything needed to simulate one closed loop, and its file format.

:class:`Scenario` and :class:`SimulationOptions` (``core``), scenario files in TOML
(``files``: reading, overrides, writing back), the starter files of ``mtnftc init``. May
import :mod:`mtnftc.control`, :mod:`mtnftc.system` and below.
"""

from mtnftc.scenario.core import (
    MAX_OUTPUT_POINTS,
    MAX_STEPS,
    METHODS,
    Scenario,
    SimulationOptions,
)

__all__ = ["MAX_OUTPUT_POINTS", "MAX_STEPS", "METHODS", "Scenario", "SimulationOptions"]
