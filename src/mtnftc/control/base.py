"""The controller interface: what every controller kind says of itself.

The closed loop, the engines, the scenario file and the studies ask a controller these
questions instead of testing its type (docs/architecture.md, "Where to add"). A kind is
one class (:mod:`.backstepping`, :mod:`.ppc`, :mod:`.pid`) registered in
:data:`mtnftc.control.kinds.KINDS`, plus its compiled law in the driver
(``simulation/engines/kernel/law.py``, chosen by its ``kind``: ``_layout.CONTROLLER_CODES``).

The scenario and the closed loop are passed in and read by attribute: this layer does
not import theirs.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, ClassVar, NamedTuple

import numpy as np

from mtnftc.errors import ScenarioError

if TYPE_CHECKING:
    from mtnftc.scenario.core import Scenario

__all__ = ["CompiledNumbers", "ControllerKind", "LawOutput", "exact_inverse"]


class LawOutput(NamedTuple):
    """One evaluation of a law: ``gamma``, the command ``v0``, its states' rates, signals."""

    gamma: Any
    v0: Any
    rates: list
    named: dict


class CompiledNumbers(NamedTuple):
    """What the compiled driver reads of a controller, by the names of its array layouts.

    ``scalars``: ``fpar`` slots (:class:`~mtnftc.simulation.engines._layout.Fpar`);
    ``steps``: columns of the per-step ``gains`` table (``Gain``), ``n`` numbers;
    ``centres``: a grid network's centres, after ``fpar``'s fixed slots; ``inner``:
    ``gains`` columns of steps 2..n (``n - 1``). Its integers (``ipar``) are
    :meth:`ControllerKind.compiled_ints`.
    """

    scalars: dict
    steps: dict
    centres: tuple = ()
    inner: dict = {}  # noqa: RUF012 - read only


class ControllerKind:
    """The questions every controller kind answers (a mixin of the kinds' dataclasses).

    Attributes
    ----------
    kind
        Its name in a scenario file (``[controller] kind``) and in ``mtnftc compare``.
    gains_key
        The ``[controller]`` key that holds one gain per state (``n`` of them), or None.
    """

    kind: ClassVar[str]
    gains_key: ClassVar[str | None] = None

    # -- its states --
    def state_names(self) -> list[str]:
        """Return the names of its own states, after the plant's ``x_1..x_n``."""
        raise NotImplementedError

    def initial_state(self, sc: Scenario) -> list[float]:
        """Return its own states at ``t = 0`` in closed loop with ``sc``'s plant."""
        return []

    def reference_orders(self) -> int:
        """Return how many derivatives of ``y_d`` its law needs (0 if none)."""
        return 0

    def adapted_parameters(self) -> int:
        """Return how many of its states are adapted estimates (none by default)."""
        return 0

    def basis_terms(self) -> int:
        """Return its approximators' nodes, summed over the steps (none by default)."""
        return 0

    def estimate_count(self) -> int:
        """Return how many of its first states are estimates (the metrics' max_betahat)."""
        return 0

    def state_decays(self) -> list[float | None]:
        """Return each state's rate ``-d`` of its linear part ``s' = -d s + ...``, or None.

        The exact zero-order-hold update of a sampled controller uses them
        (:func:`mtnftc.system.implementation.estimate_updates`); None: the state is held.
        """
        return []

    def inner_funnels(self) -> int:
        """Return how many inner funnels it keeps (``e_i / rho_i``: its named series)."""
        return 0

    def has_assumption_1(self) -> bool:
        """Return True if its theorem assumes ``q_m <= h_{i,k}`` (a line of the claims)."""
        return False

    def summary(self) -> str:
        """Return it in one line: its kind and gains."""
        raise NotImplementedError

    # -- what it knows of the faults --
    def known_phase(self, phase, healthy) -> tuple[Any, bool]:
        """Return the fault phase its law uses in ``phase``, and if it uses the locked sum.

        By default the phase in force, its sum included (a law that uses neither gets
        them unused).
        """
        return phase, True

    def uses_fault_terms(self) -> bool:
        """Return True if its law takes the ``h'`` and locked sum (8) of a segment."""
        return False

    # -- checks against the scenario --
    def check(self, sc: Scenario) -> None:
        """Check it against the scenario's plant (its number of gains by default)."""
        n = getattr(self, "n", None)
        if self.gains_key is not None and n != sc.n:
            raise ScenarioError(
                f"expected {sc.n} gains, got {n}", key=f"controller.{self.gains_key}"
            )

    def check_initial(self, sc: Scenario, y_d0: float) -> None:
        """Check it at ``t = 0`` (after the initial error is inside the funnel)."""

    def warn_assumptions(self, sc: Scenario) -> None:
        """Check the paper's assumptions that concern it (errors, or warnings)."""

    # -- its law, in NumPy (the reference engine and the signals of a result) --
    def constants(self, sc: Scenario) -> tuple:
        """Return the numbers its law needs that are fixed per scenario (none by default)."""
        return ()

    def law(self, loop, t, y, seg) -> LawOutput:
        """Evaluate the law at ``t`` on the closed-loop states ``y`` (rows) of ``loop``.

        ``loop`` is the :class:`~mtnftc.simulation.engines.closed_loop.ClosedLoop`: its
        ``n``, ``scenario``, ``constants``, ``reference(t)`` and, for a law that
        :meth:`uses_fault_terms`, ``fault_terms(t, y, seg)``.
        """
        raise NotImplementedError

    def inner_ratios(self, loop, t, y) -> np.ndarray:
        """Return its inner funnels' ratios ``e_i / rho_i`` along ``y`` (none by default)."""
        return np.empty((0, np.size(t)))

    # -- the scenario file --
    def table(self) -> dict:
        """Return its ``[controller]`` table (the inverse of :meth:`from_table`)."""
        raise NotImplementedError

    @classmethod
    def from_table(cls, tab, n: int) -> ControllerKind:
        """Build it from a ``[controller]`` table (``tab``: the file reader's checked view)."""
        raise NotImplementedError

    # -- the compiled engine --
    def compiled_numbers(self, sc: Scenario, constants: tuple) -> CompiledNumbers:
        """Return the numbers the compiled driver reads (:class:`CompiledNumbers`)."""
        raise NotImplementedError

    def compiled_ints(self) -> dict:
        """Return the ``ipar`` slots (``Ipar`` names) of its structure (none by default)."""
        return {}


def exact_inverse(d: float) -> float:
    """Return ``1 / d`` if it is exact (``d`` a power of two, ``1 / d`` normal), else 0.

    Then ``x * (1 / d)`` is ``x / d`` to the bit for every ``x``: both round the same real.
    """
    return 1.0 / d if math.frexp(d)[0] == 0.5 and 2.0**-1022 <= d <= 2.0**1022 else 0.0
