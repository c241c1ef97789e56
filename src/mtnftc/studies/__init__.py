"""Studies built on batches of simulations: falsification (and, later, sweeps and tuning).

A study may import the simulation, system and I/O layers of mtnftc, never the command line.
"""
