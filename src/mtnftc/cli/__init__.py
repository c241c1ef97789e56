"""The ``mtnftc`` command line: a thin layer over the library, one module per command group.

Every command loads and checks its scenario (and output folder) before it writes
anything; bad input ends with one line ``mtnftc: error: <message>`` on stderr and
exit status 2. A run folder that cannot be written once the run is done (disk full,
permission denied...) ends with one line naming the file and the reason, e.g.
``mtnftc: error: cannot write runs/x/metrics.json: No space left on device``, and exit
status 6; the folder is then left as it was. See :data:`EPILOG` for the exit statuses.

The top layer: it may import the public modules of every layer below (no private one,
tests/test_architecture.py).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from mtnftc.cli import engine, explore, export, report, runs, studies  # noqa: F401 - commands
from mtnftc.cli._app import (
    EPILOG,
    EXIT_STATUS,
    cli,
    exit_status,
    folder_name,
)

__all__ = ["EPILOG", "EXIT_STATUS", "cli", "exit_status", "folder_name", "main"]


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line with ``argv`` (default: ``sys.argv[1:]``); return the exit status."""
    return cli.main(argv, prog_name="mtnftc", standalone_mode=False)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
