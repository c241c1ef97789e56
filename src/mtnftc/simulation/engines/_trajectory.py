"""What an engine hands back: the raw closed-loop trajectory and how the run ended."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mtnftc.simulation.engines.closed_loop import Segment

__all__ = ["STATUSES", "Piece", "Trajectory"]

STATUSES = ("completed", "funnel_violated", "diverged", "solver_failed", "interrupted", "zeno")


@dataclass
class Piece:
    """The output of one segment: output-grid times (segment ends included) and states."""

    segment: Segment
    t: np.ndarray
    y: np.ndarray  # (dim, len(t))


@dataclass
class Trajectory:
    """A raw run: pieces on the output grid, the integrator's accepted steps, the end."""

    pieces: list[Piece] = field(default_factory=list)
    step_t: list[float] = field(default_factory=list)
    step_y: list[np.ndarray] = field(default_factory=list)
    step_segment: list[int] = field(default_factory=list)
    status: str = "completed"
    message: str = "the run reached t_final"
    t_end: float = 0.0
    event: dict = field(default_factory=dict)
    n_steps: int = 0
    n_rejected: int = 0
    n_rhs: int = 0
    engine: str = ""
    metrics: np.ndarray | None = None  # the driver's metrics (compiled engine)
    # A sampled run's held commands folded at its samples (reference engine; the driver
    # folds its own into ``metrics``): ``kernel.metrics.fold_sample``.
    held: np.ndarray | None = None

    def stop(self, status: str, message: str, **event) -> None:
        """Record how the run ended."""
        assert status in STATUSES  # programming error, not user input
        self.status, self.message = status, message
        self.event = dict(event)
