"""Studies built on batches of simulations.

Sweeps and Monte-Carlo, tuning, comparisons of controllers, falsification. May import
:mod:`mtnftc.output`, :mod:`mtnftc.simulation` and below, never the command line.
"""
