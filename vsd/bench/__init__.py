"""Benchmarks behind `vsd bench <name>`: each module exposes main(argv) -> int."""
