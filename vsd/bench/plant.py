"""``vsd bench plant``: simulated daemons behind one zenoh router, measured from a subscriber.

Starts ``vsd router`` on loopback and ``--daemons`` daemons (``vsd run`` on the embedded
simulated default, named plant-1 ... plant-N) at ``--rate`` Hz, each publishing every control
cycle's state (telemetry.state_rate_hz = rate) as a zenoh client of the router.  A client
session on the router subscribes to ``vsd/*/state`` and, from each message's attachment
(vsd/plant/stamp.py: sequence number, publication time), measures for ``--duration`` seconds:
the publication-to-subscriber latency p50/p99/max and the messages lost (gaps in the sequence).
Then it stops the router for ``--outage`` seconds, starts it again on the same port, and reports
the time from the new router's port accepting connections to the first state of every daemon
(recovery), the messages lost across the outage and the control cycles the daemons ran meanwhile.
The daemons' cycles and missed deadlines come from their own state messages.  Targets: no message
lost while the router runs, every daemon back within 10 s.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from vsd.bench import missed_pct
from vsd.cli.helptext import doc_summary

MAX_RECOVERY_S = 10.0


class StateCounter:
    """Per daemon: sequence numbers seen, gaps, and latencies (ns) of the current phase."""

    def __init__(self):
        self._lock = threading.Lock()
        self.last_seq: dict[str, int] = {}
        self.first_rx: dict[str, float] = {}  # monotonic time of the first state since reset()
        self.lost: dict[str, int] = {}
        self.received: dict[str, int] = {}
        self.latency_ns: list[int] = []
        self.latest: dict[str, bytes] = {}  # the newest state message (JSON) of each daemon
        self.first: dict[str, bytes] = {}  # the first one since reset()

    def reset(self) -> None:
        with self._lock:
            self.first_rx, self.lost, self.received, self.latency_ns, self.first = {}, {}, {}, [], {}

    def loop_of(self, which: str) -> dict[str, dict]:
        """Per daemon, (cycle, missed) of its newest (``latest``) or first (``first``) message."""
        with self._lock:
            raw = dict(self.latest if which == "latest" else self.first)
        out = {}
        for name, data in raw.items():
            msg = json.loads(data)
            out[name] = {"cycle": msg.get("cycle") or 0, "missed": (msg.get("timing") or {}).get("missed") or 0,
                         "t_s": msg.get("t_s")}
        return out

    def on_state(self, sample) -> None:
        from vsd.plant import stamp

        t_rx = time.time_ns()
        now = time.monotonic()
        att = stamp.unpack(sample.attachment.to_bytes() if sample.attachment is not None else None)
        if att is None:
            return
        seq, pub_ns = att
        name = str(sample.key_expr).split("/")[1]
        with self._lock:
            last = self.last_seq.get(name)
            if last is not None and seq > last + 1:
                self.lost[name] = self.lost.get(name, 0) + seq - last - 1
            self.last_seq[name] = seq
            self.first_rx.setdefault(name, now)
            payload = sample.payload.to_bytes()
            self.latest[name] = payload
            self.first.setdefault(name, payload)
            self.received[name] = self.received.get(name, 0) + 1
            self.latency_ns.append(t_rx - pub_ns)


def _percentiles_us(ns: list[int]) -> dict:
    if not ns:
        return {"p50": None, "p99": None, "max": None}
    a = np.asarray(ns, float) / 1000.0
    return {"p50": round(float(np.percentile(a, 50)), 1), "p99": round(float(np.percentile(a, 99)), 1),
            "max": round(float(a.max()), 1)}


def _free_endpoint() -> str:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def _wait_port_open(endpoint: str, out: list, deadline: float) -> None:
    """Append the monotonic time at which ``tcp/host:port`` first accepts a connection."""
    import socket

    host, port = endpoint.split("/", 1)[1].rsplit(":", 1)
    while time.monotonic() < deadline:
        try:
            with socket.create_connection((host, int(port)), timeout=0.05):
                out.append(time.monotonic())
                return
        except OSError:
            time.sleep(0.002)


def _status_all(session, timeout_s: float = 3.0) -> dict:
    """Status of every plant-N daemon (start-up only: a status reply can be a stale record)."""
    from vsd.plant.listing import statuses

    return {n: s for n, s in statuses(session, "plant-$*", timeout_s).items() if isinstance(s, dict)}


def measure(n_daemons: int, rate_hz: float, duration_s: float, outage_s: float, overrides: list[str],
            log=print) -> dict:
    import zenoh

    from vsd.plant.router import RouterProcess

    work = Path(tempfile.mkdtemp(prefix="vsd-plant-"))
    ep = _free_endpoint()
    router = RouterProcess(work, [ep])
    procs: list[subprocess.Popen] = []
    session = sub = None
    names = [f"plant-{i + 1}" for i in range(n_daemons)]
    counter = StateCounter()
    try:
        router.start()
        for name in names:
            argv = [sys.executable, "-P", "-m", "vsd.cli.main", "run", "--duration", str(3600),
                    "--set", f"name='{name}'", "--set", "zenoh.mode='client'", "--set", f"zenoh.connect=['{ep}']",
                    "--set", "zenoh.listen=[]", "--set", f"robot.rate_hz={rate_hz}",
                    "--set", f"telemetry.state_rate_hz={rate_hz}", "--set", "runtime.progress='never'"]
            for o in overrides:
                argv += ["--set", o]
            with open(work / f"{name}.err", "wb") as err:
                procs.append(subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=err, stdin=subprocess.DEVNULL,
                                              cwd=str(work)))
        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("connect/endpoints", json.dumps([ep]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("connect/retry", json.dumps({"period_init_ms": 100, "period_max_ms": 250}))
        session = zenoh.open(conf)
        sub = session.declare_subscriber("vsd/*/state", counter.on_state)
        deadline = time.monotonic() + 120.0
        while True:  # every control loop cycling (the bus answers before the control thread runs)
            st = _status_all(session)
            if len(st) == n_daemons and all(s.get("timing", {}).get("cycles", 0) >= 2 * rate_hz for s in st.values()):
                break
            dead = [n for n, p in zip(names, procs) if p.poll() is not None]
            if dead or time.monotonic() > deadline:
                why = (work / f"{dead[0]}.err").read_text(errors="replace")[-1500:] if dead else "start-up timed out"
                raise RuntimeError(f"daemons did not start: {why}")
            time.sleep(0.5)
        log(f"{n_daemons} daemons cycling at {rate_hz:g} Hz behind the router; measuring {duration_s:g} s")
        counter.reset()
        time.sleep(duration_s)
        steady = {"received": dict(counter.received), "lost": dict(counter.lost),
                  "latency_us": _percentiles_us(counter.latency_ns)}
        first, last = counter.loop_of("first"), counter.loop_of("latest")
        loops = {}
        for n in names:  # the control loops, from their own state messages
            cycles = last.get(n, {}).get("cycle", 0) - first.get(n, {}).get("cycle", 0)
            missed = last.get(n, {}).get("missed", 0) - first.get(n, {}).get("missed", 0)
            loops[n] = {"cycles": cycles, "missed": missed, "missed_pct": round(missed_pct(missed, cycles), 3)}
        log(f"router down for {outage_s:g} s")
        t_down = time.monotonic()
        before_outage = counter.loop_of("latest")
        router.stop()
        time.sleep(outage_s)
        counter.reset()
        t_start = time.monotonic()
        opened: list[float] = []
        watcher = threading.Thread(target=_wait_port_open, args=(ep, opened, t_start + 60.0), daemon=True)
        watcher.start()  # the router's port accepting TCP: when it can serve again
        router.start()
        watcher.join()
        t_listening = opened[0] if opened else time.monotonic()
        deadline = t_listening + 60.0
        while len(counter.first_rx) < n_daemons and time.monotonic() < deadline:
            time.sleep(0.01)
        back = dict(counter.first_rx)
        time.sleep(1.0)
        lost_outage = dict(counter.lost)
        after_outage = counter.loop_of("first")
        gap_s = time.monotonic() - t_down
        for n in names:  # the control loop went on without the router: cycles across the gap
            if n in before_outage and n in after_outage:
                loops[n]["cycles_across_outage"] = after_outage[n]["cycle"] - before_outage[n]["cycle"]
                loops[n]["t_across_outage_s"] = round(after_outage[n]["t_s"] - before_outage[n]["t_s"], 3)
        recovery = {n: (round(back[n] - t_listening, 3) if n in back else None) for n in names}
        all_back = all(v is not None for v in recovery.values())
        return {
            "daemons": n_daemons, "rate_hz": rate_hz, "duration_s": duration_s, "outage_s": outage_s,
            "steady": steady, "loops": loops, "outage_gap_s": round(gap_s, 3),
            "router_start_s": round(t_listening - t_start, 3),
            "recovery_s": recovery,
            "recovery_max_s": max(recovery.values()) if all_back else None,
            "lost_across_outage": lost_outage,
            "load_avg": list(os.getloadavg()), "overrides": overrides,
        }
    finally:
        if sub is not None:
            sub.undeclare()
        if session is not None:
            session.close()
        for p in procs:
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)
        router.stop()
        shutil.rmtree(work, ignore_errors=True)


def format_result(r: dict) -> str:
    lat = r["steady"]["latency_us"]
    lines = [f"{'daemon':10s} {'received':>9s} {'lost':>6s} {'cycles':>7s} {'missed':>7s} {'missed %':>9s} "
             f"{'recovery s':>11s} {'lost in outage':>15s} {'cycles in outage':>17s}"]
    for n in sorted(r["loops"]):
        loop = r["loops"][n]
        rec = r["recovery_s"].get(n)
        lines.append(f"{n:10s} {r['steady']['received'].get(n, 0):9d} {r['steady']['lost'].get(n, 0):6d} "
                     f"{loop['cycles']:7d} {loop['missed']:7d} {loop['missed_pct']:9.3f} "
                     f"{'-' if rec is None else f'{rec:.3f}':>11s} {r['lost_across_outage'].get(n, 0):15d} "
                     f"{loop.get('cycles_across_outage', '-'):>17}")
    fmt = lambda v: "-" if v is None else f"{v:.1f}"  # noqa: E731
    lines.append(f"latency publication -> subscriber (through the router): p50 {fmt(lat['p50'])} us  "
                 f"p99 {fmt(lat['p99'])} us  max {fmt(lat['max'])} us")
    lines.append(f"router restart: its port open {r['router_start_s']:.3f} s after the process started (Python "
                 f"start-up); every daemon's state back "
                 f"{'-' if r['recovery_max_s'] is None else format(r['recovery_max_s'], '.3f')} s after that")
    lines.append("load average during the run: " + " ".join(f"{x:.2f}" for x in r["load_avg"]))
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="vsd bench plant", description=doc_summary(__doc__))
    p.add_argument("--daemons", type=int, default=4, help="simulated daemons (default 4)")
    p.add_argument("--rate", type=float, default=125.0, help="control and state rate of each daemon, Hz (default 125)")
    p.add_argument("--duration", type=float, default=20.0, help="seconds measured with the router up (default 20)")
    p.add_argument("--outage", type=float, default=3.0, help="seconds the router stays down (default 3)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="daemon config override")
    p.add_argument("--json", metavar="FILE")
    a = p.parse_args(argv)
    if a.daemons < 1 or not a.rate > 0 or not a.duration > 0 or a.outage < 0:
        print("vsd bench plant: --daemons >= 1, --rate > 0, --duration > 0 and --outage >= 0", file=sys.stderr)
        return 2
    try:
        r = measure(a.daemons, a.rate, a.duration, a.outage, a.set)
    except RuntimeError as exc:
        print(f"vsd bench plant: {exc}", file=sys.stderr)
        return 1
    print(format_result(r))
    lost = sum(r["steady"]["lost"].values())
    ok_lost = lost == 0
    ok_back = r["recovery_max_s"] is not None and r["recovery_max_s"] <= MAX_RECOVERY_S
    print(f"target no state lost while the router runs: {'met' if ok_lost else 'NOT met'} (lost {lost})")
    print(f"target every daemon back within {MAX_RECOVERY_S:g} s of the router's restart: "
          f"{'met' if ok_back else 'NOT met'}")
    if a.json:
        Path(a.json).write_text(json.dumps(r, indent=2))
    return 0 if ok_lost and ok_back else 1
