"""vsd bench tracking: its table, JSON and targets on a short run; usage errors exit 2."""

import json

import pytest

from vsd.bench import tracking


def test_short_run_reports_the_scenario_and_its_targets(tmp_path, capsys):
    out = tmp_path / "t.json"
    rc = tracking.main(["--only", "arm conveyor 0.1", "--duration", "1.5", "--steady-from", "1",
                        "--variants", "lowpass,kalman", "--json", str(out)])
    doc = json.loads(out.read_text())
    assert [(r["scenario"], r["variant"]) for r in doc["runs"]] == [("arm conveyor 0.1 m/s", "lowpass"),
                                                                     ("arm conveyor 0.1 m/s", "kalman")]
    names = [t["target"] for t in doc["targets"]]
    assert any("0.5 x lowpass" in n for n in names) and any("1 px RMS" in n for n in names)
    assert rc == (0 if all(t["met"] for t in doc["targets"]) else 1)
    assert "arm conveyor 0.1 m/s" in capsys.readouterr().out


@pytest.mark.parametrize("argv", [["--variants", "psychic"], ["--duration", "0"],
                                  ["--steady-from", "20"], ["--lock-px", "0"]])
def test_usage_errors_exit_2(argv, capsys):
    assert tracking.main(argv) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
