"""The controller kinds, by their names in a scenario file (``[controller] kind``).

A new kind is a class of :class:`~mtnftc.control.base.ControllerKind` added here, with
its law in the compiled driver (docs/architecture.md).
"""

from __future__ import annotations

from mtnftc.control.backstepping import Controller
from mtnftc.control.baselines import PIDController, PPCController

__all__ = ["KINDS"]

KINDS = {kind.kind: kind for kind in (Controller, PPCController, PIDController)}
