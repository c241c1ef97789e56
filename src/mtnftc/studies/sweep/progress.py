"""Progress of a sweep: a Rich progress bar on a terminal, and records on the ``mtnftc`` logger.

On a terminal (or ``live=True``) a `Rich <https://rich.readthedocs.io>`_ progress bar is
drawn on stderr: variants done of the total, the session's rate and the time left. Rich
is imported only then, so ``mtnftc --help`` and library use never load it. Otherwise the
same as one plain line (:meth:`Progress.line`) is logged every :data:`LOG_EVERY` seconds
and at the end; the CLI sends those records to stderr when stderr is not a terminal.
Either way stdout is left alone (``mtnftc sweep --json`` prints only its summary there).
"""

from __future__ import annotations

import logging
import sys
import time

__all__ = ["LOG_EVERY", "Progress", "logger"]

logger = logging.getLogger("mtnftc.sweep")
LOG_EVERY = 10.0  # seconds between progress records on the logger


def _duration(seconds: float) -> str:
    if seconds != seconds or seconds == float("inf"):
        return "?"
    seconds = round(seconds)
    hours, rest = divmod(seconds, 3600)
    return f"{hours}h{rest // 60:02d}m" if hours else f"{rest // 60}m{rest % 60:02d}s"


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
        self.live = sys.stderr.isatty() if live is None else live
        self.started = self.last_log = time.monotonic()
        self._bar = _rich_bar(console, total, done) if self.live else None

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
            f"ETA {_duration(self.eta)}"
        )

    def update(self, count: int) -> None:
        """Add ``count`` finished variants."""
        self.done += count
        if self._bar is not None:
            bar, task = self._bar
            bar.update(task, completed=self.done, rate=f"{self.rate:.1f}", eta=_duration(self.eta))
        elif self.live:
            sys.stderr.write("\r\x1b[2K" + self.line())
            sys.stderr.flush()
        now = time.monotonic()
        if now - self.last_log >= LOG_EVERY or self.done == self.total:
            self.last_log = now
            logger.info("sweep: %s", self.line())

    def close(self) -> None:
        """End the live bar or line."""
        if self._bar is not None:
            self._bar[0].stop()
            self._bar = None
        elif self.live:
            sys.stderr.write("\n")
            sys.stderr.flush()
