"""The controlled system.

The switched plant (1), its actuator and external faults, the switching signals, the
reference y_d, the funnel, and the implementation's effects. May import
:mod:`mtnftc._base` and :mod:`mtnftc.errors` only.
"""
