"""Eye-to-hand in the config schema, the simulated world and the offline loop (``vsd sim``)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from vsd.cli.main import main
from vsd.config import check_against_robot, load_config
from vsd.errors import ConfigError
from vsd.geometry.se3 import inv
from vsd.sim.cases import builtin_case, parse_case
from vsd.sim.closed_loop import simulate
from vsd.sim.eye_to_hand import FixedCamera, fixed_camera_for
from vsd.sim_drivers.world import SimWorld

ROOT = Path(__file__).resolve().parents[2]
E2H = ROOT / "configs" / "sim-eye-to-hand.toml"
PTU = ROOT / "configs" / "ptu-emulated.toml"


def test_the_example_config_starts_where_the_hand_default_does():
    """configs/sim-eye-to-hand.toml: the same camera-to-target pose at t = 0 as the embedded
    (eye-in-hand) default, the target on the tool, the estimate of target motion off."""
    e2h, hand = load_config(E2H), load_config(None)
    assert e2h.robot.camera_mount == "fixed" and hand.robot.camera_mount == "hand"
    assert e2h.control.target_motion == "none"
    w_e2h, w_hand = SimWorld.from_config(e2h), SimWorld.from_config(hand)
    b_T_e = e2h.sim.b_T_e0
    c_T_o = inv(w_e2h.w_T_c(b_T_e, e2h.robot.e_T_c)) @ w_e2h.w_T_o_at(0.0, b_T_e)
    assert np.allclose(c_T_o, inv(e2h.robot.b_T_c) @ b_T_e @ e2h.sim.e_T_o)
    hb = hand.sim.b_T_e0
    c_T_o_hand = inv(w_hand.w_T_c(hb, hand.robot.e_T_c)) @ w_hand.w_T_o_at(0.0, hb)
    assert np.allclose(c_T_o, c_T_o_hand, atol=1e-4)
    # the tool moves the target, not the camera
    moved = b_T_e.copy()
    moved[:3, 3] += [0.01, 0.0, 0.0]
    assert np.allclose(w_e2h.w_T_c(moved, e2h.robot.e_T_c), w_e2h.w_T_c(b_T_e, e2h.robot.e_T_c))
    assert np.allclose(w_e2h.w_T_o_at(0.0, moved)[:3, 3] - w_e2h.w_T_o_at(0.0, b_T_e)[:3, 3], [0.01, 0, 0])


def _write_without(tmp_path, key_line: str) -> Path:
    text = E2H.read_text()
    assert key_line in text
    path = tmp_path / "broken.toml"
    path.write_text(text.replace(key_line, ""))
    return path


def test_fixed_without_b_T_c_is_exit_2_with_one_line(tmp_path, capsys):
    path = _write_without(tmp_path, 'b_T_c = { xyz = [0.45, 0.0, 0.9], rpy_deg = [180.0, 0.0, 0.0] }')
    assert main(["check-config", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "robot.b_T_c" in err and "fixed" in err


@pytest.mark.parametrize("over, key", [
    ({"robot": {"b_T_c": {"xyz": [0, 0, 1]}}}, "robot.b_T_c"),      # b_T_c on the hand
    ({"sim": {"e_T_o": {"xyz": [0, 0, 0.1]}}}, "sim.e_T_o"),        # a tool target on the hand
    ({"robot": {"camera_mount": "ceiling"}}, "robot.camera_mount"),
])
def test_hand_configs_refuse_the_fixed_keys(over, key):
    with pytest.raises(ConfigError) as exc:
        load_config(None, over)
    assert exc.value.key == key


@pytest.mark.parametrize("over, key", [
    ({"control": {"target_motion": "estimate"}}, "control.target_motion"),
    ({"sim": {"target_motion": "circle"}}, "sim.target_motion"),
])
def test_fixed_refuses_an_independently_moving_target(over, key):
    with pytest.raises(ConfigError) as exc:
        load_config(E2H, over)
    assert exc.value.key == key


def test_a_ptu_with_a_fixed_camera_is_exit_2(capsys):
    sets = ['robot.camera_mount="fixed"', "robot.b_T_c={xyz=[0.0,0.0,1.0]}", 'sim.target_motion="none"',
            'control.target_motion="none"']
    argv = ["check-config", str(PTU)]
    for s in sets:
        argv += ["--set", s]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "robot.camera_mount" in err and "ptu" in err
    from vsd.interfaces import RobotInfo

    cfg = load_config(E2H)
    info = RobotInfo(name="p", kind="ptu", command_space="joint_velocity", joint_names=("pan", "tilt"),
                     control_rate_hz=500.0, max_velocity=np.ones(2), max_acceleration=np.ones(2),
                     max_jerk=np.ones(2))
    with pytest.raises(ConfigError, match="robot.camera_mount"):
        check_against_robot(cfg, info)


@pytest.mark.parametrize("law", ["ibvs", "pbvs", "2.5d", "partitioned"])
def test_offline_eye_to_hand_follows_the_eye_in_hand_run(law):
    """The same relative start: the relative motion is the same to first order in dt, so the
    two runs end alike (converged, within a few steps of each other)."""
    case = builtin_case("general")
    hand = simulate(case, law)
    fixed = simulate(case, law, mount=fixed_camera_for(case))
    assert hand.converged and fixed.converged, (hand.stop_reason, fixed.stop_reason)
    assert abs(hand.iterations - fixed.iterations) <= 10
    assert fixed.mount == "fixed" and len(fixed.tool_positions) == fixed.iterations + 1
    # the tool carried the target: it moved, and by about the camera's relative path
    assert np.linalg.norm(np.subtract(fixed.tool_positions[-1], fixed.tool_positions[0])) > 0.5


def test_offline_fixed_camera_refuses_ptu():
    case = builtin_case("general")
    with pytest.raises(ValueError, match="fixed camera"):
        simulate(case, "ptu", mount=FixedCamera())


def test_case_file_mount_and_vsd_sim_mount(tmp_path, capsys):
    import tomllib

    table = tomllib.loads((ROOT / "configs" / "cases" / "course-general.toml").read_text())
    table["mount"] = {"camera": "fixed", "b_T_c": {"xyz": [0.0, 0.0, 2.0], "rpy_deg": [180.0, 0.0, 0.0]}}
    case = parse_case(table)
    assert case.mount == "fixed" and np.isclose(case.b_T_c[2, 3], 2.0) and case.e_T_o is None
    with pytest.raises(ConfigError) as exc:
        parse_case({**table, "mount": {"camera": "hand", "e_T_o": {"xyz": [0, 0, 0.1]}}})
    assert exc.value.key == "mount.e_T_o"
    out = tmp_path / "run.json"
    assert main(["sim", "--law", "pbvs", "--case", "general", "--mount", "fixed", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["mount"] == "fixed" and doc["converged"]
    assert main(["sim", "--law", "ibvs", "--case", "general", "--mount", "fixed", "--limits"]) == 2
    assert "--mount fixed" in capsys.readouterr().err


def test_calibrate_eye_to_hand_fragment_is_what_the_config_needs():
    """``vsd calibrate hand-eye --setup eye-to-hand`` writes ``camera_mount`` and ``b_T_c``; the
    fragment loads over a hand config and gives the calibrated camera pose (it was commented)."""
    import tomllib

    from vsd.geometry.se3 import hom, rpy_to_rot
    from vsd.vision import calibrate as cal

    rng = np.random.default_rng(2)
    b_T_c = hom(rpy_to_rot(np.radians([178.0, 2.0, 30.0])), [0.5, 0.1, 0.9])
    e_T_o = hom(rpy_to_rot(np.radians([180.0, 0.0, 0.0])), [0.0, 0.0, 0.05])
    b_T_e, c_T_o = [], []
    for _ in range(8):
        T = hom(rpy_to_rot(np.radians(rng.uniform(-25, 25, 3))), rng.uniform([0.3, -0.2, 0.3], [0.6, 0.2, 0.5]))
        b_T_e.append(T)
        c_T_o.append(inv(b_T_c) @ T @ e_T_o)
    he = cal.calibrate_hand_eye(b_T_e, c_T_o, "park", "eye-to-hand")
    fragment = tomllib.loads(cal.hand_eye_toml(he, "synthetic"))
    assert fragment["robot"]["camera_mount"] == "fixed"
    fragment["control"] = {"target_motion": "none"}
    cfg = load_config(None, overrides=fragment)
    assert cfg.robot.camera_mount == "fixed" and np.allclose(cfg.robot.b_T_c, b_T_c, atol=1e-4)
