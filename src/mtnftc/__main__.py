"""``python -m mtnftc``: the command-line interface, as the ``mtnftc`` command."""

import sys

from mtnftc.cli import main

if __name__ == "__main__":
    sys.exit(main())
