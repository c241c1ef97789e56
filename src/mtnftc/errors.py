"""Error types of mtnftc.

Every problem with user input is a :class:`ScenarioError` whose text names the
source (file or API), the key path and the reason, on one line.
"""

from __future__ import annotations

__all__ = [
    "ExpressionError",
    "SampleTimeWarning",
    "ScenarioError",
    "SimulationError",
    "SweepError",
    "one_line",
]


def one_line(text: object, limit: int = 300) -> str:
    """Return ``text`` on one line: control characters escaped, at most ``limit`` characters."""
    text = str(text)
    if any((ch.isspace() and ch != " ") or not ch.isprintable() for ch in text):
        text = "".join(
            ch if ch == " " or (ch.isprintable() and not ch.isspace()) else repr(ch)[1:-1]
            for ch in text
        )
    return text if len(text) <= limit else text[: limit - 3] + "..."


class ScenarioError(ValueError):
    """Invalid scenario input: a file, a value, a key or an expression.

    Parameters
    ----------
    reason
        What is wrong, in a short phrase.
    key
        The key path inside the scenario (``"funnel.xi_0"``), if known.
    source
        The file (or ``"<api>"``) the scenario came from, if known.
    """

    def __init__(self, reason: str, *, key: str | None = None, source: str | None = None):
        self.reason = reason
        self.key = key
        self.source = source
        super().__init__(self._text())

    def _text(self) -> str:
        # one line, whatever user text a part carries (file names, keys, expressions)
        parts = [one_line(p) for p in (self.source, self.key) if p]
        return ": ".join([*parts, one_line(self.reason, limit=600)])

    def at(self, prefix: str) -> ScenarioError:
        """Return a copy whose key path is prefixed by ``prefix``."""
        key = f"{prefix}.{self.key}" if self.key else prefix
        return type(self)(self.reason, key=key, source=self.source)

    def in_source(self, source: str) -> ScenarioError:
        """Return a copy that names ``source`` (unless it names one already)."""
        return type(self)(self.reason, key=self.key, source=self.source or source)


class ExpressionError(ScenarioError):
    """An expression string that the safe parser refuses."""


class SampleTimeWarning(UserWarning):
    """A sample time the controller's first sample already jumps far beyond (likely to fail)."""


class SimulationError(RuntimeError):
    """A simulation that could not be carried out (raised only when asked to)."""


class SweepError(SimulationError):
    """A sweep that cannot run here: a missing optional dependency, an unreachable cluster."""
