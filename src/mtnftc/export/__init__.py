"""Export of a scenario's controller as stand-alone C99 or Python code.

:func:`export` (``core``), what the code is made of (``data``), its emitters (``c``,
``python``, ``basis``). May import :mod:`mtnftc.output`, :mod:`mtnftc.simulation` and
below.
"""

from mtnftc.export.core import (
    LANGUAGES,
    SampledCheck,
    export,
    export_files,
    export_with_check,
    sampled_check,
)
from mtnftc.export.data import ControllerData, Ramps, controller_data

__all__ = [
    "LANGUAGES",
    "ControllerData",
    "Ramps",
    "SampledCheck",
    "controller_data",
    "export",
    "export_files",
    "export_with_check",
    "sampled_check",
]
