"""The README's config table shows the embedded default's values (issue 17: it said control.gain
1.0 where the embedded config has 1.5), and the set-up commands are the ones CI runs."""

from __future__ import annotations

import dataclasses

import re
from pathlib import Path

import pytest

from vsd.config import load_config

README = Path(__file__).resolve().parents[2] / "README.md"


def config_table() -> dict[str, str]:
    text = README.read_text()
    section = text.split("\n## Configuration", 1)[1].split("\n## ", 1)[0]
    rows = {}
    for line in section.splitlines():
        m = re.match(r"\| (`[^|]+`) \| ([^|]+) \|", line)
        if m:  # keyed by the first key of the row; a row naming several keys also by "a, b"
            keys = re.findall(r"`([^`]+)`", m.group(1))
            rows[keys[0] if len(keys) == 1 else ", ".join(keys)] = m.group(2).strip()
    return rows


def embedded(key: str):
    node = load_config(None)
    for part in key.split("."):
        if not hasattr(node, part):
            return None
        node = getattr(node, part)
    return node


def literal(cell: str) -> str:
    return cell.split(" (")[0].strip().strip("`").strip('"')


def test_scalar_defaults_match_the_embedded_config():
    checked = []
    for key, cell in config_table().items():
        value = embedded(key)
        if value is None or isinstance(value, (dict, list, tuple)) or hasattr(value, "shape") \
                or dataclasses.is_dataclass(value):
            continue  # tables and arrays are not scalars (a table row shows its keys inline)
        shown = literal(cell)
        if isinstance(value, bool):
            assert shown == str(value).lower(), (key, cell)
        elif isinstance(value, (int, float)):
            assert float(shown) == pytest.approx(float(value)), (key, cell, value)
        else:
            assert shown == str(value), (key, cell, value)
        checked.append(key)
    assert {"name", "robot.rate_hz", "control.gain", "control.law", "control.rcond", "vision.tracker",
            "runtime.fifo_priority", "runtime.spin_us", "sim.seed"} <= set(checked), checked


def test_camera_and_pose_rows_match_the_embedded_config():
    rows, cfg = config_table(), load_config(None)
    cam = rows["camera.width/height/fx/fy/cx/cy/dist/fps"]
    K = cfg.camera.K
    for shown in (f"{cfg.camera.width}×{cfg.camera.height}", f"fx = fy = {K[0, 0]:g}", f"cx = {K[0, 2]:g}",
                  f"cy = {K[1, 2]:g}", f"{cfg.camera.fps:g} fps"):
        assert shown in cam
    assert "xyz = [0, 0, 0.05]" in rows["robot.e_T_c"] and cfg.robot.e_T_c[2, 3] == pytest.approx(0.05)
    sim = rows["sim.w_T_b, sim.w_T_o, sim.b_T_e0"]
    assert "[0.45, 0, 0]" in sim and cfg.sim.w_T_o[0, 3] == pytest.approx(0.45)
    assert "[0.50, -0.04, 0.60]" in sim and list(cfg.sim.b_T_e0[:3, 3]) == pytest.approx([0.50, -0.04, 0.60])


def test_the_readme_test_command_is_the_one_ci_runs():
    ci = (README.parent / ".ci" / "run").read_text()
    command = 'python -m pip install -e ".[test]" && python -m pytest'
    assert command in README.read_text() and command in ci
    assert "python -m pip install . && vsd run --until-converged" in README.read_text()
