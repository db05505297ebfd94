"""The fault and observation hooks the soak uses: the sim camera's control port, the Dynamixel
emulator's motion record / watchdog trip / bus hang-up, the UR emulator's motion record."""

from __future__ import annotations

import errno
import json
import os
import shutil
import socket
import tempfile
import time

import numpy as np
import pytest

from vsd.config import load_config
from vsd.errors import Timeout
from vsd.registry import DriverContext, camera_driver_class
from vsd.runtime.clock import FakeClock


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _camera(port: int):
    cfg = load_config(None)
    clock = FakeClock()
    pose = (0.0, cfg.sim.b_T_e0)
    ctx = DriverContext(section="camera.options", clock_ns=clock.now_ns, config=cfg,
                        pose_source=lambda: pose, extras={"clock": clock, "t0_ns": clock.now_ns()})
    opts = {"noise_sigma": 0.0, "control_port": port}
    return camera_driver_class("sim").from_config(opts, ctx), clock


def _send(sock, port, cmd, seconds=0.0):
    sock.sendto(json.dumps({"cmd": cmd, "seconds": seconds}).encode(), ("127.0.0.1", port))


def test_sim_camera_control_port_hides_the_target_and_stalls():
    port = _free_udp_port()
    cam, clock = _camera(port)
    cam.open()
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.settimeout(2.0)
    try:
        visible = cam.read(1.0).image.astype(float)
        assert visible.std() > 5.0  # the dots are there
        _send(client, port, "hide", 0.5)
        hidden = cam.read(1.0)
        reply = json.loads(client.recv(2048))
        assert reply["ok"] and reply["cmd"] == "hide" and reply["t_ns"] <= hidden.stamp_ns
        assert hidden.image.astype(float).std() < 1.0  # background only
        clock.advance(0.6)
        assert cam.read(1.0).image.astype(float).std() > 5.0  # back after 0.5 s
        _send(client, port, "stall", 0.5)
        t0 = clock.now_ns()
        with pytest.raises(Timeout):
            cam.read(0.1)
        assert json.loads(client.recv(2048))["cmd"] == "stall"
        f = cam.read(1.0)  # waits out the rest of the stall, then delivers
        assert f.stamp_ns >= t0 + 500_000_000
        _send(client, port, "explode")
        cam.read(1.0)
        bad = json.loads(client.recv(2048))
        assert not bad["ok"] and "unknown cmd" in bad["error"]
    finally:
        client.close()
        cam.close()


def test_sim_camera_without_control_port_opens_no_socket():
    cam, _ = _camera(0)
    cam.open()
    try:
        assert cam._ctl_sock is None
    finally:
        cam.close()


@pytest.fixture
def dxl():
    from vsd.sim_drivers.dynamixel_emulator.launcher import EmulatorProcess

    d = tempfile.mkdtemp(prefix="vsd-soak-")
    emu = EmulatorProcess(f"{d}/tty", (1, 2))
    try:
        yield emu
    finally:
        emu.stop()
        shutil.rmtree(d, ignore_errors=True)


def test_dynamixel_motion_record_watchdog_trip_and_bus_hangup(dxl):
    ctl = dxl.control()
    t0 = time.monotonic()
    time.sleep(0.05)
    rows = ctl.call(op="motion", since_s=t0)["rows"]
    assert rows and all(t > t0 for t, _ in rows)
    t_last, servos = rows[-1]
    assert [s[0] for s in servos] == [1, 2] and len(servos[0]) == 6
    assert np.all(np.diff([t for t, _ in rows]) > 0)
    assert not ctl.call(op="motion", since_s=t_last + 10.0)["rows"]

    ctl.call(op="trip_watchdog", id=2)
    st = {s["id"]: s for s in ctl.status()["servos"]}
    assert st[2]["bus_watchdog"] in (-1, 0xFF) and st[1]["bus_watchdog"] not in (-1, 0xFF)  # signed read

    fd = os.open(dxl.link, os.O_RDWR | os.O_NOCTTY)
    try:
        ctl.call(op="close_bus")
        with pytest.raises(OSError) as exc:
            for _ in range(3):
                os.write(fd, b"\xff\xff\xfd\x00")
                os.read(fd, 16)
        assert exc.value.errno == errno.EIO
    finally:
        os.close(fd)
    assert ctl.call(op="status")["host_baud"] == 0
    ctl.call(op="reopen_bus")
    fd = os.open(dxl.link, os.O_RDWR | os.O_NOCTTY)  # a new pty behind the same link
    os.close(fd)
    assert ctl.call(op="ping")["ok"]


def test_ur_motion_log_on_the_controllers_clock():
    from vsd.sim_drivers.ur_emulator.fault_port import FaultClient
    from vsd.sim_drivers.ur_emulator.process import emulator_process, free_loopback_address

    address = free_loopback_address(232, 16)
    with emulator_process(address) as _proc, FaultClient(address) as fc:
        t0 = time.monotonic_ns()
        time.sleep(0.1)
        out = fc.call("motion_log", since_ns=t0)
        rows = out["rows"]
        assert out["period_s"] == pytest.approx(0.002)
        assert len(rows) >= 10 and all(r[0] > t0 for r in rows)
        ts = np.array([r[1] for r in rows])
        assert np.allclose(np.diff(ts), 0.002)  # one row per tick, stamped with the controller's clock
        assert len(rows[0][3]) == 6 and len(rows[0][4]) == 6
        assert not fc.call("motion_log", since_ns=rows[-1][0] + 10**12)["rows"]
