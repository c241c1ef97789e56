"""Scenarios: everything needed to simulate one closed loop, and its file format.

:class:`Scenario` and :class:`SimulationOptions` (``core``), scenario files in TOML
(``reading``: a file into a dict, without SymPy; ``files``: the dict into a scenario;
``text``: back to TOML), the starter files of ``mtnftc init``. May import
:mod:`mtnftc.control`, :mod:`mtnftc.system` and below.

The names of ``core`` are imported on first use (PEP 562): ``mtnftc list`` reads the
built-in files through ``reading`` without SymPy or NumPy.
"""

from __future__ import annotations

import importlib

__all__ = ["MAX_OUTPUT_POINTS", "MAX_STEPS", "METHODS", "Scenario", "SimulationOptions"]


def __getattr__(name: str):
    """Import the names of :mod:`mtnftc.scenario.core` on first use."""
    if name not in __all__:
        raise AttributeError(f"module 'mtnftc.scenario' has no attribute {name!r}")
    return getattr(importlib.import_module("mtnftc.scenario.core"), name)
