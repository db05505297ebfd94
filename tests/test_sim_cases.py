"""Case files (format, one-line errors naming the key) and the `vsd sim` command."""

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest

from vsd.cli import sim as sim_cli
from vsd.errors import ConfigError
from vsd.sim.cases import builtin_case, load_case_file, parse_case

REPO = Path(__file__).resolve().parents[1]
CASES = REPO / "configs" / "cases"


def run_cli(argv):
    import argparse

    parser = argparse.ArgumentParser(prog="vsd")
    sim_cli.add_parser(parser.add_subparsers())
    args = parser.parse_args(["sim", *argv])
    return args.func(args)


def base_table():
    with open(CASES / "course-general.toml", "rb") as f:
        return tomllib.load(f)


def test_example_case_files_load_and_match_the_builtin_case():
    g = load_case_file(CASES / "course-general.toml")
    b = builtin_case("general")
    assert np.allclose(g.w_T_c0, b.w_T_c0, atol=1e-12)
    assert np.allclose(g.desired_uv, b.desired_uv)
    assert (g.gain, g.dt, g.max_iterations) == (b.gain, b.dt, b.max_iterations)
    for path in sorted(CASES.glob("*.toml")):
        load_case_file(path)


def test_desired_image_points_are_turned_into_the_desired_pose():
    t = base_table()
    uv = builtin_case("general").desired_uv
    del t["desired"]["w_T_c"]
    t["desired"]["image_points"] = uv.tolist()
    c = parse_case(t)
    assert np.allclose(c.w_T_cd, builtin_case("general").w_T_cd, atol=1e-6)
    assert np.allclose(c.desired_uv, uv)


@pytest.mark.parametrize("edit, key, words", [
    (lambda t: t["camera"].pop("fx"), "camera.fx", "required"),
    (lambda t: t["camera"].update(fy=-3.0), "camera.fy", "> 0"),
    (lambda t: t["camera"].update(width=True), "camera.width", "integer"),
    (lambda t: t["target"].update(points=[[0, 0], [1, 1]]), "target.points", "shape"),
    (lambda t: t["target"].update(points=[[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]]),
     "target.points", "collinear"),
    (lambda t: t["target"].update(points=[[0, 0, 0], [1, 0, 0], [0, 0, 1]]), "target.points", "4"),
    (lambda t: t["initial"].update(w_T_c=[[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 2, 0], [0, 0, 0, 1]]),
     "initial.w_T_c", "rigid"),
    (lambda t: t["initial"].update(w_T_c={"xyz": [0, 1.5, 0]}), "initial.w_T_c", "behind"),
    (lambda t: t["desired"].update(image_points=[[0, 0]] * 4), "desired", "exactly one"),
    (lambda t: t.pop("desired"), "desired", "exactly one"),
    (lambda t: t["desired"].update(w_T_c="up"), "desired.w_T_c", "4x4"),
    (lambda t: t["servo"].update(gain=0), "servo.gain", "> 0"),
    (lambda t: t["servo"].update(max_iterations=2.5), "servo.max_iterations", "integer"),
    (lambda t: t["servo"].update(gian=1.0), "servo.gian", "unknown"),
    (lambda t: t.update(extra={}), "extra", "unknown"),
])
def test_bad_case_files_are_rejected_with_one_line_naming_the_key(edit, key, words):
    t = base_table()
    edit(t)
    with pytest.raises(ConfigError) as info:
        parse_case(t)
    assert info.value.key == key and words in info.value.problem
    assert "\n" not in str(info.value)


def test_unreachable_desired_image_points_name_the_key():
    t = base_table()
    del t["desired"]["w_T_c"]
    t["desired"]["image_points"] = [[100, 100], [500, 100], [120, 110], [480, 400]]  # not a square's view
    with pytest.raises(ConfigError) as info:
        parse_case(t)
    assert info.value.key == "desired.image_points"


def test_cli_bad_file_is_one_line_and_exit_2(tmp_path, capsys):
    p = tmp_path / "bad.toml"
    p.write_text("[camera]\nwidth = 640\n")
    assert run_cli(["--law", "ibvs", "--case-file", str(p)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "camera.height" in err
    p.write_text("not = [toml")
    assert run_cli(["--law", "ibvs", "--case-file", str(p)]) == 2
    assert "TOML" in capsys.readouterr().err
    assert run_cli(["--law", "ibvs", "--case-file", str(tmp_path / "missing.toml")]) == 2
    assert run_cli(["--law", "ibvs", "--case", "general", "--gain", "-1"]) == 2
    assert run_cli(["--compare", "--case", "general"]) == 2  # needs an output


def test_cli_json_and_plot(tmp_path):
    j, png = tmp_path / "r.json", tmp_path / "r.png"
    assert run_cli(["--law", "2.5d", "--case", "symmetric", "--json", str(j), "--plot", str(png)]) == 0
    doc = json.loads(j.read_text())
    for key in ("law", "case", "converged", "iterations", "final_feature_error_px",
                "max_camera_distance_m", "min_point_depth_m", "points_left_image",
                "camera_positions", "feature_error_px", "command"):
        assert key in doc
    assert doc["law"] == "2.5d" and doc["case"] == "symmetric" and doc["converged"] is True
    assert len(doc["camera_positions"]) == doc["iterations"] + 1 == len(doc["feature_error_px"])
    assert len(doc["command"]) == doc["iterations"] and len(doc["command"][0]) == 6
    assert doc["final_feature_error_px"] <= 1.0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_compare_runs_every_law(tmp_path):
    j, png = tmp_path / "c.json", tmp_path / "c.png"
    assert run_cli(["--compare", "--case", "symmetric", "--laws", "ibvs,ibvs-mean,pbvs",
                    "--json", str(j), "--plot", str(png), "--max-iterations", "200"]) == 0
    doc = json.loads(j.read_text())
    assert doc["case"] == "symmetric"
    by_law = {r["law"]: r for r in doc["runs"]}
    assert set(by_law) == {"ibvs", "ibvs-mean", "pbvs"}
    assert by_law["ibvs"]["stop_reason"] == "diverged"
    assert by_law["ibvs-mean"]["stop_reason"] == "stalled" and by_law["ibvs-mean"]["final_rank"] == 4
    assert by_law["pbvs"]["converged"]
    assert png.stat().st_size > 10_000
    assert run_cli(["--compare", "--case", "general", "--laws", "ibvs,nope", "--json", str(j)]) == 2


def test_cli_delay_and_clamp_flags(tmp_path):
    j = tmp_path / "d.json"
    assert run_cli(["--law", "pbvs", "--case", "general", "--gain", "6", "--delay", "3",
                    "--delay-aware", "--json", str(j)]) == 0
    doc = json.loads(j.read_text())
    assert doc["gain_clamped"] and doc["converged"]
    assert max(doc["gain_used"]) == pytest.approx(27 / 256 / 0.05)
