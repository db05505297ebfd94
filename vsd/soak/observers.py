"""What a soak sees of the daemon from outside: zenoh (an independent client session), /proc
(RSS of the daemon and its children) and the daemon's stderr file."""

from __future__ import annotations

import json
import os
import threading
import time

from vsd.telemetry import keys


class ZenohObserver:
    """A zenoh client session to the daemon: events and state with CLOCK_MONOTONIC receive
    stamps (s), status queries and setpoints.  ``open()`` retries until ``timeout_s``."""

    def __init__(self, endpoint: str, name: str):
        self.endpoint = endpoint
        self.name = name
        self.events: list[tuple[float, dict]] = []
        self.states: list[tuple[float, dict]] = []
        self._lock = threading.Lock()
        self._session = None
        self._subs = []

    def open(self, timeout_s: float, alive=lambda: True) -> None:
        import zenoh

        deadline = time.monotonic() + timeout_s
        while True:
            conf = zenoh.Config()
            conf.insert_json5("mode", '"client"')
            conf.insert_json5("connect/endpoints", json.dumps([self.endpoint]))
            conf.insert_json5("connect/timeout_ms", "1000")
            conf.insert_json5("scouting/multicast/enabled", "false")
            try:
                self._session = zenoh.open(conf)
                break
            except zenoh.ZError:
                if time.monotonic() > deadline or not alive():
                    raise ConnectionError(f"no zenoh router/peer at {self.endpoint} after {timeout_s:g} s") from None
                time.sleep(0.2)
        self._subs = [self._session.declare_subscriber(keys.events(self.name), self._on(self.events)),
                      self._session.declare_subscriber(keys.state(self.name), self._on(self.states))]

    def _on(self, sink: list):
        def callback(sample) -> None:
            t = time.monotonic()
            try:
                msg = json.loads(sample.payload.to_bytes())
            except ValueError:
                msg = {"unparsable": True}
            if isinstance(msg, dict):
                with self._lock:
                    sink.append((t, msg))
        return callback

    def snapshot(self) -> tuple[list, list]:
        with self._lock:
            return list(self.events), list(self.states)

    def last_mode(self) -> str | None:
        with self._lock:
            return self.states[-1][1].get("mode") if self.states else None

    def query(self, key: str, payload: str | None = None, timeout_s: float = 2.0) -> dict | None:
        """The first OK reply to a get on ``vsd/<name>/<key>``, parsed (None if nobody answered)."""
        kw = {"timeout": timeout_s}
        if payload is not None:
            kw["payload"] = payload
        try:
            for r in self._session.get(f"vsd/{self.name}/{key}", **kw):
                if r.ok is not None:
                    return json.loads(r.ok.payload.to_bytes())
        except Exception:  # a dying daemon: no answer
            return None
        return None

    def setpoint(self, field: str, payload: str = "true", timeout_s: float = 2.0) -> dict | None:
        return self.query(f"setpoint/{field}", payload, timeout_s)

    def publisher(self, field: str):
        return self._session.declare_publisher(keys.setpoint(self.name, field))

    def put(self, key: str, payload: bytes | str) -> None:
        self._session.put(key, payload)

    def close(self) -> None:
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:
                pass
        self._subs = []
        if self._session is not None:
            try:
                self._session.close()
            except Exception:
                pass
            self._session = None


def rss_mb(pid: int) -> float | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def children(pid: int) -> list[int]:
    """Direct children of ``pid`` (all its threads' children)."""
    out: list[int] = []
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tasks:
        try:
            with open(f"/proc/{pid}/task/{tid}/children") as f:
                out += [int(x) for x in f.read().split()]
        except OSError:
            pass
    return sorted(set(out))


def comm(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().replace(b"\0", b" ").decode(errors="replace").strip()[:160]
    except OSError:
        return "?"


def alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


class ProcWatch:
    """Samples the daemon's RSS and its children's every ``period_s`` in a thread."""

    def __init__(self, pid: int, period_s: float = 1.0):
        self.pid = pid
        self.period_s = period_s
        self.t0 = time.monotonic()
        self.rss: list[tuple[float, float]] = []  # (s since start, MB)
        self.child_rss: dict[int, list[tuple[float, float]]] = {}
        self.child_names: dict[int, str] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="soak-proc", daemon=True)

    def start(self) -> "ProcWatch":
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            t = time.monotonic() - self.t0
            r = rss_mb(self.pid)
            if r is None:
                return
            self.rss.append((t, r))
            for c in children(self.pid):
                cr = rss_mb(c)
                if cr is not None:
                    self.child_rss.setdefault(c, []).append((t, cr))
                    if c not in self.child_names:
                        self.child_names[c] = comm(c)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
