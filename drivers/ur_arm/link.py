"""The RTDE link: probing the controller, building one pair of ur-rtde interfaces within a
deadline, tuning their threads and sockets, and naming what happened when a link is lost.

ur-rtde's constructors hold the GIL and can block (ur-rtde-notes.md section 6), so they run
in a helper thread with a deadline; a raw-socket probe of the RTDE port precedes every
constructor so a dead or silent controller costs a bounded connect timeout, not a frozen
interpreter.
"""

from __future__ import annotations

import logging
import os
import socket
import struct
import threading
import time

from vsd.errors import HardwareError, Timeout

log = logging.getLogger("vsd.drivers.ur")


def probe_rtde(host: str, timeout_s: float) -> None:
    """Raw-socket check that the RTDE server answers the handshake *and streams* (HardwareError
    if not), within ``timeout_s``.

    ur-rtde's constructors hold the GIL and wait without a timeout for the first data package,
    so a controller that accepts but never streams would freeze the whole interpreter; this
    probe (protocol v2, a one-field output recipe at 10 Hz, start, one data package) catches
    it before ur-rtde is called.
    """
    deadline = time.monotonic() + timeout_s

    def package(sock, buf: bytearray) -> tuple[int, bytes]:
        while True:
            if len(buf) >= 3:
                size, ptype = struct.unpack_from(">HB", buf)
                if len(buf) >= size:
                    payload = bytes(buf[3:size])
                    del buf[:size]
                    return ptype, payload
            sock.settimeout(max(0.001, deadline - time.monotonic()))
            chunk = sock.recv(4096)
            if not chunk:
                raise ConnectionError("connection closed")
            buf += chunk

    def request(sock, buf, ptype: str, payload: bytes) -> bytes:
        sock.sendall(struct.pack(">HB", len(payload) + 3, ord(ptype)) + payload)
        rtype, reply = package(sock, buf)
        if rtype != ord(ptype) or not reply or reply[0] == 0:
            raise ConnectionError(f"{ptype} request refused ({chr(rtype)} {reply[:40]!r})")
        return reply

    streaming = False
    try:
        with socket.create_connection((host, 30004), timeout=timeout_s) as sock:
            buf = bytearray()
            request(sock, buf, "V", struct.pack(">H", 2))
            request(sock, buf, "O", struct.pack(">d", 10.0) + b"timestamp")
            request(sock, buf, "S", b"")
            streaming = True
            while True:
                ptype, _ = package(sock, buf)
                if ptype == ord("U"):
                    return
    except (OSError, ConnectionError, struct.error) as exc:
        raise HardwareError(f"ur: RTDE server {host}:30004 {probe_failure(exc, timeout_s, streaming)}") from None


def probe_failure(exc: BaseException, timeout_s: float, streaming: bool) -> str:
    """What a failed probe means, in words an operator can act on (``streaming``: the
    handshake had completed)."""
    if isinstance(exc, ConnectionRefusedError):
        return "refused the connection (no controller listening: powered off, restarting or gone)"
    if isinstance(exc, (socket.timeout, TimeoutError)):
        if streaming:
            return f"does not stream: no data within {timeout_s:.2g} s of the start (controller stalled)"
        return f"does not answer within {timeout_s:.2g} s (host unreachable, or the controller is frozen)"
    if isinstance(exc, (ConnectionResetError, BrokenPipeError)) or "connection closed" in str(exc):
        return "closed the connection " + ("while streaming" if streaming else "during the handshake")
    return f"does not answer and stream: {exc}"


def on_fifo_thread() -> bool:
    """True on a SCHED_FIFO/SCHED_RR thread (Linux: pid 0 is the calling thread)."""
    try:
        return os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR)
    except (OSError, AttributeError):
        return False


def set_thread_fifo(priority: int) -> bool:
    """SCHED_FIFO ``priority`` for the calling thread; False (unchanged) for 0 or without the right."""
    if priority <= 0:
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return True
    except (OSError, AttributeError):
        log.info("ur: cannot run the supervisor at SCHED_FIFO %d", priority)
        return False


def set_thread_other() -> None:
    """Back to SCHED_OTHER for the calling thread."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (OSError, AttributeError):
        pass


def thread_ids() -> set[int]:
    try:
        return {int(t) for t in os.listdir("/proc/self/task")}
    except OSError:
        return set()


def raise_threads(tids: set[int], priority: int) -> None:
    """SCHED_FIFO for ur-rtde's own receive threads (1.6.5 leaves them SCHED_OTHER).  Every
    blocking ur-rtde command (setWatchdog, speedStop) and a realtime one after it (speedL)
    waits for the script's status that these threads deliver: at SCHED_OTHER on a loaded
    machine that wait took up to 198 ms (the watchdog tripped).  They poll the socket every
    0.1 ms: measured 25 % of a core for the connected driver at FIFO against 10 % at
    SCHED_OTHER, and in the whole daemon on a loaded 2-core machine they starved its
    SCHED_OTHER vision process (no convergence): off by default.  Without the right: unchanged."""
    if priority <= 0:
        return
    for tid in tids:
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
        except (OSError, AttributeError):
            log.info("ur: cannot raise ur-rtde thread %d to SCHED_FIFO %d", tid, priority)
            return


def open_fds() -> set[int]:
    try:
        return {int(f) for f in os.listdir("/proc/self/fd")}
    except OSError:
        return set()


def disable_nagle(fds: set[int], port: int) -> int:
    """TCP_NODELAY on the new sockets connected to ``port``: ur-rtde 1.6.5 leaves Nagle on for
    its RTDE sockets, so a command waits for the controller's ACK (piggybacked on its next data
    package): up to one controller period of added latency (measured with vsd bench ur)."""
    done = 0
    for fd in fds:
        try:
            s = socket.socket(fileno=os.dup(fd))
        except OSError:
            continue  # not a socket
        try:
            if s.type == socket.SOCK_STREAM and s.getpeername()[1] == port:
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                done += 1
        except (OSError, IndexError, TypeError):
            pass
        finally:
            s.close()  # closes the duplicate only
    return done


class Link:
    """One connected pair of ur-rtde interfaces, in this process (``rtde_process = false``; the
    default puts them in a child process: rtde_process.RemoteLink, the same calls)."""

    reusable = True  # a lost one is reconnected (reconnect_link), not rebuilt

    def __init__(self, control, receive):
        self.control = control
        self.receive = receive

    def snapshot(self) -> tuple:
        """(timestamp s, TCP pose [6], TCP speed [6], q [6], qd [6], robot mode, safety mode,
        runtime state, None) from the receive interface (RemoteLink's last element says whether
        both are connected; ``connected()`` asks here)."""
        r = self.receive
        return (r.getTimestamp(), r.getActualTCPPose(), r.getActualTCPSpeed(), r.getActualQ(),
                r.getActualQd(), r.getRobotMode(), r.getSafetyMode(), r.getRuntimeState(), None)

    def status_codes(self) -> tuple[int, int, int]:
        """(robot mode, safety mode, runtime state)."""
        r = self.receive
        return r.getRobotMode(), r.getSafetyMode(), r.getRuntimeState()

    def death(self) -> str | None:
        return None  # in this process: a crash of ur-rtde is the daemon's

    def connected(self) -> bool:
        try:
            return bool(self.receive.isConnected()) and bool(self.control.isConnected())
        except Exception:
            return False

    def abandon(self) -> None:
        """A call found the connection ended (rtde_process.RemoteLink.abandon ends its child at
        once).  In this process ur-rtde's objects cannot be ended from here: nothing to do, the
        supervisor notices the loss through ``connected()``."""

    def dispose(self) -> None:
        """Disconnect both interfaces, one after the other on the calling thread (each ur-rtde
        disconnect sleeps 0.5 s, with the GIL released).  Not on two helper threads: under the
        daemon's mlockall(MCL_FUTURE) a thread started while others still run needs a new
        8 MiB stack, resident for good (glibc keeps freed stacks for reuse): measured +8 MB RSS
        at the first lost link with them, none without.

        The objects themselves must not be destroyed while a link is in use: ur-rtde's
        destructor disconnects again and holds the GIL for those 0.5 s, freezing every thread,
        so the driver reconnects them (reconnect_link), destroys the ones it cannot reuse only
        while no link is up (the arm cannot move then; URArm._destroy_retired) and at
        ``close()``."""
        for obj in (self.control, self.receive):
            if obj is not None:
                try:
                    obj.disconnect()
                except Exception:
                    pass


def describe_loss(host: str, last_data_age_s: float | None, probe_timeout_s: float,
                  death: str | None = None) -> str:
    """Why a link that was up is now down: ur-rtde's process died (``death``, from
    RemoteLink.death), the stream went silent (ur-rtde gives up after 2.5 s without data) or
    the connection closed, and whether the controller still answers (a raw probe of its RTDE
    port, bounded by ``probe_timeout_s``)."""
    if death is not None:
        what = f"RTDE link lost: {death}"
    elif last_data_age_s is not None and last_data_age_s > 1.0:
        what = f"RTDE stream lost: no data for {last_data_age_s:.1f} s"
    else:
        what = "RTDE stream lost: the controller closed the connection"
    try:
        probe_rtde(host, probe_timeout_s)
    except HardwareError as exc:
        return f"{what}; controller gone: its RTDE port {str(exc).split(':30004 ', 1)[-1]}"
    return f"{what}; the controller still answers (its connection was dropped)"


def rtde_flags(settings) -> int:
    import rtde_control

    F = rtde_control.RTDEControlInterface.Flags
    flags = int(F.FLAG_UPLOAD_SCRIPT)
    if settings.upper_range_registers:
        flags |= int(F.FLAG_UPPER_RANGE_REGISTERS)
    if not settings.remote_control_check:
        flags |= int(F.FLAG_DISABLE_REMOTE_CONTROL_CHECK)
    return flags


def construct_link(settings, rate_hz: float, retired: list, probe: bool = True) -> Link:
    """Build one link.  Blocking, holds the GIL inside ur-rtde: helper threads only.  A half
    built pair goes to ``retired`` (ur-rtde objects are destroyed only at close, see Link).
    ``probe``: probe the controller first (the ur-rtde process skips it: its parent probed)."""
    import rtde_control
    import rtde_receive

    st = settings
    if probe:
        probe_rtde(st.host, min(0.8 * st.connect_timeout_s, 2.0))  # inside the connect deadline
    threads_before = thread_ids()
    fds_before = open_fds()
    try:
        receive = rtde_receive.RTDEReceiveInterface(st.host, rate_hz, [], False, st.upper_range_registers, 0)
    except RuntimeError as exc:
        raise HardwareError(f"ur: RTDE receive interface to {st.host}: {exc}") from None
    try:
        control = rtde_control.RTDEControlInterface(st.host, rate_hz, rtde_flags(st))
    except (RuntimeError, ValueError) as exc:
        try:
            receive.disconnect()
        except Exception:
            pass
        retired.append(Link(None, receive))
        raise HardwareError(f"ur: RTDE control interface to {st.host}: {exc}") from None
    raise_threads(thread_ids() - threads_before, st.rtde_thread_priority)
    if st.tcp_nodelay:
        disable_nagle(open_fds() - fds_before, 30004)
    return Link(control, receive)


def reconnect_link(link: Link, settings, rate_hz: float) -> Link:
    """Reconnect a disposed link's own ur-rtde objects (``reconnect()``: the receive stream, then
    the control interface, which uploads its script again) instead of building new ones.
    Blocking: helper threads only.  HardwareError if the controller does not answer (the
    objects are disconnected again and stay reusable).

    Why not new objects: each pair built and dropped kept 24 file descriptors and ~70 kB until
    destroyed, destroying it holds the GIL for ~1 s (every thread frozen), and even then 12
    descriptors stay open (ur-rtde's asio event fds; measured over 12 reconnects: 36 -> 176
    descriptors).  reconnect() reuses them: descriptors and RSS flat, the GIL held <= 8 ms."""
    st = settings
    probe_rtde(st.host, min(0.8 * st.connect_timeout_s, 2.0))  # a silent controller: bounded here
    threads_before = thread_ids()
    fds_before = open_fds()
    try:
        if not link.receive.reconnect():
            raise RuntimeError("the RTDE receive interface did not reconnect")
        if not link.control.reconnect():
            raise RuntimeError("the RTDE control interface did not reconnect")
    except (RuntimeError, ValueError) as exc:
        link.dispose()
        raise HardwareError(f"ur: reconnecting to {st.host}: {exc}") from None
    raise_threads(thread_ids() - threads_before, st.rtde_thread_priority)
    if st.tcp_nodelay:
        disable_nagle(open_fds() - fds_before, 30004)
    return link


def open_link(settings, rate_hz: float, retired: list):
    """A new link: in a child process (rtde_process.RemoteLink) unless ``rtde_process = false``,
    then ``construct_link`` here."""
    if getattr(settings, "rtde_process", False):
        from .rtde_process import RemoteLink

        # the probe here, so a dead or silent controller is named before a process starts;
        # the rest inside the worker's deadline (a late child is killed here, not by the worker)
        t0 = time.monotonic()
        probe_rtde(settings.host, min(0.8 * settings.connect_timeout_s, 2.0))
        return RemoteLink.spawn(settings, rate_hz, 0.95 * settings.connect_timeout_s - (time.monotonic() - t0))
    return construct_link(settings, rate_hz, retired)


def construct_bounded(settings, rate_hz: float, retired: list, worker: "ConnectWorker | None" = None) -> Link:
    """``open_link`` on a helper thread within ``connect_timeout_s``; a late success is
    disposed of."""
    return (worker or ConnectWorker()).run(lambda: open_link(settings, rate_hz, retired), settings, retired)


def reconnect_bounded(link: Link, settings, rate_hz: float, retired: list,
                      worker: "ConnectWorker | None" = None) -> Link:
    """``reconnect_link`` on a helper thread within ``connect_timeout_s``: Timeout if it takes
    longer (the link is then retired: its state is unknown; build new objects next time)."""
    return (worker or ConnectWorker()).run(lambda: reconnect_link(link, settings, rate_hz), settings, retired)


class ConnectWorker:
    """The thread that builds and reconnects links, each within ``connect_timeout_s`` (ur-rtde's
    constructors hold the GIL and may never return, so never on the caller's thread).

    One long-lived thread, not one per attempt: under the daemon's mlockall(MCL_FUTURE) each
    new high of live threads makes one more 8 MiB thread stack resident for good (glibc keeps
    freed stacks for reuse), and the per-attempt thread made that high at the first lost link
    (measured: +8.1 MB RSS once, then flat).  A job that overruns its deadline keeps its thread
    (it exits when the job returns); the next job gets a new one.  ``stop()`` ends it."""

    def __init__(self, name: str = "ur-connect"):
        self.name = name
        self._jobs = None  # queue.SimpleQueue of the live thread, None before the first job

    def run(self, build, settings, retired: list) -> Link:
        """``build()`` (returns a Link) on the worker within ``settings.connect_timeout_s``; a
        late success is disposed of and retired.  Timeout / HardwareError otherwise."""
        import queue

        box: dict = {}
        done = threading.Event()
        abandoned = threading.Event()
        timeout_s = settings.connect_timeout_s
        if self._jobs is None:
            self._jobs = queue.SimpleQueue()
            threading.Thread(target=self._loop, args=(self._jobs,), name=self.name, daemon=True).start()
        self._jobs.put((build, box, done, abandoned, retired))
        if not done.wait(timeout_s):
            abandoned.set()
            self._jobs.put(None)  # that thread ends after the overrunning job; the next job gets a new one
            self._jobs = None
            if "link" in box:  # finished between the wait and the flag
                box["link"].dispose()
                retired.append(box.pop("link"))
            raise Timeout(f"ur: connecting to {settings.host} took longer than {timeout_s:g} s")
        if "error" in box:
            err = box["error"]
            raise err if isinstance(err, HardwareError) else HardwareError(f"ur: {err}")
        return box["link"]

    @staticmethod
    def _loop(jobs) -> None:
        while True:
            job = jobs.get()
            if job is None:
                return
            build, box, done, abandoned, retired = job
            try:
                box["link"] = build()
            except Exception as exc:
                box["error"] = exc
            done.set()
            if abandoned.is_set() and "link" in box:
                box["link"].dispose()
                retired.append(box.pop("link"))

    def stop(self) -> None:
        if self._jobs is not None:
            self._jobs.put(None)
            self._jobs = None
