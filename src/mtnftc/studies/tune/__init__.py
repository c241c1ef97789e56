"""Tuning.

The best values of some scenario numbers for one objective, under constraints. May
import :mod:`mtnftc.studies.sweep` (its key paths), :mod:`mtnftc.output`,
:mod:`mtnftc.simulation` and below.
"""

from mtnftc.studies.tune.study import TuneResult, load_tune_spec, tune

__all__ = ["TuneResult", "load_tune_spec", "tune"]
