"""Thin wrapper: ``python benchmarks/loop.py ...`` == ``vsd bench loop ...``."""
import sys

from vsd.bench.loop import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
