"""``vsd bench flood``: a setpoint flood against the real daemon, and what it does to the loop.

:class:`Flood` (reusable, e.g. by ``vsd bench loop`` variants) sends setpoint puts at a fixed
rate from its own thread and zenoh session: ``valid`` ones (gains and target-lost timeouts
inside their ranges: each is applied) or ``invalid`` ones (NaN, out of range, unknown fields,
broken JSON: each is rejected).

``main``: runs ``vsd run`` on the embedded simulated default (or ``--config``) once per variant
-- ``idle``, ``valid``, ``invalid`` -- as a child process (``--pythonpath DIR`` runs another
checkout of vsd, e.g. a ``git worktree`` of an older commit, side by side), floods it for
``--duration`` seconds after start-up, and reports from the daemon's own summary: missed
deadlines (% of cycles), lateness p50/p99/max, and the number of log lines it wrote.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from vsd.bench import missed_pct
from vsd.cli.helptext import doc_summary

MAX_FLOOD_ADDED_PP = 0.05  # issue 11: a 2,000/s flood adds at most this many points of missed deadlines
VALID = (("gain", "0.8"), ("gain", "1.2"), ("target_lost_timeout_s", "0.5"), ("gain", "1.0"),
         ("target_lost_timeout_s", "0.4"))
INVALID = (("gain", "NaN"), ("gain", "-3"), ("warp_drive", "9"), ("limits", '{"velocity": [1e9'),
           ("target_lost_timeout_s", "1e400"), ("law", "no_such_law"))


def payloads(kind: str) -> tuple[tuple[str, str], ...]:
    """(field, payload) pairs a flood cycles through."""
    if kind == "valid":
        return VALID
    if kind == "invalid":
        return INVALID
    raise ValueError(f"flood kind must be valid or invalid, got {kind!r}")


def client_session(endpoint: str):
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


class Flood:
    """Puts ``rate_hz`` setpoints per second on ``vsd/<name>/setpoint/<field>`` until ``stop()``.

    ``session``: an open zenoh session (not closed here).  Pacing is by absolute deadlines;
    when the sender falls behind it does not burst to catch up (``sent`` says what went out).
    """

    def __init__(self, session, name: str = "sim", rate_hz: float = 2000.0, kind: str = "valid"):
        self.session = session
        self.name = name
        self.rate_hz = rate_hz
        self.items = payloads(kind)
        self.kind = kind
        self.sent = 0
        self.elapsed_s = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> "Flood":
        self._thread = threading.Thread(target=self._run, name="vsd-flood", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        keys = [(f"vsd/{self.name}/setpoint/{f}", p) for f, p in self.items]
        t0 = time.monotonic()
        nxt = t0
        i = 0
        while not self._stop.is_set():
            key, payload = keys[i % len(keys)]
            self.session.put(key, payload)
            i += 1
            nxt += period
            delay = nxt - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            elif delay < -0.05:
                nxt = time.monotonic()  # behind by more than 50 ms: do not burst
        self.sent = i
        self.elapsed_s = time.monotonic() - t0

    def stop(self) -> dict:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        return {"kind": self.kind, "sent": self.sent, "elapsed_s": round(self.elapsed_s, 3),
                "rate_hz": round(self.sent / self.elapsed_s, 1) if self.elapsed_s else 0.0}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_status(session, name: str, timeout_s: float, proc, min_cycles: int = 500) -> bool:
    """True once the daemon's status says its control loop ran ``min_cycles`` cycles (the bus
    process answers before the control thread starts: on a loaded machine the vision start-up
    took >10 s, and an "idle" run then measured one cycle)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and proc.poll() is None:
        for r in session.get(f"vsd/{name}/status", timeout=0.5):
            if r.ok is not None:
                try:
                    cycles = json.loads(r.ok.payload.to_bytes())["timing"]["cycles"]
                except (ValueError, KeyError, TypeError):
                    cycles = 0
                if cycles >= min_cycles:
                    return True
        time.sleep(0.1)
    return False


def run_variant(variant: str, duration_s: float, rate_hz: float, pythonpath: str | None,
                config: str | None, overrides: list[str]) -> dict:
    """One daemon run: start-up, then ``duration_s`` idle or flooded, then SIGTERM."""
    port = _free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    work = Path(tempfile.mkdtemp(prefix="vsd-flood-"))
    summary_path = work / "summary.json"
    argv = [sys.executable, "-P", "-m", "vsd.cli.main", "run", "--summary-json", str(summary_path),
            "--set", f"zenoh.listen=['{endpoint}']", "--set", "runtime.progress='never'"]
    if config:
        argv += ["--config", config]
    for o in overrides:
        argv += ["--set", o]
    env = dict(os.environ)
    if pythonpath:
        env["PYTHONPATH"] = pythonpath + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    err = open(work / "daemon.err", "wb")
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=err, stdin=subprocess.DEVNULL, env=env,
                            cwd=str(work))
    session = None
    flood_stats = None
    try:
        time.sleep(0.5)
        deadline = time.monotonic() + 40
        while session is None and time.monotonic() < deadline:
            try:
                session = client_session(endpoint)
            except Exception:
                time.sleep(0.3)
        if session is None or not _wait_status(session, "sim", 60.0, proc):
            raise RuntimeError(f"daemon did not start: {(work / 'daemon.err').read_text()[-1500:]}")
        time.sleep(2.0)  # vision start-up and the first convergence, in every variant
        if variant == "idle":
            time.sleep(duration_s)
        else:
            flood = Flood(session, rate_hz=rate_hz, kind=variant).start()
            time.sleep(duration_s)
            flood_stats = flood.stop()
        proc.terminate()
        proc.wait(30)
    finally:
        if session is not None:
            session.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        err.close()
    try:
        s = json.loads(summary_path.read_text())
        log_lines = len([ln for ln in (work / "daemon.err").read_text(errors="replace").splitlines() if ln.strip()])
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return {
        "variant": variant, "exit_code": proc.returncode, "cycles": s["cycles"],
        "missed": s["missed_deadlines"], "missed_pct": round(missed_pct(s["missed_deadlines"], s["cycles"]), 3),
        "lateness_us": s["lateness_us"], "log_lines": log_lines, "flood": flood_stats,
        "realtime": s.get("realtime"),
    }


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="vsd bench flood", description=doc_summary(__doc__))
    p.add_argument("--duration", type=float, default=20.0, help="seconds idle or flooded per variant (default 20)")
    p.add_argument("--rate", type=float, default=2000.0, help="setpoints per second (default 2000)")
    p.add_argument("--variants", default="idle,valid,invalid", help="comma-separated: idle, valid, invalid")
    p.add_argument("--pythonpath", help="run the daemon from this checkout (PYTHONPATH), e.g. an older worktree")
    p.add_argument("--config", help="daemon config (default: the embedded simulated default)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="daemon config override")
    p.add_argument("--json", metavar="FILE")
    a = p.parse_args(argv)
    results = []
    for variant in a.variants.split(","):
        r = run_variant(variant, a.duration, a.rate, a.pythonpath, a.config, a.set)
        results.append(r)
        fl = r["flood"]
        sent = f"  sent {fl['sent']} ({fl['rate_hz']}/s)" if fl else ""
        print(f"{variant:8s} cycles {r['cycles']:6d}  missed {r['missed']:5d} ({r['missed_pct']:.3f} %)  "
              f"lateness p50 {r['lateness_us']['p50']:8.1f}  p99 {r['lateness_us']['p99']:8.1f}  "
              f"max {r['lateness_us']['max']:9.1f} us  log lines {r['log_lines']}{sent}  exit {r['exit_code']}",
              flush=True)
    by = {r["variant"]: r for r in results}
    met = True
    if "idle" in by:
        for variant in ("valid", "invalid"):
            if variant in by:
                added = by[variant]["missed_pct"] - by["idle"]["missed_pct"]
                ok = added <= MAX_FLOOD_ADDED_PP
                met = met and ok
                by[variant]["added_missed_pp"] = round(added, 4)
                print(f"target {variant} flood adds <= {MAX_FLOOD_ADDED_PP} pp missed over idle: "
                      f"{'met' if ok else 'NOT met'} (added {added:+.3f} pp)")
    if a.json:
        Path(a.json).write_text(json.dumps(results, indent=2))
    return 0 if met else 1
