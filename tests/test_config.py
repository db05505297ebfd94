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


# -- issue 10 items 7 and 8: values and combinations that cannot work ------------------------------

@pytest.mark.parametrize("over, key, words", [
    ({"robot": {"limits": {"velocity": [1e-320, 0.25, 0.25, 1, 1, 1]}}}, "robot.limits.velocity", "[0] = 1e-320 is subnormal"),
    ({"robot": {"limits": {"acceleration": [1e-5, 1, 1, 3, 3, 3]}}}, "robot.limits.acceleration", "below the floor 0.0001"),
    ({"robot": {"limits": {"jerk": 1e7}}}, "robot.limits.jerk", "above the ceiling 1e+06"),
    ({"robot": {"rate_hz": 5e-324}}, "robot.rate_hz", "subnormal"),
    ({"control": {"gain": 1e-310}}, "control.gain", "subnormal"),
    ({"camera": {"dist": [1e-310, 0, 0, 0, 0]}}, "camera.dist", "[0] = 1e-310 is subnormal"),
    ({"control": {"law": "ptu"}, "vision": {"tracker": "esm"}}, "vision.tracker", "never finds a target.kind = 'dots'"),
    ({"vision": {"tracker": "lk"}}, "vision.tracker", "trackers for 'dots': dots"),
    ({"vision": {"tracker": "klt"}}, "vision.tracker", "never finds"),
    ({"vision": {"tracker": "aruco"}}, "vision.tracker", "never finds a target.kind = 'dots'"),
    ({"target": {"kind": "texture"}}, "vision.tracker", "'dots' never finds a target.kind = 'texture'"),
    ({"target": {"kind": "aruco"}, "vision": {"tracker": "apriltag"}}, "vision.options.dictionary",
     "looks for DICT_APRILTAG_36H11 markers (its default) but target.dictionary is DICT_4X4_50"),
    ({"target": {"kind": "aruco", "dictionary": "DICT_APRILTAG_36h11"}, "vision": {"tracker": "aruco"}},
     "vision.options.dictionary", "target.dictionary is DICT_APRILTAG_36H11"),
    ({"target": {"kind": "aruco"}, "vision": {"tracker": "aruco", "options": {"marker_id": 7}}},
     "vision.options.marker_id", "target.marker_id is 0"),
    ({"target": {"kind": "aruco", "dictionary": "DICT_NOPE"}, "vision": {"tracker": "aruco"}},
     "target.dictionary", "unknown ArUco/AprilTag dictionary 'DICT_NOPE'"),
    ({"target": {"dictionary": "DICT_4X4_50"}}, "target.dictionary", 'only for target.kind = "aruco"'),
    ({"zenoh": {"listen": ["tcp/127.0.0.1"]}}, "zenoh.listen[0]", "host:port"),
    ({"zenoh": {"listen": ["tcp/127.0.0.1:7447", "garbage"]}}, "zenoh.listen[1]", "<protocol>/<address>"),
    ({"zenoh": {"listen": ["tcp/127.0.0.1:70000"]}}, "zenoh.listen[0]", "outside 0-65535"),
    ({"zenoh": {"listen": ["tpc/127.0.0.1:7447"]}}, "zenoh.listen[0]", "unknown protocol 'tpc'"),
    ({"zenoh": {"connect": ["tcp/127.0.0.1:0"]}}, "zenoh.connect[0]", "outside 1-65535"),
    ({"zenoh": {"connect": ["tcp/1.2.3.400:7447"]}}, "zenoh.connect[0]", "not an IPv4 address"),
    ({"zenoh": {"connect": ["tcp/::1:7447"]}}, "zenoh.connect[0]", "in brackets"),
    ({"zenoh": {"connect": ["tcp/host name:7447"]}}, "zenoh.connect[0]", "spaces"),
    ({"zenoh": {"connect": ["tcp/127.0.0.1:7447#iface"]}}, "zenoh.connect[0]", "key=value"),
    ({"zenoh": {"mode": "client"}}, "zenoh.connect", 'mode = "client" needs a router'),
    ({"zenoh": {"config_file": "/nonexistent/zenoh.json5"}}, "zenoh.config_file", "No such file or directory"),
    ({"goal": {"cd_T_o": {"xyz": [0.5, 0.0, 0.45]}}}, "goal.cd_T_o",
     "puts target.points[0] at (926.2, 179.5) px, outside the 640x480 camera image"),
    ({"camera": {"width": 320, "height": 240, "cx": 159.5, "cy": 119.5, "fx": 1500.0, "fy": 1500.0}}, "goal.cd_T_o",
     "outside the 320x240 camera image"),
])
def test_values_and_combinations_that_cannot_work_name_the_keys(over, key, words):
    msg = bad(over)
    assert msg.startswith(f"config error: {key}:"), msg
    assert words in msg, msg
    assert "/root/.cargo" not in msg and " at /" not in msg


@pytest.mark.parametrize("over", [
    {"robot": {"limits": {"velocity": 1e-4, "acceleration": 1e4, "jerk": 1e6}}},
    {"robot": {"rate_hz": 500.0}, "control": {"gain": 1e-300}},  # tiny but normal
    {"target": {"kind": "texture"}, "vision": {"tracker": "esm"}},
    {"target": {"kind": "aruco"}, "vision": {"tracker": "lk"}},
    {"target": {"kind": "aruco"}, "vision": {"tracker": "aruco"}},
    {"target": {"kind": "aruco", "dictionary": "DICT_APRILTAG_36h11"}, "vision": {"tracker": "apriltag"}},
    {"target": {"kind": "aruco", "dictionary": "apriltag_36h11", "marker_id": 3},
     "vision": {"tracker": "aruco", "options": {"dictionary": "DICT_APRILTAG_36H11", "marker_id": 3}}},
    {"vision": {"tracker": "esm", "options": {"template": "first-frame", "roi_px": [[0, 0], [9, 0], [9, 9], [0, 9]]}}},
    {"zenoh": {"listen": ["tcp/0.0.0.0:0", "udp/[::1]:7447", "ws/localhost:7448?prio=1#iface=lo",
                          "unixsock-stream//tmp/vsd.sock"], "connect": ["tls/router.example.com:7447"]}},
    {"zenoh": {"mode": "client", "connect": ["tcp/127.0.0.1:7447"], "listen": []}},
    {"zenoh": {"mode": "client", "multicast_scouting": True}},
])
def test_combinations_that_work_are_accepted(over):
    parse_config(merge(base(), over))


def test_zenoh_config_file_is_parsed_without_leaking_rust_paths(tmp_path):
    p = tmp_path / "z.json5"
    p.write_text('{ mode: "peer", \n')
    msg = bad({"zenoh": {"config_file": str(p)}})
    assert msg.startswith(f"config error: zenoh.config_file: {p} is not a valid zenoh config:")
    assert ".rs" not in msg and "/root" not in msg
    from pathlib import Path
    shipped = Path(__file__).resolve().parents[1] / "configs" / "zenoh" / "daemon-tls-acl.json5"
    parse_config(merge(base(), {"zenoh": {"config_file": str(shipped)}}))


def test_shipped_configs_still_load():
    from pathlib import Path
    root = Path(__file__).resolve().parents[1] / "configs"
    paths = sorted(root.glob("*.toml"))  # the daemon configs (configs/cases/ are `vsd sim` cases)
    assert len(paths) >= 5
    for p in paths:
        load_config(p)


def test_non_utf8_config_file_is_a_config_error(tmp_path):
    p = tmp_path / "latin1.toml"
    p.write_bytes(default_config_text().replace('name = "sim"', 'name = "caf\xe9"').encode("latin-1"))
    with pytest.raises(ConfigError) as ei:
        load_config(p)
    assert str(ei.value) == f"config error: {p}: not UTF-8 text (TOML must be UTF-8): byte 0xe9 at line 5, column 12"


def _robot_info(cfg):
    from vsd.registry import DriverContext, robot_driver_class

    ctx = DriverContext(section="robot.options", clock_ns=lambda: 0, config=cfg, extras={"clock": None, "t0_ns": 0})
    return robot_driver_class(cfg.robot.driver).from_config(cfg.robot.options, ctx).info


def test_ptu_law_on_a_twist_robot_is_refused_and_camera_laws_on_a_ptu_are_not():
    from vsd.config import check_against_robot

    cfg = parse_config(merge(base(), {"control": {"law": "ptu"}}))
    with pytest.raises(ConfigError) as ei:
        check_against_robot(cfg, _robot_info(cfg))
    msg = str(ei.value)
    assert msg.startswith("config error: control.law:") and "robot.driver = 'sim-arm'" in msg and "twist" in msg
    limits = {"velocity": [1.0, 1.0], "acceleration": [8.0, 8.0], "jerk": [200.0, 200.0]}
    for law in ("ptu", "ibvs"):
        data = merge(base(), {"robot": {"driver": "sim-ptu", "axes": 2, "limits": limits}, "control": {"law": law}})
        data["robot"]["options"] = {}  # the arm's options are not the PTU's
        cfg = parse_config(data)
        check_against_robot(cfg, _robot_info(cfg))


def _one_line_exit_2(r, *keys):
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr[-2000:]
    assert lines[0].startswith("vsd: config error: "), lines
    for key in keys:
        assert key in lines[0], lines
    assert "Traceback" not in r.stderr and ".rs:" not in r.stderr
    return lines[0]


def _cli_config(tmp_path, replacements: dict, port: int) -> str:
    text = default_config_text().replace('listen = ["tcp/127.0.0.1:7447"]', f'listen = ["tcp/127.0.0.1:{port}"]')
    for old, new in replacements.items():
        assert old in text, old
        text = text.replace(old, new)
    p = tmp_path / "c.toml"
    p.write_text(text)
    return str(p)


@pytest.mark.parametrize("replacements, keys", [
    ({'law = "ibvs"': 'law = "ptu"'}, ["control.law", "robot.driver"]),
    ({'tracker = "dots"': 'tracker = "esm"'}, ["vision.tracker", "target.kind"]),
    ({'tracker = "dots"': 'tracker = "apriltag"', 'kind = "dots"': 'kind = "aruco"'},
     ["vision.options.dictionary", "target.dictionary"]),
    ({'listen = ["tcp/127.0.0.1:17545"]': 'listen = ["tcp/127.0.0.1"]'}, ["zenoh.listen[0]"]),
    ({'listen = ["tcp/127.0.0.1:17545"]': 'listen = ["garbage"]'}, ["zenoh.listen[0]"]),
    ({'multicast_scouting = false': 'multicast_scouting = false\nconfig_file = "/nonexistent/z.json5"'},
     ["zenoh.config_file", "No such file"]),
    ({'velocity = [0.25, 0.25, 0.25, 1.0, 1.0, 1.0]': 'velocity = [1e-320, 0.25, 0.25, 1.0, 1.0, 1.0]'},
     ["robot.limits.velocity", "subnormal"]),
], ids=["ptu-law-on-arm", "esm-on-dots", "apriltag-on-aruco", "endpoint-no-port", "endpoint-garbage",
        "missing-zenoh-file", "subnormal-limit"])
def test_cli_refuses_configs_that_cannot_work_with_exit_2_and_one_line(tmp_path, replacements, keys):
    r = _vsd("run", "--config", _cli_config(tmp_path, replacements, 17545), "--duration", "1",
             "--set", "runtime.fifo_priority=0")
    _one_line_exit_2(r, *keys)


def test_cli_refuses_a_non_utf8_config_with_exit_2_and_one_line(tmp_path):
    p = tmp_path / "latin1.toml"
    p.write_bytes(b'name = "caf\xe9"\n')
    line = _one_line_exit_2(_vsd("run", "--config", str(p), "--duration", "1"), str(p), "not UTF-8")
    assert line.endswith("byte 0xe9 at line 1, column 12")


def test_limit_vectors_must_match_the_drivers_command_axes():
    from dataclasses import replace

    from vsd.config import check_against_robot

    cfg = load_config(None)
    info = _robot_info(cfg)
    check_against_robot(cfg, info)
    ptu_like = replace(info, command_space="joint_velocity", joint_names=("pan", "tilt"))
    with pytest.raises(ConfigError, match=r"^config error: robot.axes: robot.driver = 'sim-arm' has 2 command axes"):
        check_against_robot(cfg, ptu_like)
