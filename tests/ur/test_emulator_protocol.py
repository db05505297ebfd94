"""The emulator's wire protocols checked with raw sockets (what ur-rtde relies on, and the
error replies it must see), plus a CB3 controller driven through the real client."""

from __future__ import annotations

import socket
import struct
import time

import numpy as np
import pytest

from vsd.interfaces import RobotCommand

from .conftest import EmulatedUR, make_arm, on_control_thread

EMULATOR = (None, [])  # a free loopback address
pytestmark = pytest.mark.timeout(30)


class RawRTDE:
    def __init__(self, host: str):
        self.sock = socket.create_connection((host, 30004), timeout=2.0)
        self.buf = b""

    def send(self, ptype: str, payload: bytes = b"") -> None:
        self.sock.sendall(struct.pack(">HB", len(payload) + 3, ord(ptype)) + payload)

    def recv(self) -> tuple[str, bytes]:
        while True:
            if len(self.buf) >= 3:
                size, ptype = struct.unpack_from(">HB", self.buf)
                if len(self.buf) >= size:
                    payload, self.buf = self.buf[3:size], self.buf[size:]
                    return chr(ptype), payload
            chunk = self.sock.recv(65536)
            assert chunk, "server closed"
            self.buf += chunk

    def request(self, ptype: str, payload: bytes = b"") -> bytes:
        self.send(ptype, payload)
        rtype, reply = self.recv()
        assert rtype == ptype
        return reply

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def raw(emulator):
    c = RawRTDE(emulator.address)
    try:
        yield c
    finally:
        c.close()


def test_handshake_version_and_controller_version(raw):
    assert raw.request("V", struct.pack(">H", 2)) == b"\x01"
    assert raw.request("V", struct.pack(">H", 7)) == b"\x00"
    assert struct.unpack(">IIII", raw.request("v")) == (5, 11, 1, 108318)


def test_output_recipe_types_not_found_and_streaming_rate(raw):
    reply = raw.request("O", struct.pack(">d", 500.0) + b"timestamp,actual_q,robot_mode,bogus_field,")
    assert reply[0] == 0 and reply[1:].decode() == "DOUBLE,VECTOR6D,INT32,NOT_FOUND"
    reply = raw.request("O", struct.pack(">d", 125.0) + b"timestamp,actual_TCP_pose,runtime_state,payload_cog,")
    assert reply[0] == 1 and reply[1:].decode() == "DOUBLE,VECTOR6D,UINT32,VECTOR3D"
    assert raw.request("S") == b"\x01"
    stamps = []
    t_end = time.monotonic() + 0.5
    while time.monotonic() < t_end:
        ptype, payload = raw.recv()
        assert ptype == "U" and len(payload) == 1 + 8 + 48 + 4 + 24
        stamps.append(struct.unpack_from(">d", payload, 1)[0])
    # every 4th cycle of the 500 Hz controller, on the controller's own clock; a loaded machine
    # may drop a package now and then (so may a real controller), never add one
    d = np.diff(stamps)
    assert np.median(d) == pytest.approx(0.008, abs=1e-9) and d.min() >= 0.008 - 1e-9
    assert (len(stamps) - 1) / (stamps[-1] - stamps[0]) == pytest.approx(125.0, rel=0.15)


def test_input_recipes_numbered_in_arrival_order_and_in_use_across_clients(raw, emulator):
    assert raw.request("I", b"input_int_register_0,input_double_register_0,") == b"\x01INT32,DOUBLE"
    assert raw.request("I", b"input_int_register_0,") == b"\x02INT32"
    assert raw.request("I", b"output_int_register_0,") == b"\x00NOT_FOUND"
    other = RawRTDE(emulator.address)
    try:
        assert other.request("I", b"input_int_register_0,input_int_register_5,") == b"\x00IN_USE,INT32"
        assert other.request("I", b"input_int_register_5,") == b"\x01INT32"
    finally:
        other.close()


def test_dashboard_answers_what_ur_rtde_compares_exactly(emulator):
    with socket.create_connection((emulator.address, 29999), timeout=2.0) as s:
        f = s.makefile("rwb")
        assert f.readline() == b"Connected: Universal Robots Dashboard Server\n"

        def ask(cmd: str) -> str:
            f.write(cmd.encode() + b"\n")
            f.flush()
            line = f.readline()
            assert line.endswith(b"\n") and not line.endswith(b"\r\n")
            return line[:-1].decode()

        assert ask("PolyscopeVersion").startswith("URSoftware 5.11.1.108318")
        assert ask("get serial number").isdigit()
        assert ask("is in remote control") == "true"
        assert ask("robotmode") == "Robotmode: RUNNING"
        emulator.faults.call("protective_stop")
        assert ask("safetystatus") == "Safetystatus: PROTECTIVE_STOP"
        assert ask("unlock protective stop").startswith("Cannot unlock protective stop until 5s")
        time.sleep(0.45)  # the emulator's unlock delay is 0.4 s in these tests
        assert ask("unlock protective stop") == "Protective stop releasing"
        assert ask("safetymode") == "Safetymode: NORMAL"
        assert ask("stop") == "Stopped"
        assert ask("frobnicate").startswith("could not understand")


def test_fault_port_rejects_bad_requests_without_dying(emulator):
    with pytest.raises(RuntimeError, match="unknown command"):
        emulator.faults.call("explode")
    with socket.create_connection((emulator.address, 30200), timeout=2.0) as s:
        s.sendall(b"not json\n")
        assert b'"ok": false' in s.makefile("rb").readline()
    assert "robot_mode" in emulator.status()


@pytest.mark.timeout(40)
def test_cb3_controller_streams_at_125_hz_and_speedl_moves():
    emu = EmulatedUR(None, ["--controller-version", "3.15", "--rt-priority", "70"])
    arm = make_arm(emu.address, series="cb3")
    try:
        assert arm.info.control_rate_hz == 125.0
        arm.open()
        s0 = arm.read_state(0.1)
        stamps = set()

        def loop():  # on a SCHED_FIFO thread as the daemon's
            t0 = time.monotonic()
            k = 0
            while time.monotonic() - t0 < 0.5:
                arm.write_command(RobotCommand("twist", np.array([0.0, 0.0, 0.04, 0.0, 0.0, 0.0])))
                stamps.add(arm.read_state(0.1).stamp_ns)
                k += 1
                time.sleep(max(0.0, t0 + k * 0.008 - time.monotonic()))

        on_control_thread(loop)
        arm.halt()
        dz = arm.read_state(0.1).b_T_e[2, 3] - s0.b_T_e[2, 3]
        assert dz == pytest.approx(0.04 * 0.5, rel=0.15)
        assert 45 <= len(stamps) <= 70  # ~62 distinct states in 0.5 s at 125 Hz
        assert emu.status()["q"] != []
    finally:
        arm.close()
        emu.close()


@pytest.mark.timeout(40)
def test_movel_movej_and_stopl_through_the_real_client(emulator):
    import rtde_control
    import rtde_receive

    r = rtde_receive.RTDEReceiveInterface(emulator.address)
    c = rtde_control.RTDEControlInterface(emulator.address)
    try:
        p0 = r.getActualTCPPose()
        goal = [p0[0] - 0.05, p0[1] + 0.03, p0[2] - 0.02, *p0[3:]]
        t = time.monotonic()
        assert c.moveL(goal, 0.2, 1.0)  # blocking: returns when the script signals done
        took = time.monotonic() - t
        assert np.allclose(r.getActualTCPPose(), goal, atol=1e-4)
        assert took == pytest.approx(0.062 / 0.2 + 0.2 / 1.0, abs=0.1)  # trapezoid: d/v + v/a
        q_goal = [x + 0.1 for x in r.getActualQ()]
        assert c.moveJ(q_goal, 0.5, 2.0)
        assert np.allclose(r.getActualQ(), q_goal, atol=1e-4)
        assert np.allclose(c.getForwardKinematics(), r.getActualTCPPose(), atol=1e-6)
        # asynchronous moveL interrupted by stopL: the arm stops short of the goal
        p1 = r.getActualTCPPose()
        far = [p1[0], p1[1], p1[2] + 0.1, *p1[3:]]
        assert c.moveL(far, 0.1, 0.5, True)
        time.sleep(0.3)
        c.stopL(2.0)  # returns None in the 1.6.5 bindings
        time.sleep(0.1)
        p2 = r.getActualTCPPose()
        assert 0.005 < p2[2] - p1[2] < 0.09 and np.abs(r.getActualTCPSpeed()).max() < 1e-9
    finally:
        c.stopScript()
        c.disconnect()
        r.disconnect()


@pytest.mark.timeout(40)
def test_servol_mode_tracks_the_integrated_twist(emulator):
    arm = make_arm(emulator.address, command="servol", servo_lookahead_s=0.05)
    try:
        arm.open()
        s0 = arm.read_state(0.1)

        def servo_loop():  # on a SCHED_FIFO thread as the daemon's (servoL integrates per command)
            t0 = time.monotonic()
            k = 0
            while time.monotonic() - t0 < 0.5:
                arm.write_command(RobotCommand("twist", np.array([0.04, 0.0, 0.0, 0.0, 0.0, 0.0])))
                arm.read_state(0.1)
                k += 1
                time.sleep(max(0.0, t0 + k * 0.002 - time.monotonic()))

        on_control_thread(servo_loop)
        arm.halt()  # servoStop
        time.sleep(0.1)
        s1 = arm.read_state(0.1)
        # servoL lags its target by about lookahead * v; the target moved 0.04 * 0.5 (ramped)
        assert s1.b_T_e[0, 3] - s0.b_T_e[0, 3] == pytest.approx(0.04 * 0.5, rel=0.25)
        assert np.abs(s1.b_T_e[1:3, 3] - s0.b_T_e[1:3, 3]).max() < 1e-3
        assert np.abs(s1.v_b).max() < 1e-6
    finally:
        arm.close()


def test_injected_latency_and_drop_rate_shape_the_stream(raw, emulator):
    raw.request("V", struct.pack(">H", 2))
    assert raw.request("O", struct.pack(">d", 500.0) + b"timestamp,")[0] == 1
    assert raw.request("S") == b"\x01"

    def receive(seconds: float) -> list[tuple[float, float]]:
        got, t_end = [], time.monotonic() + seconds
        while time.monotonic() < t_end:
            _, payload = raw.recv()
            got.append((time.monotonic(), struct.unpack_from(">d", payload, 1)[0]))
        return got

    def offset(got) -> float:  # arrival time minus controller stamp (an unknown constant + lag)
        return float(np.median([a - ts for a, ts in got]))

    receive(0.1)
    before = offset(receive(0.3))
    emulator.faults.call("set_latency", seconds=0.05)
    receive(0.15)  # the delay line fills
    after = receive(0.3)
    assert offset(after) - before == pytest.approx(0.05, abs=0.01)
    assert len(after) == pytest.approx(150, rel=0.15)  # still every package, just later
    emulator.faults.call("set_latency", seconds=0.0)
    emulator.faults.call("set_drop_rate", rate=0.5)
    receive(0.1)
    got = receive(0.5)
    emulator.faults.call("set_drop_rate", rate=0.0)
    assert 0.35 * 250 < len(got) < 0.65 * 250


@pytest.mark.timeout(20)
def test_faults_scheduled_on_the_command_line():
    emu = EmulatedUR(None, ["--fault", "protective_stop@0.3", "--fault", "set_drop_rate:0.25@0.1"])
    try:
        time.sleep(0.5)
        st = emu.status()
        assert st["safety_mode"] == "PROTECTIVE_STOP"
        assert st["faults"]["drop_rate"] == 0.25
        assert any("PROTECTIVE STOP" in e["event"] for e in st["events"])
    finally:
        emu.close()
