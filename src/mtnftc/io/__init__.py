"""Input and output.

Scenario files (TOML), starter files, run folders, and the paper's figures. May import
:mod:`mtnftc.simulation` and below.
"""
