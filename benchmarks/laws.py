"""Thin wrapper: ``python benchmarks/laws.py [--json FILE]`` == ``vsd bench laws``."""

import sys

from vsd.bench.laws import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
