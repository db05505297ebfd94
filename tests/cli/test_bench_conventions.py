"""Benchmark conventions (issue 17): --json checked before the run, a target not met exits 1,
tables instead of raw JSON or Python dicts, and counters that cannot exceed what they count."""

from __future__ import annotations

import time

import pytest
from hypothesis import given, strategies as st

from vsd.bench import missed_pct
from vsd.cli.main import main as vsd_main
from vsd.cli.run import format_summary


@pytest.mark.parametrize("name", ["loop", "laws", "tracker", "ur", "step", "flood", "dynamixel", "wake", "record", "plant"])
def test_an_unwritable_json_path_is_refused_before_the_benchmark_runs(name, capsys):
    t0 = time.monotonic()
    assert vsd_main(["bench", name, "--json", "/nonexistent/dir/out.json"]) == 2
    assert time.monotonic() - t0 < 10.0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "/nonexistent/dir" in err[0] and err[0].startswith(f"vsd bench {name}: ")


@given(st.integers(0, 10**7), st.integers(0, 10**7))
def test_missed_pct_is_a_share_of_the_periods(missed, cycles):
    pct = missed_pct(missed, cycles)
    assert 0.0 <= pct <= 100.0
    if missed and cycles:
        assert 0.0 < pct < 100.0


def test_missed_pct_of_the_issue_example():
    # "missed 1585 (304 %)": 1585 periods missed beside 521 cycles run = 75 % of 2106 periods
    assert missed_pct(1585, 521) == pytest.approx(75.26, abs=0.01)


def test_run_summary_counts_missed_periods_against_all_periods():
    s = {"converged": False, "time_to_converge_s": None, "final_feature_error_px": 1.0, "cycles": 1921,
         "missed_deadlines": 4169, "lateness_us": {"p50": 1, "p99": 2, "max": 3}, "frames_dropped": 0, "frames": 9}
    text = format_summary(s)
    assert "missed deadlines:       4169 of 6090 periods (68.46 %)" in text


def test_laws_target_not_met_exits_1(monkeypatch, capsys):
    import vsd.bench.laws as laws

    def fake_measure(points, calls, names):  # a machine far slower than the target
        return {"matrix_shape": [8, 6], "python": "x", "numpy": "y", "ibvs_meets_target": False,
                "results": {"ibvs": {"median_us": 1e6, "p99_us": 1e6, "ratio_to_numpy_pinv": 9.0}}}

    monkeypatch.setattr(laws, "measure", fake_measure)
    assert laws.main([]) == 1
    assert "NOT met" in capsys.readouterr().out


def test_ur_tables_are_not_json():
    from vsd.bench.ur import format_daemon, format_round_trip

    rt = format_round_trip({"samples": 3, "controller_period_us": 2000.0,
                            "driver_call_to_apply": {"n": 3, "median_us": 90.0, "p99_us": 120.0, "max_us": 130.0},
                            "baseline_raw_socket_call_to_apply": {"n": 0}, "ratio_driver_vs_raw_median": 1.25})
    run = {"cycles": 7000, "missed_deadlines": 2, "missed_pct": 0.03, "robot_fault": None,
           "lateness_us": {"p50": 3.0, "p99": 40.0, "max": 90.0}, "compute_us": {"p50": 60.0}}
    dm = format_daemon({"duration_s": 15.0, "ur_emulated": run, "baseline_sim_arm": run,
                        "ratio_ur_vs_sim": {"lateness_p99": 1.0, "missed_pct": None}})
    for text in (rt, dm):
        assert "{" not in text and '"' not in text
    assert "driver call to apply" in rt and "emulated UR" in dm and "missed pct -" in dm
