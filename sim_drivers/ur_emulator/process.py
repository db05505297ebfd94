"""Start the emulator as a child process and stop it by PID (tests, benchmarks, the driver's
``start_emulator`` option).  ``with emulator_process("127.0.0.51") as proc: ...``"""

from __future__ import annotations

import contextlib
import os
import select
import signal
import socket
import subprocess
import sys
import time

from vsd.errors import HardwareError


EMULATOR_PORTS = (30004, 29999, 30003, 30200)


def free_loopback_address(first: int, count: int = 32) -> str:
    """A 127.0.0.N (N in [first, first + count)) whose emulator ports are all free right now.

    The ports are fixed, so concurrent test sessions on one machine must not share an address;
    the scan starts at an offset from this process's PID to make collisions unlikely."""
    start = os.getpid() % count
    for k in range(count):
        address = f"127.0.0.{first + (start + k) % count}"
        socks = []
        try:
            for port in EMULATOR_PORTS:
                socks.append(socket.create_server((address, port)))
        except OSError:
            continue
        finally:
            for sock in socks:
                sock.close()
        return address
    raise HardwareError(f"no free loopback address in 127.0.0.{first}..{first + count - 1}")


class EmulatorProcess:
    def __init__(self, address: str, args: list[str] | None = None, ready_timeout_s: float = 15.0,
                 stderr=None):
        self.address = address
        # -P: a vsd/ folder in the working directory must not shadow the installed package
        cmd = [sys.executable, "-P", "-m", "vsd.sim_drivers.ur_emulator", "--address", address,
               "--parent-pid", str(os.getpid()), *(args or [])]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=stderr, stdin=subprocess.DEVNULL)
        deadline = time.monotonic() + ready_timeout_s
        line = b""
        try:
            while time.monotonic() < deadline:
                r, _, _ = select.select([self.proc.stdout], [], [], 0.1)
                if r:
                    line = self.proc.stdout.readline()
                    if line.startswith(b"READY"):
                        return
                    if not line:
                        break
                if self.proc.poll() is not None:
                    break
            raise HardwareError(f"ur emulator at {address} did not become ready "
                                f"(exit code {self.proc.poll()}, last output {line!r})")
        except BaseException:
            self.kill()
            raise

    @property
    def pid(self) -> int:
        return self.proc.pid

    def kill(self, timeout_s: float = 3.0) -> None:
        """SIGTERM by PID, then SIGKILL if it does not exit in ``timeout_s``."""
        if self.proc.poll() is None:
            try:
                os.kill(self.proc.pid, signal.SIGTERM)
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                os.kill(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=timeout_s)
            except ProcessLookupError:
                pass
        if self.proc.stdout is not None:
            self.proc.stdout.close()


@contextlib.contextmanager
def emulator_process(address: str, args: list[str] | None = None, **kw):
    proc = EmulatorProcess(address, args, **kw)
    try:
        yield proc
    finally:
        proc.kill()
