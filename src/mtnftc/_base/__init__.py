"""The ground every layer stands on.

Checks of numbers, the safe expression language, generated NumPy code, key paths into a
scenario, atomic files. Imports nothing of mtnftc but :mod:`mtnftc.errors`.
"""
