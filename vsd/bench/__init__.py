"""Benchmarks behind ``vsd bench <name>``: each module exposes main(argv) -> int.

Conventions (vsd/cli/bench.py checks ``--json FILE`` before the run starts): a table on stdout,
``--json FILE`` with the same numbers, exit 0 when every target is met (or the benchmark has
none), 1 when one is not, 2 for a usage error.
"""


def missed_pct(missed: int, cycles: int) -> float:
    """Missed deadlines as a percentage of the control periods (<= 100).

    The loop skips the periods an overrun passed (no command in them), so the periods are the
    cycles run plus the periods missed; ``missed / cycles`` read 304 % after long stalls.  Not
    rounded: a few missed periods among millions must not read 0 (the tables format it)."""
    periods = cycles + missed
    return 100.0 * missed / periods if periods > 0 else 0.0


def parse_variants(bench: str, text: str, known, duration_s: float) -> list[str] | None:
    """The ``--variants`` list of ``vsd bench <bench>`` (comma-separated names of ``known``), or
    None after printing the one-line usage error (exit 2) for an unknown name or a duration <= 0."""
    import sys

    names = [n.strip() for n in text.split(",") if n.strip()]
    bad = [n for n in names if n not in known]
    if bad or not names:
        print(f"vsd bench {bench}: unknown variant {bad[0] if bad else ''!r} (known: {', '.join(known)})",
              file=sys.stderr)
        return None
    if not duration_s > 0:
        print(f"vsd bench {bench}: --duration must be > 0", file=sys.stderr)
        return None
    return names
