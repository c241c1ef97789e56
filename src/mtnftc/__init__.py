"""Adaptive fault-tolerant prescribed-performance control of switched nonlinear systems.

mtnftc implements the multi-dimensional Taylor network (MTN) controller of He, Zhu,
Lu and Han for any switched strict-feedback system of the paper's class, simulates
it in closed loop and checks the paper's claims on every run.

The public names are imported on first use (PEP 562), so that ``import mtnftc`` and
the command line's ``--help``, ``list`` and ``init`` (and ``show`` and ``validate`` of
an input checked before, :mod:`mtnftc._checked`) do not pay for SymPy, SciPy and
numba until a scenario is built or simulated.
"""

from __future__ import annotations

import importlib
import sys
import types
from typing import TYPE_CHECKING

from ._version import __version__

if TYPE_CHECKING:  # pragma: no cover - what the lazy names are, for type checkers
    from ._reading import apply_overrides, remove_keys
    from .approximators import FuzzyBasis, RBFNetwork
    from .baselines import PIDController, PPCController
    from .batch import simulate_many
    from .compare import Comparison, compare
    from .controller import Controller
    from .engines import cache_clear, cache_info, precompile
    from .errors import ExpressionError, ScenarioError, SimulationError
    from .export import export
    from .faults import (
        ActuatorFaults,
        Bias,
        Floating,
        LockInPlace,
        LossOfEffectiveness,
        Stuck,
    )
    from .funnel import Funnel
    from .implementation import Implementation
    from .plant import ExternalFault, Mode, Plant
    from .reference import Reference
    from .result import SimulationResult
    from .scenario import Scenario, SimulationOptions
    from .scenario_file import (
        builtin_scenarios,
        load_scenario,
        scenario_from_dict,
        scenario_to_dict,
        scenario_to_toml,
    )
    from .simulate import simulate
    from .studies.falsify import FalsifyResult, falsify, load_falsify_spec
    from .sweep import SweepResult, load_sweep_spec, read_sweep, sweep
    from .switching import PeriodicSwitching, RandomSwitching, ScheduledSwitching, StateSwitching
    from .taylor import MTNBasis
    from .tune import TuneResult, load_tune_spec, tune

# public name -> the module that defines it
_LAZY = {
    "simulate_many": "batch",
    "Controller": "controller",
    "ExpressionError": "errors",
    "ScenarioError": "errors",
    "SimulationError": "errors",
    "export": "export",
    "ActuatorFaults": "faults",
    "Bias": "faults",
    "Floating": "faults",
    "LockInPlace": "faults",
    "Stuck": "faults",
    "LossOfEffectiveness": "faults",
    "Funnel": "funnel",
    "Implementation": "implementation",
    "ExternalFault": "plant",
    "Mode": "plant",
    "Plant": "plant",
    "Reference": "reference",
    "SimulationResult": "result",
    "Scenario": "scenario",
    "SimulationOptions": "scenario",
    "apply_overrides": "_reading",
    "builtin_scenarios": "scenario_file",
    "load_scenario": "scenario_file",
    "remove_keys": "_reading",
    "scenario_from_dict": "scenario_file",
    "scenario_to_dict": "scenario_file",
    "scenario_to_toml": "scenario_file",
    "simulate": "simulate",
    "PeriodicSwitching": "switching",
    "RandomSwitching": "switching",
    "ScheduledSwitching": "switching",
    "StateSwitching": "switching",
    "MTNBasis": "taylor",
    "RBFNetwork": "approximators",
    "FuzzyBasis": "approximators",
    "PPCController": "baselines",
    "PIDController": "baselines",
    "compare": "compare",
    "Comparison": "compare",
    "cache_clear": "engines",
    "cache_info": "engines",
    "precompile": "engines",
    "falsify": "studies.falsify",
    "FalsifyResult": "studies.falsify",
    "load_falsify_spec": "studies.falsify",
    "sweep": "sweep",
    "SweepResult": "sweep",
    "load_sweep_spec": "sweep",
    "read_sweep": "sweep",
    "tune": "tune",
    "TuneResult": "tune",
    "load_tune_spec": "tune",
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
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_LAZY})


class _Package(types.ModuleType):
    """The package module: ``mtnftc.simulate`` (and the like) stays the function.

    Importing the submodule ``mtnftc.simulate`` (which any ``from .simulate import``
    does) sets the package attribute of that name to the module, which would hide the
    function :func:`simulate` once it is imported lazily; keep the function instead.
    """

    def __setattr__(self, name: str, value) -> None:
        if name in _SHADOWED and isinstance(value, types.ModuleType):
            value = getattr(value, name)
        super().__setattr__(name, value)


# submodules named as the function they define
_SHADOWED = ("compare", "export", "simulate", "sweep", "tune")


sys.modules[__name__].__class__ = _Package
