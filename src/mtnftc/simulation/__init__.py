"""Simulation.

The closed loop as numbers, the engines, :func:`simulate`, batches, results, their
metrics and claims, and the paper's figures of a result. May import
:mod:`mtnftc.scenario`, :mod:`mtnftc.control`, :mod:`mtnftc.system` and below.
"""
