"""Config validation: one line naming the key, exit code 2, before any driver is opened."""

import subprocess
import sys

import pytest

from vsd.config import load_config, merge, parse_config
from vsd.errors import ConfigError
import tomllib

from vsd.config import default_config_text


def base():
    return tomllib.loads(default_config_text())


def bad(over):
    with pytest.raises(ConfigError) as ei:
        parse_config(merge(base(), over))
    msg = str(ei.value)
    assert "\n" not in msg
    return msg


def test_embedded_default_is_valid():
    cfg = load_config(None)
    assert cfg.robot.driver == "sim-arm" and cfg.robot.rate_hz == 500.0
    assert cfg.name == "sim"
    assert cfg.zenoh.listen == ["tcp/127.0.0.1:7447"] and cfg.zenoh.multicast_scouting is False


@pytest.mark.parametrize("over, key, words", [
    ({"robot": {"rate_hz": "fast"}}, "robot.rate_hz", "number"),
    ({"robot": {"rate_hz": float("nan")}}, "robot.rate_hz", "finite"),
    ({"robot": {"rate_hz": float("inf")}}, "robot.rate_hz", "finite"),
    ({"robot": {"rate_hz": 0.0}}, "robot.rate_hz", ">="),
    ({"robot": {"rate_hz": True}}, "robot.rate_hz", "number"),
    ({"robot": {"limits": {"velocity": [1, 2, 3]}}}, "robot.limits.velocity", "shape"),
    ({"robot": {"limits": {"jerk": [1, 1, 1, 1, 1, -1]}}}, "robot.limits.jerk", "> 0"),
    ({"robot": {"speed": 1}}, "robot.speed", "unknown key"),
    ({"control": {"gain": -1.0}}, "control.gain", "> 0"),
    ({"control": {"law": "magic"}}, "control.law", "unknown law"),
    ({"camera": {"width": 10.5}}, "camera.width", "integer"),
    ({"goal": {"cd_T_o": {"xyz": [0, 0, -1]}}}, "goal.cd_T_o", "behind"),
    ({"goal": {"cd_T_o": [[1, 0, 0, 0], [0, 2, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}}, "goal.cd_T_o", "rigid"),
    ({"sim": {"target_motion": "zigzag"}}, "sim.target_motion", "one of"),
    ({"zenoh": {"listen": "tcp/127.0.0.1:7447"}}, "zenoh.listen", "list of strings"),
    ({"telemetry": {"state_rate_hz": 5000.0}}, "telemetry.state_rate_hz", "<="),
    ({"nonsense": 1}, "nonsense", "unknown key"),
])
def test_bad_values_name_the_key(over, key, words):
    msg = bad(over)
    assert msg.startswith(f"config error: {key}:"), msg
    assert words in msg


def test_driver_options_are_validated_by_the_driver_before_open():
    from vsd.registry import DriverContext, robot_driver_class

    cfg = parse_config(merge(base(), {"robot": {"options": {"speedl_acceleration": -2.0}}}))
    cls = robot_driver_class(cfg.robot.driver)
    with pytest.raises(ConfigError, match=r"robot.options.speedl_acceleration"):
        cls.from_config(cfg.robot.options, DriverContext(section="robot.options", clock_ns=lambda: 0, config=cfg))


def _vsd(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", "vsd.cli.main", *args], capture_output=True, text=True,
                          timeout=timeout)


def test_cli_exits_2_with_one_line_for_a_bad_config(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text(default_config_text().replace("rate_hz = 500.0", "rate_hz = nan"))
    r = _vsd("run", "--config", str(p), "--duration", "1")
    assert r.returncode == 2
    err = r.stderr.strip().splitlines()
    assert err == ["vsd: config error: robot.rate_hz: must be finite, got nan"]


def test_cli_exits_2_for_a_missing_file_and_for_broken_toml(tmp_path):
    r = _vsd("run", "--config", str(tmp_path / "nope.toml"))
    assert r.returncode == 2 and "cannot read" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    p = tmp_path / "broken.toml"
    p.write_text("[robot\n")
    r = _vsd("run", "--config", str(p))
    assert r.returncode == 2 and "not valid TOML" in r.stderr


def test_unknown_driver_is_a_clear_error(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text(default_config_text().replace('driver = "sim-arm"', 'driver = "kuka"'))
    r = _vsd("run", "--config", str(p), "--duration", "1")
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        "vsd: config error: robot.driver: no robot driver named 'kuka' (known: dynamixel-ptu, sim-arm, sim-ptu, ur)"]


def test_bad_camera_options_are_a_config_error_before_anything_opens():
    r = _vsd("run", "--duration", "1", "--set", "camera.options.bogus=1", "--set",
             "zenoh.listen=['tcp/127.0.0.1:17543']")
    assert r.returncode == 2
    assert r.stderr.strip().splitlines()[-1] == "vsd: config error: camera.options.bogus: unknown key"


def test_a_missing_camera_is_a_hardware_error_with_one_line(tmp_path):
    text = default_config_text()
    i, j = text.index("[camera]"), text.index("[target]")
    text = text[:i] + '[camera]\ndriver = "image-folder"\n[camera.options]\npath = "/nonexistent/frames"\n\n' + text[j:]
    text = text.replace('listen = ["tcp/127.0.0.1:7447"]', 'listen = ["tcp/127.0.0.1:17544"]')
    p = tmp_path / "c.toml"
    p.write_text(text)
    r = _vsd("run", "--config", str(p), "--duration", "2")
    assert r.returncode == 1
    assert r.stderr.strip().splitlines()[-1].startswith("vsd: vision process: camera: cannot open /nonexistent/frames")
