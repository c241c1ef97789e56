"""Adaptive fault-tolerant prescribed-performance control of switched nonlinear systems.

mtnftc implements the multi-dimensional Taylor network (MTN) controller of He, Zhu,
Lu and Han for any switched strict-feedback system of the paper's class, simulates
it in closed loop and checks the paper's claims on every run.
"""

from .batch import simulate_many
from .controller import Controller
from .engines import cache_clear, cache_info, precompile
from .errors import ExpressionError, ScenarioError, SimulationError
from .faults import ActuatorFaults, LockInPlace, LossOfEffectiveness
from .funnel import Funnel
from .plant import ExternalFault, Mode, Plant
from .reference import Reference
from .result import SimulationResult
from .scenario import Scenario, SimulationOptions
from .scenario_file import (
    apply_overrides,
    builtin_scenarios,
    load_scenario,
    scenario_from_dict,
    scenario_to_dict,
    scenario_to_toml,
)
from .simulate import simulate
from .sweep import SweepResult, load_sweep_spec, read_sweep, sweep
from .switching import PeriodicSwitching, RandomSwitching, ScheduledSwitching
from .taylor import MTNBasis

__version__ = "0.1.0"

__all__ = [
    "ActuatorFaults",
    "Controller",
    "ExpressionError",
    "ExternalFault",
    "Funnel",
    "LockInPlace",
    "LossOfEffectiveness",
    "MTNBasis",
    "Mode",
    "PeriodicSwitching",
    "Plant",
    "RandomSwitching",
    "Reference",
    "Scenario",
    "ScenarioError",
    "ScheduledSwitching",
    "SimulationError",
    "SimulationOptions",
    "SimulationResult",
    "SweepResult",
    "__version__",
    "apply_overrides",
    "builtin_scenarios",
    "cache_clear",
    "cache_info",
    "load_scenario",
    "load_sweep_spec",
    "precompile",
    "read_sweep",
    "scenario_from_dict",
    "scenario_to_dict",
    "scenario_to_toml",
    "simulate",
    "simulate_many",
    "sweep",
]
