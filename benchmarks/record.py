"""Thin wrapper: ``python benchmarks/record.py ...`` == ``vsd bench record ...``."""
import sys

from vsd.bench.record import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
