"""Thin wrapper: ``python benchmarks/flood.py ...`` == ``vsd bench flood ...``."""
import sys

from vsd.bench.flood import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
