"""Controllers.

The paper's adaptive backstepping controller with its approximators (the MTN, RBF
networks, fuzzy bases), and the baselines (PPC, PID). May import :mod:`mtnftc.system`
and below.
"""
