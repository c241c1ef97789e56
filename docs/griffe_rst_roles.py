"""A griffe extension for the site: Sphinx roles in docstrings shown as code.

The docstrings are NumPy style and cite other objects with Sphinx roles
(``:func:`simulate```, ``:class:`~mtnftc.simulation.result.SimulationResult```), which Markdown would
show literally. This rewrites each role to a code span (the last dotted part when the
target starts with ``~``, as Sphinx does); the source files are left as they are.
"""

from __future__ import annotations

import re
from typing import Any

import griffe

_ROLE = re.compile(r":(?:func|class|mod|meth|attr|data|exc|obj):`(~?)([^`]+)`")


def _code(match: re.Match) -> str:
    target = match.group(2)
    return f"`{target.rsplit('.', 1)[-1] if match.group(1) else target}`"


class SphinxRolesAsCode(griffe.Extension):
    """Rewrite Sphinx cross-reference roles in every docstring to code spans."""

    def on_instance(self, *, obj: griffe.Object, **kwargs: Any) -> None:
        """Rewrite the docstring of one object, once it is loaded."""
        if obj.docstring is not None:
            obj.docstring.value = _ROLE.sub(_code, obj.docstring.value)
