"""The hardware under the daemon in a soak, and how each fault is done to it.

A harness owns what the daemon drives (an emulator process it starts itself, so it can kill and
restart it), gives the ``--set`` overrides that point the daemon at it, injects and clears the
robot faults of :mod:`.scenario`, and reads the robot's motion record on the robot's own clock.
The camera, the vision process and zenoh floods are the same for every robot (functions below).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import threading
import time
from pathlib import Path

import numpy as np

from vsd.soak.checks import MotionSample


class URHarness:
    """``vsd emulate ur`` on a free 127.0.0.N; faults over its JSON fault port (30200)."""

    name = "ur"
    unlock_delay_s = 1.0  # the real controller's is 5 s: shorter, so more faults fit in a soak

    def __init__(self, cfg, config_path: str, workdir: Path, light: bool):
        from vsd.sim_drivers.ur_emulator.process import free_loopback_address

        self.cfg = cfg
        self.config_path = config_path
        self.workdir = workdir
        self.light = light
        self.address = free_loopback_address(200)
        self.proc = None
        self.starts = 0
        o = cfg.robot.options
        self.v_max = np.asarray(cfg.robot.limits.velocity, float)
        self.a_max = np.asarray(cfg.robot.limits.acceleration, float)
        self.a_halt = np.full(6, float(o.get("stop_acceleration", 4.0)))
        self.rest_eps = 1e-3  # m/s and rad/s
        self._stderr = open(workdir / "ur-emulator.err", "ab")

    def overrides(self) -> list[str]:
        return [f"robot.options.host='{self.address}'", "robot.options.start_emulator=false"]

    def start(self) -> None:
        from vsd.sim_drivers.ur_emulator.process import EmulatorProcess

        # SCHED_FIFO 70 as in configs/ur-emulated.toml, also with --light: the emulator stands in
        # for a controller, which a loaded PC cannot delay
        args = ["--config", self.config_path, "--model", "ur5e", "--unlock-delay", str(self.unlock_delay_s),
                "--rt-priority", "70"]
        self.proc = EmulatorProcess(self.address, args, stderr=self._stderr)
        self.starts += 1

    def pids(self) -> list[int]:
        return [self.proc.pid] if self.proc is not None and self.proc.proc.poll() is None else []

    def _call(self, cmd: str, **args) -> dict:
        from vsd.sim_drivers.ur_emulator.fault_port import FaultClient

        with FaultClient(self.address, timeout_s=3.0) as c:
            return c.call(cmd, **args)

    def inject(self, spec) -> None:
        n = spec.name
        if n == "protective_stop":
            self._call("protective_stop", reason="soak")
        elif n == "emergency_stop":
            self._call("emergency_stop", reason="soak")
        elif n == "program_stop":
            self._call("stop_program", reason="soak")
        elif n == "dropped_connection":
            self._call("drop_connections", refuse_s=spec.args["refuse_s"])
        elif n == "stall":
            self._call("stall", seconds=spec.args["seconds"])
        elif n == "latency":
            self._call("set_latency", seconds=spec.args["seconds"])
        elif n == "emulator_killed":
            os.kill(self.proc.pid, signal.SIGKILL)
            self.proc.proc.wait(5.0)
            self.proc.kill()
        else:
            raise ValueError(f"ur harness: unknown fault {n!r}")

    def clear(self, spec) -> None:
        """Undo the fault the way an operator would (before ``enable``)."""
        n = spec.name
        if n == "emergency_stop":
            self._call("release_emergency_stop")
        elif n == "latency":
            self._call("set_latency", seconds=0.0)
        elif n == "emulator_killed":
            self.start()
        if n == "protective_stop":  # the controller refuses an unlock before its delay
            time.sleep(self.unlock_delay_s)

    def motion(self, since_mono_s: float) -> list[MotionSample]:
        try:
            rows = self._call("motion_log", since_ns=int(since_mono_s * 1e9))["rows"]
        except (OSError, RuntimeError, ConnectionError):
            return []
        cls = {"stopl": "halt", "stopj": "robot"}
        return [MotionSample(t_ns * 1e-9, ts, np.asarray(v, float), cls.get(m, "daemon"))
                for t_ns, ts, m, _qd, v in rows]

    def close(self) -> None:
        if self.proc is not None:
            self.proc.kill()
        self._stderr.close()


class DynamixelHarness:
    """``vsd emulate dynamixel`` behind a pty in the soak's work directory; faults over its
    control socket (LINK.ctl)."""

    name = "dynamixel"

    def __init__(self, cfg, config_path: str, workdir: Path, light: bool):
        from vsd.drivers.dynamixel_control_table import VELOCITY_UNIT_RAD_S

        self.cfg = cfg
        self.link = str(workdir / "ptu")
        self.light = light
        o = cfg.robot.options
        self.ids = [int(i) for i in o.get("ids", [1, 2])]
        emu = o.get("emulator") or {}
        self.extra = []
        for spec in emu.get("initial_deg", []):
            self.extra += ["--initial-deg", str(spec)]
        self.extra += ["--rt-priority", str(int(emu.get("rt_priority", 70)))]  # hardware is never late
        self.proc = None
        self.starts = 0
        self.unit = VELOCITY_UNIT_RAD_S
        self.v_max = np.asarray(cfg.robot.limits.velocity, float)
        self.a_max = np.asarray(cfg.robot.limits.acceleration, float)
        self.a_halt = None
        self.rest_eps = 0.5 * VELOCITY_UNIT_RAD_S  # below one velocity unit: stopped

    def overrides(self) -> list[str]:
        return [f"robot.options.port='{self.link}'"]

    def start(self) -> None:
        from vsd.sim_drivers.dynamixel_emulator.launcher import EmulatorProcess

        self.proc = EmulatorProcess(self.link, self.ids, self.extra)
        self.starts += 1

    def pids(self) -> list[int]:
        return [self.proc.proc.pid] if self.proc is not None and self.proc.proc.poll() is None else []

    def _call(self, **req) -> dict:
        from vsd.sim_drivers.dynamixel_emulator.control import EmulatorControl

        with EmulatorControl(self.proc.control_path, timeout_s=3.0) as c:
            return c.call(**req)

    def inject(self, spec) -> None:
        n = spec.name
        if n in ("overload", "overheating"):
            self._call(op="hardware_error", id=self.ids[0], bits=spec.args["bits"])
        elif n == "bus_closed":
            self._call(op="close_bus")
        elif n == "watchdog_trip":
            self._call(op="trip_watchdog", id=None)
        elif n == "servo_silent":
            self._call(op="faults", id=spec.args["id"], no_reply_rate=1.0)
        elif n == "emulator_killed":
            os.kill(self.proc.proc.pid, signal.SIGKILL)
            self.proc.proc.wait(5.0)
            self.proc.stop()
        else:
            raise ValueError(f"dynamixel harness: unknown fault {n!r}")

    def clear(self, spec) -> None:
        n = spec.name
        if n == "servo_silent":
            self._call(op="clear_faults")
        elif n == "bus_closed":
            self._call(op="reopen_bus")
        elif n == "emulator_killed":
            self.start()
        # hardware errors and a tripped watchdog stay until the driver reboots / clears them

    def motion(self, since_mono_s: float) -> list[MotionSample]:
        try:
            rows = self._call(op="motion", since_s=since_mono_s)["rows"]
        except (OSError, RuntimeError, ConnectionError, ValueError):
            return []
        out = []
        for t, servos in rows:
            v = np.array([s[2] for s in servos], float) * self.unit
            own = any(s[3] == 0 or s[4] != 0 or s[5] == 0xFF for s in servos)
            out.append(MotionSample(t, t, v, "robot" if own else "daemon"))
        return out

    def close(self) -> None:
        if self.proc is not None:
            self.proc.stop()


class SimHarness:
    """The embedded simulated default: no emulator; motion is the daemon's own published
    command (its state messages), so only the daemon's view can be checked."""

    name = "sim"

    def __init__(self, cfg, config_path, workdir: Path, light: bool):
        self.cfg = cfg
        self.v_max = np.asarray(cfg.robot.limits.velocity, float)
        self.a_max = np.asarray(cfg.robot.limits.acceleration, float)
        self.a_halt = None
        self.rest_eps = 1e-6
        self.starts = 0
        self.states = lambda: []  # set by the runner: the observer's state messages

    def overrides(self) -> list[str]:
        return []

    def start(self) -> None:
        self.starts += 1

    def pids(self) -> list[int]:
        return []

    def inject(self, spec) -> None:
        raise ValueError(f"sim harness: no robot fault {spec.name!r}")

    def clear(self, spec) -> None:
        pass

    def motion(self, since_mono_s: float) -> list[MotionSample]:
        return [MotionSample(t, float(m["t_s"]), np.asarray(m["command"], float), "daemon")
                for t, m in self.states() if t > since_mono_s and "command" in m and "t_s" in m]

    def close(self) -> None:
        pass


HARNESSES = {"ur": URHarness, "dynamixel": DynamixelHarness, "sim": SimHarness}


# -- camera, vision process, zenoh ------------------------------------------------------------------
def camera_command(port: int, cmd: str, seconds: float = 0.0, timeout_s: float = 1.0) -> float:
    """Send one command to the sim camera's control port; returns when the camera took it
    (CLOCK_MONOTONIC s).  Raises TimeoutError if it did not answer."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(timeout_s)
        s.sendto(json.dumps({"cmd": cmd, "seconds": seconds}).encode(), ("127.0.0.1", port))
        try:
            reply = json.loads(s.recv(2048))
        except socket.timeout:
            raise TimeoutError(f"sim camera control port {port}: no reply to {cmd!r}") from None
    if not reply.get("ok"):
        raise RuntimeError(f"sim camera: {reply.get('error')}")
    return reply["t_ns"] * 1e-9


def _udp_inode(port: int) -> str | None:
    """The socket inode bound to 127.0.0.1:``port`` (UDP), from /proc/net/udp."""
    want = f"0100007F:{port:04X}"
    try:
        with open("/proc/net/udp") as f:
            next(f)
            for line in f:
                cols = line.split()
                if cols[1] == want:
                    return cols[9]
    except OSError:
        return None
    return None


def vision_pid(daemon_pid: int, camera_port: int) -> int | None:
    """The daemon's vision process: the child holding the sim camera's control socket (the
    vision and bus processes are both multiprocessing spawn children, alike in /proc)."""
    from vsd.soak.observers import children

    inode = _udp_inode(camera_port)
    if inode is None:
        return None
    target = f"socket:[{inode}]"
    for c in children(daemon_pid):
        try:
            fds = os.listdir(f"/proc/{c}/fd")
        except OSError:
            continue
        for fd in fds:
            try:
                if os.readlink(f"/proc/{c}/fd/{fd}") == target:
                    return c
            except OSError:
                pass
    return None


def freeze(pid: int, seconds: float) -> None:
    """SIGSTOP ``pid`` for ``seconds``, then SIGCONT (always)."""
    os.kill(pid, signal.SIGSTOP)
    try:
        time.sleep(seconds)
    finally:
        os.kill(pid, signal.SIGCONT)


INVALID_PAYLOADS = [  # (field, payload): each must be rejected and change nothing
    ("gain", "nan"), ("gain", "-1"), ("gain", "1e400"), ("gain", "01"), ("gain", '{"bogus": 1}'),
    ("limits", '{"velocity": [1e-320, 1, 1, 1, 1, 1]}'), ("limits", "[1, 2"),
    ("target_lost_timeout_s", " " * 9000 + "0.5"), ("desired_features", "[[1, 2]]"),
    ("law", "no-such-law"), ("no_such_field", "1"), ("gain", b"\xff\xfe"),
]


def flood(observer, rate_hz: float, seconds: float, valid: bool, valid_value: str,
          stop_event: threading.Event, started=None) -> int:
    """Put setpoints at ``rate_hz`` for ``seconds`` (or until ``stop_event``); returns how many.
    Valid: ``target_lost_timeout_s`` to its current value (harmless); invalid: cycling through
    :data:`INVALID_PAYLOADS`.  ``started(t)`` is called with the CLOCK_MONOTONIC time of the first
    put (the publishers are declared before it)."""
    period = 1.0 / rate_hz
    items = [("target_lost_timeout_s", valid_value)] if valid else INVALID_PAYLOADS
    pubs = {field: observer.publisher(field) for field, _ in items}
    n = 0
    t0 = time.monotonic()
    if started is not None:
        started(t0)
    t_end = t0 + seconds
    nxt = t0
    try:
        while time.monotonic() < t_end and not stop_event.is_set():
            field, payload = items[n % len(items)]
            pubs[field].put(payload)
            n += 1
            nxt += period
            delay = nxt - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            elif delay < -0.05:
                nxt = time.monotonic()  # fell behind: do not burst to catch up
    finally:
        for p in pubs.values():
            try:
                p.undeclare()
            except Exception:
                pass
    return n
