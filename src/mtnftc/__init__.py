"""Adaptive fault-tolerant prescribed-performance control of switched nonlinear systems.

mtnftc implements the multi-dimensional Taylor network (MTN) controller of He, Zhu,
Lu and Han for any switched strict-feedback system of the paper's class, simulates
it in closed loop and checks the paper's claims on every run.

The public names are imported on first use (PEP 562), so that ``import mtnftc`` and
the command line's ``--help``, ``list`` and ``init`` (and ``show`` and ``validate`` of
an input checked before, :mod:`mtnftc.cli._checked`) do not pay for SymPy, SciPy and
numba until a scenario is built or simulated.
"""

from __future__ import annotations

import importlib
import sys
import types
from typing import TYPE_CHECKING

from mtnftc import _moved
from mtnftc._version import __version__

if TYPE_CHECKING:  # pragma: no cover - what the lazy names are, for type checkers
    from mtnftc.control.approximators import FuzzyBasis, RBFNetwork
    from mtnftc.control.backstepping import Controller
    from mtnftc.control.baselines import PIDController, PPCController
    from mtnftc.control.taylor import MTNBasis
    from mtnftc.errors import ExpressionError, ScenarioError, SimulationError
    from mtnftc.export.core import export
    from mtnftc.scenario.core import Scenario, SimulationOptions
    from mtnftc.scenario.files import (
        builtin_scenarios,
        load_scenario,
        scenario_from_dict,
        scenario_to_dict,
        scenario_to_toml,
    )
    from mtnftc.scenario.reading import apply_overrides, remove_keys
    from mtnftc.simulation.batch import simulate_many
    from mtnftc.simulation.engines import cache_clear, cache_info, precompile
    from mtnftc.simulation.result import SimulationResult
    from mtnftc.simulation.simulate import simulate
    from mtnftc.studies.compare import Comparison, compare
    from mtnftc.studies.falsify import FalsifyResult, falsify, load_falsify_spec
    from mtnftc.studies.sweep.study import SweepResult, load_sweep_spec, read_sweep, sweep
    from mtnftc.studies.tune.study import TuneResult, load_tune_spec, tune
    from mtnftc.system.faults import (
        ActuatorFaults,
        Bias,
        Floating,
        LockInPlace,
        LossOfEffectiveness,
        Stuck,
    )
    from mtnftc.system.funnel import Funnel
    from mtnftc.system.implementation import Implementation
    from mtnftc.system.plant import ExternalFault, Mode, Plant
    from mtnftc.system.reference_signal import Reference
    from mtnftc.system.switching import (
        PeriodicSwitching,
        RandomSwitching,
        ScheduledSwitching,
        StateSwitching,
    )

# public name -> the module that defines it
_LAZY = {
    "simulate_many": "simulation.batch",
    "Controller": "control.backstepping",
    "ExpressionError": "errors",
    "ScenarioError": "errors",
    "SimulationError": "errors",
    "export": "export.core",
    "ActuatorFaults": "system.faults",
    "Bias": "system.faults",
    "Floating": "system.faults",
    "LockInPlace": "system.faults",
    "Stuck": "system.faults",
    "LossOfEffectiveness": "system.faults",
    "Funnel": "system.funnel",
    "Implementation": "system.implementation",
    "ExternalFault": "system.plant",
    "Mode": "system.plant",
    "Plant": "system.plant",
    "Reference": "system.reference_signal",
    "SimulationResult": "simulation.result",
    "Scenario": "scenario.core",
    "SimulationOptions": "scenario.core",
    "apply_overrides": "scenario.reading",
    "builtin_scenarios": "scenario.files",
    "load_scenario": "scenario.files",
    "remove_keys": "scenario.reading",
    "scenario_from_dict": "scenario.files",
    "scenario_to_dict": "scenario.files",
    "scenario_to_toml": "scenario.files",
    "simulate": "simulation.simulate",
    "PeriodicSwitching": "system.switching",
    "RandomSwitching": "system.switching",
    "ScheduledSwitching": "system.switching",
    "StateSwitching": "system.switching",
    "MTNBasis": "control.taylor",
    "RBFNetwork": "control.approximators",
    "FuzzyBasis": "control.approximators",
    "PPCController": "control.baselines",
    "PIDController": "control.baselines",
    "compare": "studies.compare",
    "Comparison": "studies.compare",
    "cache_clear": "simulation.engines",
    "cache_info": "simulation.engines",
    "precompile": "simulation.engines",
    "sweep": "studies.sweep.study",
    "SweepResult": "studies.sweep.study",
    "load_sweep_spec": "studies.sweep.study",
    "read_sweep": "studies.sweep.study",
    "tune": "studies.tune.study",
    "TuneResult": "studies.tune.study",
    "load_tune_spec": "studies.tune.study",
    "falsify": "studies.falsify",
    "FalsifyResult": "studies.falsify",
    "load_falsify_spec": "studies.falsify",
}

__all__ = [  # static, for type checkers and linters; the same names as _LAZY (tested)
    "ActuatorFaults",
    "Bias",
    "Comparison",
    "Controller",
    "ExpressionError",
    "ExternalFault",
    "FalsifyResult",
    "Floating",
    "Funnel",
    "FuzzyBasis",
    "Implementation",
    "LockInPlace",
    "LossOfEffectiveness",
    "MTNBasis",
    "Mode",
    "PIDController",
    "PPCController",
    "PeriodicSwitching",
    "Plant",
    "RBFNetwork",
    "RandomSwitching",
    "Reference",
    "Scenario",
    "ScenarioError",
    "ScheduledSwitching",
    "SimulationError",
    "SimulationOptions",
    "SimulationResult",
    "StateSwitching",
    "Stuck",
    "SweepResult",
    "TuneResult",
    "__version__",
    "apply_overrides",
    "builtin_scenarios",
    "cache_clear",
    "cache_info",
    "compare",
    "export",
    "falsify",
    "load_falsify_spec",
    "load_scenario",
    "load_sweep_spec",
    "load_tune_spec",
    "precompile",
    "read_sweep",
    "remove_keys",
    "scenario_from_dict",
    "scenario_to_dict",
    "scenario_to_toml",
    "simulate",
    "simulate_many",
    "sweep",
    "tune",
]


def __getattr__(name: str):
    """Import a public name on first use."""
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'mtnftc' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_LAZY})


class _Package(types.ModuleType):
    """The package module: ``mtnftc.simulate`` (and the like) stays the function.

    Importing the subpackage ``mtnftc.export`` (which any ``from mtnftc.export...
    import`` does), or an old module path such as ``mtnftc.simulate``
    (:mod:`mtnftc._moved`), sets the package attribute of that name to the module, which
    would hide the function of that name once it is imported lazily; keep the function.
    """

    def __setattr__(self, name: str, value) -> None:
        if name in _SHADOWED and isinstance(value, types.ModuleType):
            value = getattr(value, name)
        super().__setattr__(name, value)


# a subpackage, or an old module path, named as the function it holds
_SHADOWED = ("compare", "export", "simulate", "sweep", "tune")


sys.modules[__name__].__class__ = _Package
_moved.install()
