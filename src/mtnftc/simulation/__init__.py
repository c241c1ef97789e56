"""Simulation.

The scenario, the closed loop as numbers, the engines, :func:`simulate`, batches,
results and their metrics and claims. May import :mod:`mtnftc.control`,
:mod:`mtnftc.system` and below.
"""
