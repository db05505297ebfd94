"""ur-rtde in a child process: a crash of the vendor library is a lost link, not a dead daemon.

Why: ur-rtde 1.6.5's ``RTDEControlInterface::receiveCallback`` reconnects by itself, on its own
receive thread, when the stream fails.  Its ``should_reconnect`` flag is never reset, so once a
controller accepts again at once (a network blip; the emulator's ``drop_connections
refuse_s=0``) that thread reconnects and re-uploads the control script over and over, each time
starting another receive thread while the first keeps looping on the same socket.  Measured here
without any code of ours in the way (ur-rtde alone, one dropped connection): 6 script uploads
in under a second, then SIGSEGV in ``RTDE::isDataAvailable`` (also 6 of 8 runs through the
driver).  Nothing in-process can stop that thread safely, so the pair of interfaces lives in
its own process: when the link is lost the driver kills it (which also ends the storm of
uploads), and a crash becomes "ur-rtde crashed (SIGSEGV)" plus the usual reconnect.

Side effects, all wanted: ur-rtde's constructors and destructors (which hold the GIL for up
to 1 s) no longer freeze the daemon's threads; every reconnect gets fresh objects and whatever
they leak goes with the process.

Protocol: ``CHANNELS`` AF_UNIX SOCK_SEQPACKET pairs made by the parent, one served by each
thread of the child, so a blocking call (speedStop, setWatchdog) on one thread never delays the
control thread's calls on another.  A request is a pickled ``(target, method, args)`` with
target "c" (RTDEControlInterface), "r" (RTDEReceiveInterface) or "link" (``snapshot``,
``status``, ``connected``, ``exit``); a reply is ``(True, value)`` or ``(False, exc type name,
text)``.  The child exits when any channel closes (the daemon died: the controller's watchdog
stops the arm as for a killed daemon).
"""

from __future__ import annotations

import json
import logging
import os
import pickle
import select
import signal
import socket
import subprocess
import sys
import threading
import time
import types

from vsd.errors import HardwareError, Timeout

log = logging.getLogger("vsd.drivers.ur")

CHANNELS = 4  # control thread, supervisor, the caller of open/close/reenable, one spare
MAX_MESSAGE = 1 << 16
# A call of ours that takes longer means a hung ur-rtde (its blocking calls wait without a
# timeout for the script's reply): the child is killed and the link is lost.  The longest
# legitimate call, speedStop from full speed at the lowest stop acceleration, is under 2 s.
RPC_TIMEOUT_S = 10.0
# Shorter bounds for the supervisor's quick blocking calls, which a control connection that
# ended under ur-rtde (it reconnects by itself) left waiting for a script reply that never came
# (measured: setWatchdog hung the full 10 s after a dropped connection).  10x their longest
# legitimate wait measured (setWatchdog under load: 198 ms).  speedStop keeps RPC_TIMEOUT_S: with
# 200 ms of stream latency it took over 3 s (vsd soak, fault "latency").
CALL_TIMEOUT_S = {"setWatchdog": 2.0, "kickWatchdog": 2.0, "isProgramRunning": 2.0}
CONNECTED_FRESH_NS = 1_000_000  # a snapshot's "connected" stands for 1 ms (half a UR e-Series cycle)
SETTINGS_FIELDS = ("host", "upper_range_registers", "remote_control_check", "rtde_thread_priority",
                   "supervisor_priority", "tcp_nodelay", "connect_timeout_s", "rtde_thread_nice")


def signal_name(returncode: int | None) -> str:
    if returncode is None:
        return "running"
    if returncode < 0:
        try:
            return signal.Signals(-returncode).name
        except ValueError:
            return f"signal {-returncode}"
    return f"exit code {returncode}"


class _Interface:
    """A ur-rtde interface in the child, called by method name like the real object."""

    def __init__(self, link: "RemoteLink", target: str):
        self._link = link
        self._target = target

    def __getattr__(self, name: str):
        if name.startswith("_"):
            raise AttributeError(name)
        call = self._link.call
        target = self._target
        return lambda *args: call(target, name, args)


class RemoteLink:
    """One connected pair of ur-rtde interfaces, in a child process (see the module docstring).

    ``control`` and ``receive`` take the same calls as the ur-rtde objects; ``snapshot`` and
    ``status_codes`` batch a cycle's reads into one round trip."""

    reusable = False  # a lost one is replaced by a new process, never reconnected

    def __init__(self, proc: subprocess.Popen, socks: list[socket.socket]):
        self.proc = proc
        self._socks = socks
        self._locks = [threading.Lock() for _ in socks]
        self._assign_lock = threading.Lock()
        self._by_thread: dict[int, int] = {}
        self._dead = False
        self._connected_at = (False, 0)  # (connected, monotonic ns) from the last snapshot
        self.control = _Interface(self, "c")
        self.receive = _Interface(self, "r")

    @property
    def pid(self) -> int:
        return self.proc.pid

    @classmethod
    def spawn(cls, settings, rate_hz: float, timeout_s: float) -> "RemoteLink":
        """Start the child, which probes the controller and builds the pair; HardwareError with
        the child's own reason, or Timeout after ``timeout_s`` (the child is killed then)."""
        parents, children = [], []
        for _ in range(CHANNELS):
            a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
            parents.append(a)
            children.append(b)
        opts = {k: getattr(settings, k) for k in SETTINGS_FIELDS}
        opts["rate_hz"] = float(rate_hz)
        fds = [s.fileno() for s in children]
        # -P: a vsd/ folder in the working directory must not shadow the installed package
        cmd = [sys.executable, "-P", "-m", "vsd.drivers.ur_arm.rtde_process", json.dumps(opts),
               ",".join(map(str, fds))]
        try:
            proc = subprocess.Popen(cmd, pass_fds=fds, stdin=subprocess.DEVNULL, start_new_session=False)
        except OSError as exc:
            for s in parents + children:
                s.close()
            raise HardwareError(f"ur: cannot start the ur-rtde process: {exc}") from None
        for s in children:
            s.close()
        for s in parents:
            s.settimeout(RPC_TIMEOUT_S)  # once: every round trip's bound (call)
        link = cls(proc, parents)
        deadline = time.monotonic() + timeout_s
        try:
            while True:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise Timeout(f"ur: connecting to {settings.host} took longer than {timeout_s:g} s")
                ready, _, _ = select.select([parents[0]], [], [], min(left, 0.1))
                if ready:
                    data = parents[0].recv(MAX_MESSAGE)
                    if not data:
                        raise HardwareError(f"ur: the ur-rtde process for {settings.host} ended while "
                                            f"connecting ({signal_name(proc.wait(1.0))})")
                    msg = pickle.loads(data)
                    if msg[0] == "ready":
                        return link
                    raise HardwareError(msg[1])
                if proc.poll() is not None:
                    raise HardwareError(f"ur: the ur-rtde process for {settings.host} ended while "
                                        f"connecting ({signal_name(proc.returncode)})")
        except BaseException:
            link.kill()
            raise

    # -- calls ---------------------------------------------------------------------------
    def _channel(self) -> int:
        tid = threading.get_ident()
        k = self._by_thread.get(tid)
        if k is None:
            with self._assign_lock:
                k = self._by_thread.setdefault(tid, len(self._by_thread) % len(self._socks))
        return k

    def call(self, target: str, method: str, args: tuple = ()):
        """``method(*args)`` on the child's ``target``; RuntimeError if the child is gone, hung
        or the call raised there (ValueError stays ValueError, as from ur-rtde itself)."""
        if self._dead:
            raise RuntimeError(f"the ur-rtde process is gone ({self.death()})")
        k = self._channel()
        sock = self._socks[k]
        bound_s = CALL_TIMEOUT_S.get(method)  # None: the channel's RPC_TIMEOUT_S (the hot path)
        with self._locks[k]:
            try:
                if bound_s is not None:
                    sock.settimeout(bound_s)
                sock.send(pickle.dumps((target, method, args), protocol=pickle.HIGHEST_PROTOCOL))
                data = sock.recv(MAX_MESSAGE)
            except socket.timeout:
                self.kill()
                raise RuntimeError(f"the ur-rtde process did not answer {method} within "
                                   f"{bound_s or RPC_TIMEOUT_S:g} s (killed)") from None
            except OSError as exc:
                self._dead = True
                raise RuntimeError(f"the ur-rtde process is gone ({exc.strerror or exc})") from None
            finally:
                if bound_s is not None and not self._dead:
                    try:
                        sock.settimeout(RPC_TIMEOUT_S)
                    except OSError:
                        pass
        if not data:
            self._dead = True
            raise RuntimeError(f"the ur-rtde process is gone ({self.death()})")
        reply = pickle.loads(data)
        if reply[0]:
            return reply[1]
        raise (ValueError if reply[1] == "ValueError" else RuntimeError)(reply[2])

    def snapshot(self) -> tuple:
        """(timestamp s, TCP pose [6], TCP speed [6], q [6], qd [6], robot mode, safety mode,
        runtime state, both interfaces connected) from the receive interface, in one round
        trip.  The last element answers ``connected()`` for ``CONNECTED_FRESH_NS`` after."""
        snap = self.call("link", "snapshot")
        self._connected_at = (snap[8], time.monotonic_ns())
        return snap

    def status_codes(self) -> tuple[int, int, int]:
        """(robot mode, safety mode, runtime state)."""
        return self.call("link", "status")

    def connected(self) -> bool:
        if self._dead:
            return False
        value, at_ns = self._connected_at
        if time.monotonic_ns() - at_ns < CONNECTED_FRESH_NS:
            # this cycle's snapshot said so (had the child died, that round trip would have
            # failed): no second round trip and no waitpid per control cycle
            return value
        if self.proc.poll() is not None:
            return False
        try:
            return bool(self.call("link", "connected"))
        except (RuntimeError, ValueError):
            return False

    def death(self) -> str | None:
        """How the child ended ("ur-rtde crashed (SIGSEGV)", ...), None while it runs."""
        code = self.proc.poll()
        if code is None and self._dead:
            try:  # its channels closed: it is exiting, the code comes within moments
                code = self.proc.wait(0.5)
            except subprocess.TimeoutExpired:
                return None
        if code is None:
            return None
        if code < 0 and -code not in (signal.SIGKILL, signal.SIGTERM):
            return f"ur-rtde crashed ({signal_name(code)})"
        return f"ur-rtde process ended ({signal_name(code)})"

    # -- ending ----------------------------------------------------------------------------
    def abandon(self) -> None:
        """Declare the link lost now, from any thread, without waiting: SIGKILL the child and
        answer ``connected()`` False from here on (the supervisor then disposes of it, which
        reaps the child, and reconnects with fresh objects)."""
        self._dead = True
        if self.proc.poll() is None:
            try:
                self.proc.kill()
            except OSError:
                pass

    def kill(self) -> None:
        """SIGKILL the child at once (a lost link: its ur-rtde may be reconnecting by itself),
        reap it and close the channels."""
        self.abandon()
        try:
            self.proc.wait(2.0)
        except subprocess.TimeoutExpired:
            pass
        self._close_socks()

    def _close_socks(self) -> None:
        for s in self._socks:
            try:
                s.close()
            except OSError:
                pass

    def dispose(self) -> None:
        """End the child: a clean disconnect of both interfaces while it answers (close), else
        SIGKILL.  A lost link is killed without waiting: its ur-rtde may be reconnecting and
        re-uploading the control script by itself (the module docstring)."""
        if not self._dead and self.proc.poll() is None and self.connected():
            try:
                self.call("link", "exit")
            except (RuntimeError, ValueError):
                pass
            try:
                self.proc.wait(3.0)
            except subprocess.TimeoutExpired:
                pass
        self.kill()


# -- the child ----------------------------------------------------------------------------
def _disconnect(obj) -> None:
    try:
        obj.disconnect()
    except Exception:  # noqa: BLE001 - the child exits next either way
        pass


def _serve(sock: socket.socket, link, priority: int) -> None:
    """Answer one channel's requests until it closes (then the whole child exits)."""
    if priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except (OSError, AttributeError):
            pass
    r, c = link.receive, link.control
    while True:
        try:
            data = sock.recv(MAX_MESSAGE)
        except OSError:
            data = b""
        if not data:
            os._exit(0)  # the daemon is gone (or closed us): no destructors, no 0.5 s sleeps
        target, method, args = pickle.loads(data)
        try:
            if target == "link":
                if method == "snapshot":
                    value = (r.getTimestamp(), r.getActualTCPPose(), r.getActualTCPSpeed(), r.getActualQ(),
                             r.getActualQd(), r.getRobotMode(), r.getSafetyMode(), r.getRuntimeState(),
                             bool(r.isConnected()) and bool(c.isConnected()))
                elif method == "status":
                    value = (r.getRobotMode(), r.getSafetyMode(), r.getRuntimeState())
                elif method == "connected":
                    value = bool(r.isConnected()) and bool(c.isConnected())
                elif method == "exit":
                    # each disconnect waits ~0.5 s inside ur-rtde (measured): both at once.  (The
                    # thread stacks Link.dispose avoids under the daemon's mlockall do not apply:
                    # this child locks no memory and exits next.)
                    ends = [threading.Thread(target=_disconnect, args=(obj,), daemon=True) for obj in (c, r)]
                    for t in ends:
                        t.start()
                    for t in ends:
                        t.join(2.0)
                    sock.send(pickle.dumps((True, None)))
                    os._exit(0)
                else:
                    raise RuntimeError(f"no link call {method!r}")
            else:
                value = getattr(c if target == "c" else r, method)(*args)
            reply = (True, value)
        except Exception as exc:  # handed to the caller
            reply = (False, type(exc).__name__, str(exc))
        try:
            sock.send(pickle.dumps(reply, protocol=pickle.HIGHEST_PROTOCOL))
        except OSError:
            os._exit(0)


def main(argv: list[str]) -> int:
    """The child: ``rtde_process.py OPTIONS_JSON FD,FD,...``."""
    from .link import construct_link

    # The daemon orchestrates the end (speedStop, stopScript, disconnect): a SIGTERM or Ctrl-C
    # sent to the whole group must not end this child first.  It exits when the daemon does.
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:  # ur-rtde's threads inherit this thread's policy: never the spawning thread's FIFO
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (OSError, AttributeError):
        pass
    opts = json.loads(argv[0])
    socks = [socket.socket(fileno=int(fd)) for fd in argv[1].split(",")]
    settings = types.SimpleNamespace(**{k: opts[k] for k in SETTINGS_FIELDS})
    if settings.rtde_thread_nice:
        # inherited by the threads ur-rtde starts below (Linux: nice is per thread)
        try:
            os.setpriority(os.PRIO_PROCESS, 0, int(settings.rtde_thread_nice))
        except OSError:
            log.info("ur: cannot set ur-rtde's threads to nice %d", settings.rtde_thread_nice)
    try:
        link = construct_link(settings, opts["rate_hz"], [], probe=False)  # the parent probed
    except Exception as exc:  # HardwareError with its reason, or ur-rtde's own
        text = str(exc) if isinstance(exc, HardwareError) else f"ur: connecting to {settings.host}: {exc}"
        try:
            socks[0].send(pickle.dumps(("error", text)))
        except OSError:
            pass
        os._exit(3)
    # Each channel's thread runs at the supervisor's priority: the threads that wait on it run
    # at that priority or above (the control thread), and ur-rtde's own threads were made by
    # now at their own (construct_link), so they do not inherit this.
    priority = int(settings.supervisor_priority)
    for sock in socks[1:]:
        threading.Thread(target=_serve, args=(sock, link, priority), daemon=True).start()
    socks[0].send(pickle.dumps(("ready", os.getpid())))
    _serve(socks[0], link, priority)
    return 0


if __name__ == "__main__":
    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s")
    sys.exit(main(sys.argv[1:]))
