"""Thin wrapper: ``python benchmarks/tracker.py [--json FILE]`` == ``vsd bench tracker``."""

import sys

from vsd.bench.tracker import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
