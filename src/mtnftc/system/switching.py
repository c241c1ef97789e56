"""Switching signals sigma in {1..s}: periodic, scheduled, random, and state-dependent.

A time-driven signal yields its *segments*: the list of ``(start_time, mode)`` pairs up
to a horizon, starting at ``t = 0``. A mode holds on the half-open interval from its
start to the next start (sigma is right-continuous). A state-dependent signal
(:class:`StateSwitching`) picks the mode from regions of the state; its instants are
found during the run, as events, by both engines.
"""

from __future__ import annotations

import ast
import re
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from mtnftc._base import checks as v
from mtnftc.errors import ScenarioError

__all__ = [
    "AbstractSwitching",
    "PeriodicSwitching",
    "RandomSwitching",
    "ScheduledSwitching",
    "StateSwitching",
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
        starts, modes = self._segment_arrays(horizon)
        index = np.searchsorted(starts, t, side="right") - 1
        return modes[np.maximum(index, 0)]

    def _segment_arrays(self, horizon: float) -> tuple[np.ndarray, np.ndarray]:
        """Return the segments' starts and modes up to ``horizon`` as (read-only) arrays."""
        try:
            return _segment_arrays(self, horizon)
        except TypeError:  # an unhashable user-defined signal
            return _segment_arrays.__wrapped__(self, horizon)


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

    def _segment_arrays(self, horizon: float) -> tuple[np.ndarray, np.ndarray]:
        # Kept with the draw: a batch's variants each have a signal of their own, which
        # the shared cache of the other signals would only hash and evict.
        key = ("arrays", horizon)
        if key not in self._drawn:
            self._drawn[key] = _segment_arrays.__wrapped__(self, horizon)
        return self._drawn[key]

    def _draw(self, t_final: float) -> list[tuple[float, int]]:
        if t_final / self.min_dwell > MAX_SWITCHES:
            raise ScenarioError(
                f"more than {MAX_SWITCHES} switches up to t_final", key="min_dwell"
            )
        rng = np.random.Generator(np.random.PCG64(self.seed))  # default_rng's, without its checks
        t, mode, out = 0.0, self.initial_mode, []
        if self.s > 2:
            while t < t_final:
                out.append((t, mode))
                t += rng.uniform(self.min_dwell, self.max_dwell)
                others = [k for k in range(1, self.s + 1) if k != mode]
                mode = others[int(rng.integers(len(others)))]
            return out
        # One other mode (or none): its draw, rng.integers(1), is 0 and takes no bits from
        # the stream, so the dwells are the stream's uniforms, drawn a block at a time.
        block = min(int(t_final / (0.5 * (self.min_dwell + self.max_dwell))) + 8, 4096)
        while t < t_final:
            for dwell in rng.uniform(self.min_dwell, self.max_dwell, block).tolist():
                out.append((t, mode))
                t += dwell
                mode = 3 - mode if self.s == 2 else mode
                if t >= t_final:
                    break
        return out

    def modes_used(self) -> set[int]:  # noqa: D102
        return set(range(1, self.s + 1))


# The comparisons a region's condition may use: ``A > B`` is ``g = A - B > 0``.
_ABOVE, _BELOW = (ast.Gt, ast.GtE), (ast.Lt, ast.LtE)
MAX_REGIONS = 32


def parse_condition(text: object, key: str):
    """Return ``g`` (SymPy) of a condition ``"A > B"`` (``<``, ``>=``, ``<=``): inside, ``g > 0``.

    ``A`` and ``B`` are expressions in the states ``x1, x2, ...`` (the safe parser of
    :mod:`mtnftc._base.expr`); ``>=`` and ``<=`` read as ``>`` and ``<`` (the boundary has
    measure zero, and an event locates it).

    Raises
    ------
    ScenarioError
        Naming ``key``: not one comparison, a side that does not parse, or a condition
        whose sides differ by a constant (``x1 > x1``, ``0*x1 > 0``): it never switches.
    """
    from mtnftc._base.expr import parse_expression
    from mtnftc.errors import ExpressionError

    if not isinstance(text, str) or not text.strip():
        raise ScenarioError('expected a condition such as "x1 > 0.2"', key=key)
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError:
        raise ScenarioError(f'{text!r} is not a condition such as "x1 > 0.2"', key=key) from None
    node = tree.body
    if not (isinstance(node, ast.Compare) and len(node.ops) == 1):
        raise ScenarioError(f"{text!r}: a condition is one comparison, A > B or A < B", key=key)
    op = node.ops[0]
    if not isinstance(op, (*_ABOVE, *_BELOW)):
        raise ScenarioError(f"{text!r}: the comparison must be >, >=, < or <=", key=key)
    source = text.strip()
    sides = [ast.get_source_segment(source, s) for s in (node.left, node.comparators[0])]
    names = sorted({n.id for n in ast.walk(node) if isinstance(n, ast.Name)})
    states = [name for name in names if re.fullmatch(r"x[1-9][0-9]*", name)]
    try:
        left, right = (parse_expression(side, states) for side in sides)
    except ExpressionError as exc:
        raise ScenarioError(f"{text!r}: {exc}", key=key) from None
    g = left - right if isinstance(op, _ABOVE) else right - left
    constant = _constant_value(g)
    if constant is not None:
        # A constant g never crosses zero: the region holds always or never, and at
        # g = 0 the event test fires at every step (Zeno at t = 0; a dwell time only
        # spaces the flips out).
        raise ScenarioError(
            f"{text!r} does not depend on the state (its two sides differ by the constant "
            f"{constant}): the region would hold always or never; compare a function of "
            "the states x1, x2, ... with a threshold",
            key=key,
        )
    return g


def _constant_value(g) -> str | None:
    """Return ``g``'s value if it names no state once SymPy simplifies it, else None."""
    import sympy as sp

    simple = sp.simplify(g) if g.free_symbols else g
    if simple.free_symbols:
        return None
    return f"{float(simple):g}" if simple.is_real else str(simple)


@dataclass(frozen=True)
class StateSwitching(AbstractSwitching):
    """Modes chosen by regions of the state; both engines locate the switches as events.

    Parameters
    ----------
    regions
        ``(mode, when)`` pairs in order of priority: the mode is that of the first
        region whose condition ``when`` (``"x1 > 0.2"``) holds. The last region has no
        condition (``None``): its mode holds where no other does.
    hysteresis
        ``h >= 0``: the region in force stays until its condition fails by ``h``
        (``g < -h``) or a region before it holds by ``h`` (``g > h``).
    min_dwell
        Seconds ``>= 0`` after a switch before the next may happen; a condition met
        in that time switches at its end.
    max_switches
        The run stops with status ``zeno`` (the switching chatters) at the switch after
        this many.
    """

    regions: tuple
    hysteresis: float = 0.0
    min_dwell: float = 0.0
    max_switches: int = 10_000
    conditions: tuple = field(default=(), init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        regions = self.regions
        if isinstance(regions, (str, bytes)) or not isinstance(regions, (list, tuple)):
            raise ScenarioError("expected a list of regions", key="regions")
        if not 1 <= len(regions) <= MAX_REGIONS:
            raise ScenarioError(
                f"expected 1 to {MAX_REGIONS} regions, got {len(regions)}", key="regions"
            )
        out, conditions = [], []
        for i, region in enumerate(regions):
            key = f"regions[{i}]"
            if not (isinstance(region, (list, tuple)) and len(region) == 2):
                raise ScenarioError("expected a pair (mode, condition)", key=key)
            mode, when = region
            mode = v.integer(mode, f"{key}.mode", low=1)
            last = i == len(regions) - 1
            if last and when is not None:
                raise ScenarioError(
                    "the last region has no condition: its mode holds where no other does",
                    key=f"{key}.when",
                )
            if not last:
                if when is None:
                    raise ScenarioError(
                        "only the last region may leave out its condition", key=f"{key}.when"
                    )
                conditions.append(parse_condition(when, f"{key}.when"))
            out.append((mode, when))
        object.__setattr__(self, "regions", tuple(out))
        object.__setattr__(self, "conditions", tuple(conditions))
        object.__setattr__(self, "hysteresis", v.nonnegative(self.hysteresis, "hysteresis"))
        object.__setattr__(self, "min_dwell", v.nonnegative(self.min_dwell, "min_dwell"))
        object.__setattr__(
            self,
            "max_switches",
            v.integer(self.max_switches, "max_switches", low=1, high=MAX_SWITCHES),
        )

    def segments(self, t_final: float) -> list[tuple[float, int]]:
        """Return ``[(0, 0)]``: no instant is known before the run (mode 0: the state's)."""
        return [(0.0, 0)]

    def modes_used(self) -> set[int]:  # noqa: D102
        return {mode for mode, _ in self.regions}

    def states_named(self) -> set[str]:
        """Return the state names the conditions use."""
        return {s.name for g in self.conditions for s in g.free_symbols}

    def region_of(self, g: np.ndarray) -> int:
        """Return the first region whose condition holds for the values ``g`` (no hysteresis)."""
        for r, value in enumerate(g):
            if value > 0.0:
                return r
        return len(self.conditions)

    def stay(self, g: np.ndarray, r: int) -> tuple[float, int]:
        """Return ``(e, q)``: region ``r`` stays while ``e > 0``; ``q`` is where it goes.

        ``e = min(g_r + h, min over earlier q of h - g_q)`` (the first term only if ``r``
        has a condition). At ``e <= 0`` the run switches to the earlier region ``q``
        that reached ``h``, or, where ``r``'s own condition failed, to :meth:`region_of`
        the other regions.
        """
        h = self.hysteresis
        e, q = (g[r] + h, -1) if r < len(self.conditions) else (np.inf, -1)
        for k in range(r):
            if h - g[k] < e:
                e, q = h - g[k], k
        return float(e), q

    def next_region(self, g: np.ndarray, r: int) -> int:
        """Return the region a switch from ``r`` goes to, for the values ``g``.

        The earlier region that reached the hysteresis, if one did; else the first other
        region whose condition holds; else the last (the default). The driver's
        ``next_region`` is the same rule.
        """
        _, q = self.stay(g, r)
        if q >= 0:
            return q
        for k, value in enumerate(g):
            if k != r and value > 0.0:
                return k
        return len(self.regions) - 1
