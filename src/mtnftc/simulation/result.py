"""The result of one simulation: named series, integrator statistics, status, metrics."""

from __future__ import annotations

import json
from collections.abc import Iterator
from functools import cached_property
from pathlib import Path
from typing import BinaryIO

import numpy as np

from mtnftc._base.files import json_plain
from mtnftc.scenario.core import Scenario
from mtnftc.simulation.engines._trajectory import Trajectory
from mtnftc.simulation.engines.closed_loop import ClosedLoop

CSV_CHUNK = 10_000  # rows formatted and written at a time

__all__ = ["SimulationResult"]


class SimulationResult:
    """A closed-loop run.

    Series are sampled on the output grid plus both sides of every breakpoint
    (so a time appears twice where a signal jumps). ``result["gamma"]`` returns
    one series; :attr:`names` lists them in CSV order.

    Attributes
    ----------
    t : numpy.ndarray
        Output times.
    status : str
        ``completed``, ``funnel_violated``, ``diverged``, ``solver_failed`` or ``interrupted``.
    message : str
        Why the run ended.
    stop_time : float
        Where the run stopped: ``t_end``, or for a run that did not complete the time its
        message names (a failure between output points stops after the last of them).
    metrics : dict
        See :func:`mtnftc.simulation.metrics.compute_metrics` (computed when first read).
    """

    def __init__(self, scenario: Scenario, loop: ClosedLoop, traj: Trajectory):
        self.scenario = scenario
        self._loop = loop
        self.status, self.message = traj.status, traj.message
        self.event = traj.event
        self.engine = traj.engine
        self.n_steps, self.n_rejected, self.n_rhs = traj.n_steps, traj.n_rejected, traj.n_rhs
        self._pieces = [pc for pc in traj.pieces if pc.t.size]
        self.t = np.concatenate([pc.t for pc in self._pieces])
        self.t_end = float(self.t[-1])
        self.stop_time = self.t_end
        if self.status != "completed":
            # what the signals were at the last output point, for the report
            last = self._pieces[-1]
            values = loop.signals(last.t[-1:], last.y[:, -1:], last.segment)
            self.stop_time = float(traj.event.get("time", self.t_end))
            self.event = {
                **traj.event,
                "time": self.stop_time,
                "values": {k: float(x[-1]) for k, x in values.items()},
                "values_time": self.t_end,
            }
        self.step_t = np.asarray(traj.step_t, dtype=float)
        steps = traj.step_y
        x1 = steps[:, 0] if isinstance(steps, np.ndarray) else [y[0] for y in steps]
        self._step_x1 = np.asarray(x1, dtype=float)
        self._step_states = steps  # every state at the steps (step_series, on first use)
        # inner funnels (the PPC's) are checked at the steps too (the states, as columns)
        self._step_y = None
        if scenario.controller.inner_funnels() and len(steps):
            self._step_y = np.asarray(steps, dtype=float).T[: scenario.n]
        self._folded, self._held = traj.metrics, traj.held

    @cached_property
    def metrics(self) -> dict:
        """The run's metrics (:func:`~.metrics.compute_metrics`), made on first use."""
        from mtnftc.simulation.metrics import compute_metrics

        return compute_metrics(self, self._folded, self._held)

    @cached_property
    def _series(self) -> dict[str, np.ndarray]:
        # The named series, computed on first use (a compiled run's metrics need none).
        loop = self._loop
        pieces = [loop.signals(pc.t, pc.y, pc.segment) for pc in self._pieces]
        return {k: np.concatenate([pc[k] for pc in pieces]) for k in pieces[0]}

    def tracking_signals(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return ``y``, ``y_d`` and ``gamma = y - y_d`` without computing every series."""
        if "_series" in self.__dict__:
            return self["y"], self["y_d"], self["gamma"]
        y = np.concatenate([pc.y[0] for pc in self._pieces])
        y_d = self.scenario.reference.evaluate(self.t)
        return y, y_d, y - y_d

    @cached_property
    def step_margin(self) -> np.ndarray:
        """The funnel margin at every accepted integrator step."""
        sc, t = self.scenario, self.step_t
        if not t.size:
            return np.empty(0)
        with np.errstate(all="ignore"):
            return sc.funnel.margin(self._step_x1 - sc.reference.evaluate(t), t)

    def step_series(self) -> dict[str, np.ndarray]:
        """Return every named series at the accepted integrator steps (:attr:`step_t`).

        Each step is evaluated on the smooth piece of the output that holds its time (a
        step on a breakpoint on the piece that starts there); the same names as
        :attr:`names`.
        """
        t = self.step_t
        if not t.size:
            return {name: np.empty(0) for name in self.names}
        y = np.asarray(self._step_states, dtype=float).reshape(t.size, -1).T
        starts = np.array([pc.t[0] for pc in self._pieces])
        owner = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(self._pieces) - 1)
        out = {name: np.empty(t.size) for name in self.names}
        for k in np.unique(owner).tolist():
            rows = owner == k
            with np.errstate(all="ignore"):
                values = self._loop.signals(t[rows], y[:, rows], self._pieces[k].segment)
            for name in out:
                out[name][rows] = values[name]
        return out

    @cached_property
    def step_inner(self) -> np.ndarray:
        """The PPC's inner ratios ``e_i / rho_i`` (steps 2..n, rows) at every accepted step.

        No rows for the other controllers (:meth:`ClosedLoop.inner_ratios`).
        """
        y = self._step_y
        if y is None:
            y = np.empty((self.scenario.n, self.step_t.size))
        return self._loop.inner_ratios(self.step_t, y)

    @property
    def names(self) -> list[str]:
        """The series names, in CSV column order (``t`` excluded)."""
        return list(self._series)

    @property
    def labels(self) -> dict[str, str]:
        """Every series' label for tables: its name, and the plant's names and units.

        ``x1`` of a plant with ``names = ["position", ...]``, ``units = ["m", ...]`` is
        ``"x1: position [m]"``; ``u1`` and ``v1`` (the command and the output of actuator 1)
        take the input's name and unit, ``y``, ``y_d`` and ``gamma`` the unit of ``x1``.
        Without names or units a label is the series' name.
        The series and the CSV columns keep the names (:attr:`names`).
        """
        pl = self.scenario.plant
        out = {name: name for name in self.names}
        own = {f"x{i}": (pl.names, pl.state_name(i), pl.state_unit(i)) for i in range(1, pl.n + 1)}
        for j in range(1, pl.p + 1):
            entry = (pl.input_names, pl.input_name(j), pl.input_unit(j))
            own[f"u{j}"] = own[f"v{j}"] = entry
        for name in ("y", "y_d", "gamma"):  # in the output's unit, x1's
            own[name] = ((), name, pl.state_unit(1))
        for name, (named, label, unit) in own.items():
            if name in out:
                text = f"{name}: {label}" if named else name
                out[name] = f"{text} [{unit}]" if unit else text
        return out

    def __getitem__(self, name: str) -> np.ndarray:
        if name == "t":
            return self.t
        try:
            return self._series[name]
        except KeyError:
            raise KeyError(f"no series {name!r}; available: t, {', '.join(self.names)}") from None

    def __iter__(self) -> Iterator[str]:
        return iter(["t", *self.names])

    @property
    def success(self) -> bool:
        """True if the run reached t_final inside the funnel."""
        return self.status == "completed"

    def to_csv(self, path: str | Path) -> Path:
        """Write every series as CSV (atomically, streamed in chunks) and return the path."""
        from mtnftc._base.files import atomic_write_bytes

        return atomic_write_bytes(Path(path), lambda fh: write_csv(self, fh))

    def metrics_json(self) -> str:
        """Return the metrics as JSON text (non-finite numbers become ``null``)."""
        return json.dumps(json_plain(self.metrics), indent=2, allow_nan=False) + "\n"

    def claims(self) -> list[tuple[str, bool, str]]:
        """Return the paper's claims checked on this run (see :func:`~.metrics.claims`)."""
        from mtnftc.simulation.metrics import claims

        return claims(self)

    def to_pandas(self, labelled: bool = False):
        """Return every series as a :class:`pandas.DataFrame` indexed by ``t`` (needs pandas).

        One column per series, in CSV order; a breakpoint's time appears twice. The columns
        are the series' names (``x1``, ``u1``), as in the CSV; ``labelled=True`` names them
        by :attr:`labels` (``"x1: position [m]"``) instead.
        """
        from mtnftc.simulation._frames import result_to_pandas

        frame = result_to_pandas(self)
        return frame.rename(columns=self.labels) if labelled else frame

    def to_xarray(self):
        """Return every series as an :class:`xarray.Dataset` over ``t`` (needs xarray)."""
        from mtnftc.simulation._frames import result_to_xarray

        return result_to_xarray(self)

    def _repr_html_(self) -> str:
        from mtnftc.simulation import interactive
        from mtnftc.simulation._frames import result_html

        text = result_html(self)
        if interactive.NOTEBOOK_FIGURES and interactive.bokeh_available():
            text += interactive.notebook_html(self)  # zoomable, hoverable (docs/interactive.md)
        return text

    def plot(self, which: str | None = None, **kwargs):
        """Plot the paper's figure set (see :func:`mtnftc.simulation.plotting.plot_result`)."""
        from mtnftc.simulation.plotting import plot_result

        return plot_result(self, which=which, **kwargs)

    def __repr__(self) -> str:
        return (
            f"SimulationResult({self.scenario.name!r}, status={self.status!r}, "
            f"t_end={self.t_end:g}, n_steps={self.n_steps})"
        )


def write_csv(result: SimulationResult, fh: BinaryIO) -> None:
    """Write every series of ``result`` as CSV to the binary file ``fh``, in chunks of rows.

    ``%.10g`` numbers, never more than :data:`CSV_CHUNK` formatted rows in memory; the
    one CSV writer of mtnftc (:meth:`SimulationResult.to_csv` calls it too).
    """
    cols = ["t", *result.names]
    series = [result[c] for c in cols]
    fh.write((",".join(cols) + "\n").encode("ascii"))
    row = ",".join(["%.10g"] * len(cols))
    for start in range(0, result.t.size, CSV_CHUNK):
        block = np.column_stack([s[start : start + CSV_CHUNK] for s in series]).tolist()
        fh.write(("\n".join([row % tuple(r) for r in block]) + "\n").encode("ascii"))
