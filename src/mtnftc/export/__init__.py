"""Export of a scenario's controller as stand-alone C99 or Python code.

May import :mod:`mtnftc.output`, :mod:`mtnftc.simulation` and below.
"""

from mtnftc.export.core import export

__all__ = ["export"]
