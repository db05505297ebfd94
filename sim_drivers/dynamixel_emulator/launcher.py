"""Start the emulator as a child process and wait until its pty is ready (tests, configs).

A separate process, not a thread: the host side (dynamixel-sdk) spins in Python while it
waits for replies, and an in-process emulator thread would then only run at GIL switch
intervals (5 ms), which no real bus does.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from contextlib import contextmanager

from vsd.sim_drivers.dynamixel_emulator.control import EmulatorControl


class EmulatorProcess:
    """A running emulator: ``link`` to open, ``control()`` for fault injection, ``stop()``."""

    def __init__(self, link: str, ids=(1, 2), extra_args=(), ready_timeout_s: float = 10.0):
        self.link = link
        self.control_path = link + ".ctl"
        # -P: a vsd/ folder in the working directory must not shadow the installed package
        cmd = [sys.executable, "-P", "-m", "vsd.sim_drivers.dynamixel_emulator", "--link", link,
               "--ids", ",".join(str(i) for i in ids), *extra_args]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        line = ""
        deadline = time.monotonic() + ready_timeout_s
        os.set_blocking(self.proc.stdout.fileno(), False)
        while time.monotonic() < deadline:
            chunk = self.proc.stdout.readline()
            if chunk:
                line += chunk
                if "ready" in line:
                    break
            elif self.proc.poll() is not None:
                break
            else:
                time.sleep(0.01)
        if "ready" not in line:
            err = ""
            if self.proc.poll() is not None:  # it exited: its stderr says why (argparse, link in use)
                try:
                    err = self.proc.stderr.read() or ""
                except (OSError, ValueError):
                    pass
            self._ctl = None
            self.stop()
            last = [x for x in (line + err).strip().splitlines() if x.strip()][-1:] or ["no output"]
            raise RuntimeError(f"dynamixel emulator did not start: {last[0][:300]}")
        self.ready_line = line.strip()
        self._ctl: EmulatorControl | None = None

    def control(self) -> EmulatorControl:
        if self._ctl is None:
            self._ctl = EmulatorControl(self.control_path)
        return self._ctl

    def stop(self) -> None:
        if self._ctl_open():
            self._ctl.close()
            self._ctl = None
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        for f in (self.proc.stdout, self.proc.stderr):
            try:
                f.close()
            except (OSError, ValueError):
                pass

    def _ctl_open(self) -> bool:
        return getattr(self, "_ctl", None) is not None


@contextmanager
def running_emulator(link: str, ids=(1, 2), extra_args=()):
    emu = EmulatorProcess(link, ids, extra_args)
    try:
        yield emu
    finally:
        emu.stop()
