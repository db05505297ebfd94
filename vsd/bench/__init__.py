"""Benchmarks behind ``vsd bench <name>``: each module exposes main(argv) -> int.

Conventions (vsd/cli/bench.py checks ``--json FILE`` before the run starts): a table on stdout,
``--json FILE`` with the same numbers, exit 0 when every target is met (or the benchmark has
none), 1 when one is not, 2 for a usage error.
"""


def missed_pct(missed: int, cycles: int) -> float:
    """Missed deadlines as a percentage of the control periods (<= 100).

    The loop skips the periods an overrun passed (no command in them), so the periods are the
    cycles run plus the periods missed; ``missed / cycles`` read 304 % after long stalls."""
    periods = cycles + missed
    return round(100.0 * missed / periods, 4) if periods > 0 else 0.0
