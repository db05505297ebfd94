"""Thin wrapper: ``python benchmarks/ur.py ...`` == ``vsd bench ur ...``."""
import sys

from vsd.bench.ur import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
