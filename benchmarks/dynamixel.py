"""Thin wrapper: ``python benchmarks/dynamixel.py ...`` == ``vsd bench dynamixel ...``."""
import sys

from vsd.bench.dynamixel import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
