"""Run the real daemon (``vsd run`` on simulated hardware) as a child process for integration
tests, and raw zenoh client sessions to talk to it.  Every process is killed by PID in stop()."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import zenoh

# Lighter than the production default on the shared 2-core test machine: no SCHED_FIFO and no
# busy-wait spin (the behaviour under test does not depend on realtime scheduling).
TEST_OVERRIDES = ["runtime.fifo_priority=0", "runtime.spin_us=0.0", "runtime.progress='never'"]


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def client_session(endpoint: str, config_file: str | Path | None = None, timeout_s: float = 3.0):
    """A raw zenoh client session to ``endpoint`` (ZError if it cannot connect)."""
    conf = zenoh.Config.from_file(str(config_file)) if config_file else zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("connect/timeout_ms", str(int(timeout_s * 1000)))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


def get_json(session, key: str, payload: bytes | str | None = None, timeout_s: float = 2.0):
    """The first OK reply to a get, parsed as JSON (None when nothing answered)."""
    kw = {"timeout": timeout_s}
    if payload is not None:
        kw["payload"] = payload
    for r in session.get(key, **kw):
        if r.ok is not None:
            return json.loads(r.ok.payload.to_bytes())
    return None


class DaemonProcess:
    """``vsd run`` with ``--set`` overrides, stdout/stderr captured to files in ``workdir``."""

    def __init__(self, workdir: Path, overrides: list[str], env: dict | None = None, duration_s: float = 90.0,
                 config: str | None = None):
        self.workdir = Path(workdir)
        self.overrides = TEST_OVERRIDES + list(overrides)
        self.env = env
        self.duration_s = duration_s
        self.config = config
        self.proc: subprocess.Popen | None = None
        self.stdout_path = self.workdir / "daemon.out"
        self.stderr_path = self.workdir / "daemon.err"

    def argv(self) -> list[str]:
        argv = [sys.executable, "-m", "vsd.cli.main", "run", "--duration", str(self.duration_s)]
        if self.config:
            argv += ["--config", self.config]
        for o in self.overrides:
            argv += ["--set", o]
        return argv

    def start(self) -> "DaemonProcess":
        env = dict(os.environ)
        env.pop("NOTIFY_SOCKET", None)
        env.pop("WATCHDOG_USEC", None)
        env.pop("WATCHDOG_PID", None)
        env.update(self.env or {})
        self._out = open(self.stdout_path, "wb")
        self._err = open(self.stderr_path, "wb")
        self.proc = subprocess.Popen(self.argv(), stdout=self._out, stderr=self._err, stdin=subprocess.DEVNULL,
                                     env=env, cwd=str(self.workdir))
        return self

    def connect(self, endpoint: str, config_file: str | Path | None = None, timeout_s: float = 40.0):
        """A client session to the daemon once it listens (it may take a while to start on a
        loaded machine); raises if the daemon exits or never listens."""
        deadline = time.monotonic() + timeout_s
        while True:
            if self.proc.poll() is not None:
                raise AssertionError(f"daemon exited with {self.proc.returncode}: {self.stderr()[-2000:]}")
            try:
                return client_session(endpoint, config_file, timeout_s=1.0)
            except zenoh.ZError:
                if time.monotonic() > deadline:
                    raise AssertionError(f"daemon not listening on {endpoint} after {timeout_s} s: "
                                         f"{self.stderr()[-2000:]}") from None
                time.sleep(0.2)

    def wait_ready(self, session, name: str = "sim", timeout_s: float = 40.0) -> dict:
        """Poll the status queryable through ``session`` until the daemon answers and its control
        loop cycles (the bus process answers first; on a loaded machine the first control cycle
        can come seconds later, and setpoints take effect only then)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise AssertionError(f"daemon exited with {self.proc.returncode}: {self.stderr()[-2000:]}")
            st = get_json(session, f"vsd/{name}/status", timeout_s=0.5)
            # no "timing": the bus process answered without the control process's status record
            if st is not None and st.get("timing", {}).get("cycles", 0) > 0:
                return st
            time.sleep(0.1)
        raise AssertionError(f"daemon did not answer within {timeout_s} s: {self.stderr()[-2000:]}")

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def terminate(self, timeout_s: float = 15.0) -> int:
        """SIGTERM, wait; SIGKILL if it does not exit.  Returns the exit code."""
        if self.proc is None:
            return 0
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        for f in (self._out, self._err):
            f.close()
        return self.proc.returncode

    def stop(self) -> int:
        return self.terminate()

    def stderr(self) -> str:
        try:
            return self.stderr_path.read_text(errors="replace")
        except OSError:
            return ""

    def stdout(self) -> str:
        try:
            return self.stdout_path.read_text(errors="replace")
        except OSError:
            return ""
