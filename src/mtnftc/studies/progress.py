"""A study's progress line: live on a terminal, a record at least every 10 s elsewhere.

A long study (``sweep``, ``tune``, ``falsify``, ``compare``) says what it has done in one line of
text, :meth:`ProgressLine.update`, whenever that changes (a generation, a run ended).
On a terminal (or ``live=True``) the line is redrawn on stderr with the elapsed time
every :data:`REDRAW` seconds; otherwise each update is one record on the study's logger
(``mtnftc.tune``...), and a thread repeats the latest line with the elapsed time when
:data:`LOG_EVERY` seconds passed without one, so that a long step (a generation of a
slow scenario, the pid baseline's tuning) never looks stalled in a log or a CI job. The
command line sends those records to stderr when stderr is not a terminal. Stdout is left
alone either way (``--json`` prints only its summary there).
"""

from __future__ import annotations

import logging
import sys
import threading
import time

__all__ = ["LOG_EVERY", "REDRAW", "ProgressLine", "duration"]

LOG_EVERY = 10.0  # seconds between records off a terminal, at the most
REDRAW = 0.2  # seconds between redraws of the live line


def duration(seconds: float) -> str:
    """Return ``seconds`` for reading: ``0m42s``, ``3m07s``, ``1h02m`` (``?`` if unknown)."""
    if seconds != seconds or seconds == float("inf"):
        return "?"
    seconds = round(seconds)
    hours, rest = divmod(seconds, 3600)
    return f"{hours}h{rest // 60:02d}m" if hours else f"{rest // 60}m{rest % 60:02d}s"


class ProgressLine:
    """One line of a study's progress (see the module); a context manager.

    Parameters
    ----------
    logger
        The study's logger (``mtnftc.tune``): off a terminal, its records carry the line.
    label
        What runs (``tune``): the records read ``LABEL: TEXT (ELAPSED)``.
    live
        Redraw the line on stderr (default: when stderr is a terminal).
    every
        Seconds without a record after which the latest line is logged again.
    clock
        End the line with the elapsed time (a sweep's line says its rate and ETA instead).
    """

    def __init__(
        self,
        logger: str,
        label: str,
        live: bool | None = None,
        every: float = LOG_EVERY,
        clock: bool = True,
    ):
        self.logger = logging.getLogger(logger)
        self.label, self.every, self.clock = label, every, clock
        self.live = sys.stderr.isatty() if live is None else live
        self.text = ""
        self.started = self.last_log = time.monotonic()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def elapsed(self) -> float:
        """Seconds since the start."""
        return time.monotonic() - self.started

    def line(self) -> str:
        """Return the line: the label, the latest text and the elapsed time."""
        text = f": {self.text}" if self.text else ""
        if not self.clock:
            return self.label + text
        return f"{self.label}{text} ({duration(self.elapsed)})"

    def shown(self) -> bool:
        """Return whether anyone sees the line (a terminal, or a listener of the logger)."""
        return self.live or self.logger.isEnabledFor(logging.INFO)

    def start(self) -> ProgressLine:
        """Start the thread that redraws (live) or repeats (off a terminal) the line."""
        if self._thread is None and self.shown():
            self._thread = threading.Thread(target=self._run, name="mtnftc-progress", daemon=True)
            self._thread.start()
        return self

    def update(self, text: str, *, log: bool = True) -> None:
        """Set the line's text; log it now unless ``log`` is false (the thread will)."""
        with self._lock:
            self.text = text
            if self.live:
                self._draw()
            if log:
                self._log(time.monotonic())

    def tick(self, now: float | None = None) -> None:
        """Redraw the live line; off a terminal, log it if ``every`` s passed without a record."""
        now = time.monotonic() if now is None else now
        with self._lock:
            if self.live:
                self._draw()
            if now - self.last_log >= self.every:
                self._log(now)

    def close(self) -> None:
        """Stop the thread and end the live line."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        if self.live:
            sys.stderr.write("\n")
            sys.stderr.flush()
            self.live = False

    def __enter__(self) -> ProgressLine:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def _run(self) -> None:
        while not self._stop.wait(REDRAW if self.live else min(self.every, 1.0)):
            self.tick()

    def _draw(self) -> None:
        sys.stderr.write("\r\x1b[2K" + self.line())
        sys.stderr.flush()

    def _log(self, now: float) -> None:
        self.last_log = now
        self.logger.info("%s", self.line())
