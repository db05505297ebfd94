"""Usage errors are one line on stderr and exit 2, found before any work starts (issue 17:
tracebacks for bad --plot/--json paths, a --summary-json failure after the whole run with the
hardware exit code, and options accepted without a word)."""

from __future__ import annotations

import time

import pytest

from vsd.cli.main import main as vsd_main


def one_line_usage_error(argv, capsys, within_s: float = 20.0) -> str:
    t0 = time.monotonic()
    rc = vsd_main(argv)
    elapsed = time.monotonic() - t0
    err = [x for x in capsys.readouterr().err.splitlines() if x.strip()]
    assert rc == 2, err
    assert len(err) == 1 and "Traceback" not in err[0], err
    assert elapsed < within_s  # refused up front, not after the work
    return err[0]


@pytest.mark.parametrize("extra, expected", [
    (["--plot", "out.xyz"], "unsupported file type '.xyz'"),
    (["--plot", "out"], "no file extension"),
    (["--plot", "/nonexistent/dir/x.png"], "the folder /nonexistent/dir does not exist"),
    (["--json", "/nonexistent/x.json"], "the folder /nonexistent does not exist"),
    (["--tracker", "esm"], "--tracker esm needs --render"),
])
def test_sim_refuses_before_simulating(extra, expected, capsys):
    line = one_line_usage_error(["sim", "--law", "ibvs", "--case", "general", *extra], capsys, within_s=10.0)
    assert expected in line


def test_sim_plot_directory_is_refused(tmp_path, capsys):
    assert "is a directory" in one_line_usage_error(
        ["sim", "--law", "ibvs", "--case", "general", "--plot", str(tmp_path)], capsys)


@pytest.mark.parametrize("argv, expected", [
    (["run", "--duration", "-1"], "--duration must be a positive number of seconds"),
    (["run", "--duration", "0"], "--duration must be a positive number of seconds"),
    (["run", "--duration", "nan"], "--duration must be a positive number of seconds"),
    (["run", "--duration", "1", "--summary-json", "/nonexistent/x.json"], "the folder /nonexistent does not exist"),
])
def test_run_refuses_before_starting(argv, expected, capsys):
    assert expected in one_line_usage_error(argv, capsys)


def test_sim_writes_a_good_plot_name_and_json(tmp_path, capsys):
    out, js = tmp_path / "run.png", tmp_path / "run.json"
    assert vsd_main(["sim", "--law", "ibvs", "--case", "general", "--plot", str(out), "--json", str(js)]) == 0
    assert out.stat().st_size > 0 and js.stat().st_size > 0
    assert "plotting 1 run to" in capsys.readouterr().err


@pytest.mark.parametrize("content", [None, "{ mode: "])
def test_a_missing_or_broken_zenoh_config_file_is_one_line_without_a_rust_path(content, tmp_path, capsys):
    path = tmp_path / "zenoh.json5"
    if content is not None:
        path.write_text(content)
    line = one_line_usage_error(["run", "--duration", "1", "--set", f"zenoh.config_file='{path}'"], capsys)
    assert "zenoh.config_file" in line and ".rs:" not in line and " at /" not in line
