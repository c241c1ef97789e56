"""``python -m mtnftc.cli``: the command line, as the ``mtnftc`` command."""

import sys

from mtnftc.cli import main

sys.exit(main())
