"""Progress of a sweep: a live line on a terminal, and records on the ``mtnftc`` logger."""

from __future__ import annotations

import logging
import sys
import time

__all__ = ["Progress", "logger"]

logger = logging.getLogger("mtnftc.sweep")
LOG_EVERY = 10.0  # seconds between progress records on the logger


def _duration(seconds: float) -> str:
    if seconds != seconds or seconds == float("inf"):
        return "?"
    seconds = round(seconds)
    hours, rest = divmod(seconds, 3600)
    return f"{hours}h{rest // 60:02d}m" if hours else f"{rest // 60}m{rest % 60:02d}s"


class Progress:
    """Count finished variants; show done/total, rate and ETA.

    Parameters
    ----------
    total
        Variants in the sweep.
    done
        Variants already finished (a resumed sweep).
    live
        Draw a live line on stderr (default: when stderr is a terminal).
    """

    def __init__(self, total: int, done: int = 0, live: bool | None = None):
        self.total, self.done, self.start_done = total, done, done
        self.live = sys.stderr.isatty() if live is None else live
        self.started = self.last_log = time.monotonic()

    @property
    def elapsed(self) -> float:
        """Seconds since the start."""
        return time.monotonic() - self.started

    @property
    def rate(self) -> float:
        """Variants per second run by this session."""
        ran = self.done - self.start_done
        return ran / self.elapsed if self.elapsed > 0 and ran else 0.0

    def line(self) -> str:
        """Return the progress as one line."""
        rate = self.rate
        eta = (self.total - self.done) / rate if rate else float("nan")
        share = 100.0 * self.done / self.total if self.total else 100.0
        return (
            f"{self.done}/{self.total} variants ({share:.1f} %), {rate:.1f} variants/s, "
            f"ETA {_duration(eta)}"
        )

    def update(self, count: int) -> None:
        """Add ``count`` finished variants."""
        self.done += count
        if self.live:
            sys.stderr.write("\r\x1b[2K" + self.line())
            sys.stderr.flush()
        now = time.monotonic()
        if now - self.last_log >= LOG_EVERY or self.done == self.total:
            self.last_log = now
            logger.info("sweep: %s", self.line())

    def close(self) -> None:
        """End the live line."""
        if self.live:
            sys.stderr.write("\n")
            sys.stderr.flush()
