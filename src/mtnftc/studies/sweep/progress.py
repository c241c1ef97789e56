"""Progress of a sweep: a Rich progress bar on a terminal, and records on the ``mtnftc`` logger.

On a terminal (or ``live=True``) a `Rich <https://rich.readthedocs.io>`_ progress bar is
drawn on stderr: variants done of the total, the session's rate and the time left. Rich
is imported only then, so ``mtnftc --help`` and library use never load it. Otherwise the
same as one plain line (:meth:`Progress.line`) is logged every :data:`LOG_EVERY` seconds,
also while a long chunk runs, and at the end (by
:class:`~mtnftc.studies.progress.ProgressLine`, as tune, falsify and compare do); the
CLI sends those records to stderr when stderr is not a terminal. Either way stdout is
left alone (``mtnftc sweep --json`` prints only its summary there).
"""

from __future__ import annotations

import logging
import time

from mtnftc.studies.progress import LOG_EVERY, ProgressLine, duration

__all__ = ["LOG_EVERY", "Progress", "logger"]

logger = logging.getLogger("mtnftc.sweep")


def _rich_bar(console, total: int, done: int):
    """Return a started Rich progress bar and its task id (``None`` without Rich)."""
    try:
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, TextColumn
        from rich.progress import Progress as RichProgress
    except ImportError:  # the plain live line instead
        return None
    bar = RichProgress(
        TextColumn("sweep"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("variants, {task.fields[rate]} variants/s, ETA {task.fields[eta]}"),
        console=console if console is not None else Console(stderr=True),
        refresh_per_second=4,
    )
    task = bar.add_task("sweep", total=total, completed=done, rate="-", eta="?")
    bar.start()
    return bar, task


class Progress:
    """Count finished variants; show done/total, rate and ETA.

    Parameters
    ----------
    total
        Variants in the sweep.
    done
        Variants already finished (a resumed sweep).
    live
        Draw a live progress bar on stderr (default: when stderr is a terminal).
    console
        The ``rich.console.Console`` to draw on (default: one on stderr).
    """

    def __init__(self, total: int, done: int = 0, live: bool | None = None, console=None):
        self.total, self.done, self.start_done = total, done, done
        self.started = time.monotonic()
        self._plain = ProgressLine("mtnftc.sweep", "sweep", live, clock=False)
        self.live = self._plain.live
        self._bar = _rich_bar(console, total, done) if self.live else None
        if self._bar is not None:
            self._plain.live = False  # the bar draws; the line only logs, if anyone listens
        self._plain.start()

    @property
    def elapsed(self) -> float:
        """Seconds since the start."""
        return time.monotonic() - self.started

    @property
    def rate(self) -> float:
        """Variants per second run by this session."""
        ran = self.done - self.start_done
        return ran / self.elapsed if self.elapsed > 0 and ran else 0.0

    @property
    def eta(self) -> float:
        """Seconds left at the session's rate (NaN before the first chunk)."""
        rate = self.rate
        return (self.total - self.done) / rate if rate else float("nan")

    def line(self) -> str:
        """Return the progress as one line."""
        share = 100.0 * self.done / self.total if self.total else 100.0
        return (
            f"{self.done}/{self.total} variants ({share:.1f} %), {self.rate:.1f} variants/s, "
            f"ETA {duration(self.eta)}"
        )

    def update(self, count: int) -> None:
        """Add ``count`` finished variants."""
        self.done += count
        if self._bar is not None:
            bar, task = self._bar
            bar.update(task, completed=self.done, rate=f"{self.rate:.1f}", eta=duration(self.eta))
        # a record now at the end, else from the line's thread every LOG_EVERY seconds
        self._plain.update(self.line(), log=self.done == self.total)

    def close(self) -> None:
        """End the live bar or line."""
        if self._bar is not None:
            self._bar[0].stop()
            self._bar = None
        self._plain.close()
