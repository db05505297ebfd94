"""Thin wrapper: ``python benchmarks/step.py ...`` == ``vsd bench step ...``."""
import sys

from vsd.bench.step import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
