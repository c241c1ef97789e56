"""Sweeps and Monte-Carlo studies.

A spec, its variants in chunks, a Parquet store, figures and sensitivity. May import
:mod:`mtnftc.output`, :mod:`mtnftc.simulation` and below.
"""

from mtnftc.studies.sweep.study import SweepResult, load_sweep_spec, read_sweep, sweep

__all__ = ["SweepResult", "load_sweep_spec", "read_sweep", "sweep"]
