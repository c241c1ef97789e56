"""Falsification: an optimiser searches what the loop must tolerate for its worst run.

:func:`falsify` reads a falsification spec (``docs/falsification.md``), runs each
optimiser at one budget of simulations (one batch call per generation) and writes the
worst case found as a scenario file ``mtnftc run`` reproduces, with its run folder and
report page, the robustness against the simulations, and a summary. May import
:mod:`mtnftc.studies.sweep` (its key paths), :mod:`mtnftc.studies.report`,
:mod:`mtnftc.output`, :mod:`mtnftc.simulation` and below.
"""

from .run import FalsifyResult, falsify
from .spec import FalsifyPlan, load_falsify_spec

__all__ = ["FalsifyPlan", "FalsifyResult", "falsify", "load_falsify_spec"]
