"""``vsd bench record``'s judgement (no daemon run): the plan's per-variant durations, the halves
of the ``none`` run as the run-to-run noise of lateness p99, the SIGKILL loss target."""

from vsd.bench.record import QUIET_PLAN, checks, lateness_summary, parse_plan


def _run(missed_pct, p99, halves_p99=None, lost_s=None):
    r = {"missed_pct": missed_pct, "lateness_us": {"p50": 10.0, "p99": p99, "max": 500.0}}
    if halves_p99 is not None:
        r["halves"] = [{"missed_pct": missed_pct, "lateness_us": {"p99": h}} for h in halves_p99]
    if lost_s is not None:
        r["sigkill"] = {"lost_s": lost_s}
    return r


def test_the_quiet_plan_and_per_variant_durations():
    assert parse_plan(QUIET_PLAN, 60.0) == [("none", 600.0), ("jpeg+view", 600.0), ("raw", 30.0)]
    assert parse_plan("none,jpeg:5", 7.0) == [("none", 7.0), ("jpeg", 5.0)]
    assert parse_plan("nope:5", 7.0) is None
    assert parse_plan("none:abc", 7.0) is None


def test_halves_of_the_baseline_are_the_p99_noise():
    res = {"none": _run(0.10, 100.0, halves_p99=(95.0, 105.0)),
           "jpeg+view": _run(0.12, 108.0, lost_s=1.2),
           "raw": _run(0.30, 130.0)}
    c = checks(res)
    assert c["jpeg+view"]["p99_noise_us"] == 10.0 and c["jpeg+view"]["p99_change_us"] == 8.0
    assert c["jpeg+view"]["p99_met"] and c["jpeg+view"]["missed_met"] and c["jpeg+view"]["kill_met"]
    assert c["jpeg+view"]["met"]
    assert not c["raw"]["missed_met"] and not c["raw"]["p99_met"] and not c["raw"]["met"]  # +0.2 pp, +30 us
    late_kill = checks({"none": res["none"], "jpeg": _run(0.1, 100.0, lost_s=2.5)})["jpeg"]
    assert late_kill["kill_met"] is False and not late_kill["met"]


def test_lateness_summary_of_a_stretch():
    s = lateness_summary([1000 * k for k in range(1, 101)], missed=1)
    assert s["cycles"] == 100 and abs(s["missed_pct"] - 100.0 / 101) < 1e-12
    assert s["lateness_us"]["max"] == 100.0 and 98.0 <= s["lateness_us"]["p99"] <= 100.0
