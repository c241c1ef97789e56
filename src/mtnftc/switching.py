"""Switching signals sigma(t) in {1..s}: periodic, scheduled and random with dwell time.

Each signal yields its *segments*: the list of ``(start_time, mode)`` pairs up to a
horizon, starting at ``t = 0``. A mode holds on the half-open interval from its
start to the next start (sigma is right-continuous).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from . import _validate as v
from .errors import ScenarioError

__all__ = [
    "AbstractSwitching",
    "PeriodicSwitching",
    "RandomSwitching",
    "ScheduledSwitching",
]

MAX_SWITCHES = 1_000_000


class AbstractSwitching(ABC):
    """A switching signal."""

    @abstractmethod
    def segments(self, t_final: float) -> list[tuple[float, int]]:
        """Return the ``(start, mode)`` pairs that begin before ``t_final``."""

    @abstractmethod
    def modes_used(self) -> set[int]:
        """Return the modes the signal can take (to check against the plant)."""

    def mode_at(self, t, t_final: float | None = None):
        """Return sigma(t) (vectorised over ``t``)."""
        t = np.asarray(t, dtype=float)
        horizon = float(np.max(t)) + 1.0 if t_final is None else float(t_final)
        try:
            starts, modes = _segment_arrays(self, horizon)
        except TypeError:  # an unhashable user-defined signal
            starts, modes = _segment_arrays.__wrapped__(self, horizon)
        index = np.searchsorted(starts, t, side="right") - 1
        return modes[np.clip(index, 0, None)]


@lru_cache(maxsize=16)
def _segment_arrays(signal: AbstractSwitching, horizon: float) -> tuple[np.ndarray, np.ndarray]:
    # Cached: the closed loop asks for the mode of every segment, which would otherwise
    # regenerate all the segments each time (quadratic in the number of switches).
    starts, modes = zip(*signal.segments(horizon), strict=True)
    starts, modes = np.asarray(starts, dtype=float), np.asarray(modes)
    starts.flags.writeable = modes.flags.writeable = False
    return starts, modes


@dataclass(frozen=True)
class PeriodicSwitching(AbstractSwitching):
    """Cycle through ``sequence`` (default 1, 2, ..., s), holding each mode ``dwell`` seconds."""

    dwell: float
    sequence: tuple = (1, 2)

    def __post_init__(self) -> None:
        object.__setattr__(self, "dwell", v.positive(self.dwell, "dwell"))
        seq = v.vector(self.sequence, "sequence", check=lambda x, k: v.integer(x, k, low=1))
        if not seq:
            raise ScenarioError("needs at least one mode", key="sequence")
        object.__setattr__(self, "sequence", seq)

    def segments(self, t_final: float) -> list[tuple[float, int]]:  # noqa: D102
        count = int(np.ceil(t_final / self.dwell))
        if count > MAX_SWITCHES:
            raise ScenarioError(f"more than {MAX_SWITCHES} switches up to t_final", key="dwell")
        out = [(i * self.dwell, self.sequence[i % len(self.sequence)]) for i in range(count)]
        return out or [(0.0, self.sequence[0])]

    def modes_used(self) -> set[int]:  # noqa: D102
        return set(self.sequence)


@dataclass(frozen=True)
class ScheduledSwitching(AbstractSwitching):
    """An explicit schedule: ``modes[i]`` holds from ``times[i]`` on; ``times[0]`` must be 0."""

    times: tuple
    modes: tuple

    def __post_init__(self) -> None:
        times = v.vector(self.times, "times", check=v.nonnegative)
        modes = v.vector(
            self.modes, "modes", len(times), check=lambda x, k: v.integer(x, k, low=1)
        )
        if not times:
            raise ScenarioError("needs at least one entry", key="times")
        if times[0] != 0.0:
            raise ScenarioError(f"must start at 0, got {times[0]:g}", key="times[0]")
        for i in range(1, len(times)):
            if times[i] <= times[i - 1]:
                raise ScenarioError("must be strictly increasing", key=f"times[{i}]")
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "modes", modes)

    def segments(self, t_final: float) -> list[tuple[float, int]]:  # noqa: D102
        return [(t, m) for t, m in zip(self.times, self.modes, strict=True) if t < t_final] or [
            (0.0, self.modes[0])
        ]

    def modes_used(self) -> set[int]:  # noqa: D102
        return set(self.modes)


@dataclass(frozen=True)
class RandomSwitching(AbstractSwitching):
    """Random switching with dwell times uniform in ``[min_dwell, max_dwell]``.

    The next mode is uniform among the other ``s`` modes; reproducible from ``seed``
    (NumPy's PCG64).
    """

    min_dwell: float
    max_dwell: float
    seed: int
    s: int = 2
    initial_mode: int = 1
    _drawn: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        lo = v.positive(self.min_dwell, "min_dwell")
        hi = v.positive(self.max_dwell, "max_dwell")
        if hi < lo:
            raise ScenarioError(f"must be >= min_dwell ({lo:g}), got {hi:g}", key="max_dwell")
        object.__setattr__(self, "min_dwell", lo)
        object.__setattr__(self, "max_dwell", hi)
        object.__setattr__(self, "seed", v.integer(self.seed, "seed", low=0))
        object.__setattr__(self, "s", v.integer(self.s, "s", low=1))
        object.__setattr__(
            self, "initial_mode", v.integer(self.initial_mode, "initial_mode", low=1)
        )
        if self.initial_mode > self.s:
            raise ScenarioError(
                f"mode {self.initial_mode} does not exist (there are {self.s})",
                key="initial_mode",
            )

    def segments(self, t_final: float) -> list[tuple[float, int]]:  # noqa: D102
        # Drawn once per horizon: a scenario asks for its segments several times.
        if t_final not in self._drawn:
            self._drawn[t_final] = self._draw(t_final)
        return list(self._drawn[t_final])

    def _draw(self, t_final: float) -> list[tuple[float, int]]:
        if t_final / self.min_dwell > MAX_SWITCHES:
            raise ScenarioError(
                f"more than {MAX_SWITCHES} switches up to t_final", key="min_dwell"
            )
        rng = np.random.default_rng(self.seed)
        t, mode, out = 0.0, self.initial_mode, []
        while t < t_final:
            out.append((t, mode))
            t += rng.uniform(self.min_dwell, self.max_dwell)
            if self.s > 1:
                others = [k for k in range(1, self.s + 1) if k != mode]
                mode = others[int(rng.integers(len(others)))]
        return out

    def modes_used(self) -> set[int]:  # noqa: D102
        return set(range(1, self.s + 1))
