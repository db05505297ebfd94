"""``python -m vsd``: the ``vsd`` command line (vsd/cli/main.py)."""

import sys

from vsd.cli.main import main

if __name__ == "__main__":
    sys.exit(main())
