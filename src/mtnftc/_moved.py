"""The modules' old import paths, from before the subpackages: still importable, deprecated.

``import mtnftc.baselines`` (and every other public module of the flat package) gives
the module at its new path, :mod:`mtnftc.control.baselines`, with a
:class:`DeprecationWarning` naming it. The old paths go in mtnftc 0.3.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import warnings

# old module -> new module (a prefix: mtnftc.engines.compiled -> ...simulation.engines.compiled)
MOVED = {
    "mtnftc.approximators": "mtnftc.control.approximators",
    "mtnftc.baselines": "mtnftc.control.baselines",
    "mtnftc.batch": "mtnftc.simulation.batch",
    "mtnftc.closed_loop": "mtnftc.simulation.engines.closed_loop",
    "mtnftc.compare": "mtnftc.studies.compare",
    "mtnftc.controller": "mtnftc.control.backstepping",
    "mtnftc.engines": "mtnftc.simulation.engines",
    "mtnftc.faults": "mtnftc.system.faults",
    "mtnftc.funnel": "mtnftc.system.funnel",
    "mtnftc.implementation": "mtnftc.system.implementation",
    "mtnftc.metrics": "mtnftc.simulation.metrics",
    "mtnftc.plant": "mtnftc.system.plant",
    "mtnftc.plotting": "mtnftc.simulation.plotting",
    "mtnftc.reference": "mtnftc.system.reference_signal",
    "mtnftc.report": "mtnftc.studies.report",
    "mtnftc.result": "mtnftc.simulation.result",
    "mtnftc.scenario_file": "mtnftc.scenario.files",
    "mtnftc.simulate": "mtnftc.simulation.simulate",
    "mtnftc.starter": "mtnftc.scenario.starter",
    "mtnftc.sweep": "mtnftc.studies.sweep.study",
    "mtnftc.switching": "mtnftc.system.switching",
    "mtnftc.taylor": "mtnftc.control.taylor",
    "mtnftc.tune": "mtnftc.studies.tune.study",
}


def new_path(name: str) -> str | None:
    """Return the new path of the old module ``name``, or None if it did not move.

    One dictionary lookup: the finder is asked about every import of the process.
    """
    top, _, rest = name.partition(".")
    if top != "mtnftc" or not rest:
        return None
    old = f"mtnftc.{rest.partition('.')[0]}"  # every old path is one level under mtnftc
    new = MOVED.get(old)
    return None if new is None else new + name[len(old) :]


class MovedFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Finds an old path and gives the module at its new one (no other name is its)."""

    def find_spec(self, fullname, path=None, target=None):
        if new_path(fullname) is None:
            return None
        return importlib.util.spec_from_loader(fullname, self)

    def create_module(self, spec):
        new = new_path(spec.name)
        warnings.warn(
            f"{spec.name} is now {new}; import it from there (the old path goes in mtnftc 0.3)",
            DeprecationWarning,
            stacklevel=2,
        )
        module = importlib.import_module(new)  # the same module object under both names
        spec.loader_state = module.__spec__  # the import system sets __spec__ to ``spec``
        return module

    def exec_module(self, module) -> None:
        """Give the module back its own spec (it was executed at its new path)."""
        module.__spec__ = module.__spec__.loader_state


def install() -> None:
    """Put the finder first on :data:`sys.meta_path` (once).

    First: an old package's submodule (``mtnftc.engines.compiled``) would otherwise be
    found again through the moved package's ``__path__`` and loaded a second time.
    """
    if not any(isinstance(f, MovedFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, MovedFinder())
