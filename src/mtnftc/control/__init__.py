"""Controllers.

The interface every controller kind answers (``base``) and the kinds by name
(``kinds``): the paper's adaptive backstepping controller with its approximators (the
MTN, RBF networks, fuzzy bases), and the baselines (PPC, PID). May import
:mod:`mtnftc.system` and below.
"""
