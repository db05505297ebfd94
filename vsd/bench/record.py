"""``vsd bench record``: what recording and the live view cost the control loop (issue 12).

The same daemon run (simulated default, camera 640x480 at 30 fps, the target moving on a circle
so the arm never rests) in each variant, one after the other:
  * ``none``: no recording, no view (the reference);
  * ``jpeg``: ``[record]`` images = jpeg;
  * ``raw``: ``[record]`` images = raw (lossless);
  * ``view``: the live view with a connected client subscribed to every topic (a separate
    process speaking the Foxglove WebSocket protocol, vsd/record/watch.py).
For each: missed deadlines (% of cycles), lateness p50/p99/max (us), frames dropped by the
camera pipeline and by the recorder's ring, cycle records dropped, and for the recordings the
MCAP size per minute; with ``--kill`` the recorder is SIGKILLed at the end of each recording
variant and the file read back with the ``mcap`` reader (seconds lost before the kill).
Targets (issue 12): each variant adds <= 0.05 percentage points of
missed deadlines to ``none`` and no lateness-p99 change beyond run-to-run noise (reported as
the ratio; judge it against a repeat of ``none``: ``--variants none,jpeg,none``).  Numbers are
reported as measured; exit 1 when the missed-deadline target is not met.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

from vsd.bench import missed_pct, parse_variants
from vsd.bench.loop import CpuMeter, _control_tid, _free_port, cpu_pct
from vsd.cli.helptext import doc_summary
from vsd.config import load_config
from vsd.runtime.daemon import Daemon

_CIRCLE = {"target_motion": "circle", "motion_amplitude_m": 0.02, "motion_period_s": 6.0}
VARIANTS = ("none", "jpeg", "raw", "view")
MAX_ADDED_PP = 0.05


def lost_after_kill(path: str, kill_ns: int) -> dict:
    """Read a recording whose writer was SIGKILLed with the ``mcap`` reader (streaming: no
    summary) and say how much before the kill is missing: the newest message's log time."""
    try:
        from mcap.records import Message
        from mcap.stream_reader import StreamReader
    except ImportError:
        return {"error": "the mcap package is not installed (pip install mcap)"}
    n, newest = 0, 0
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, skip_magic=False).records:
                if isinstance(rec, Message):
                    n += 1
                    newest = max(newest, rec.log_time)
        except Exception:  # the truncated tail
            pass
    return {"messages_readable": n, "lost_s": round((kill_ns - newest) * 1e-9, 3) if n else None}


def run_variant(name: str, duration_s: float, config: str | None, workdir: str, k: int,
                kill: bool = False) -> dict:
    port = _free_port()
    over: dict = {"zenoh": {"listen": [f"tcp/127.0.0.1:{port}"]}, "sim": dict(_CIRCLE),
                  "camera": {"fps": 30.0, "width": 640, "height": 480}}
    path = None
    view_port = None
    if name in ("jpeg", "raw"):
        path = os.path.join(workdir, f"bench-{k}-{name}.mcap")
        over["record"] = {"enabled": True, "path": path, "images": name}
    elif name == "view":
        view_port = _free_port()
        over["view"] = {"enabled": True, "host": "127.0.0.1", "port": view_port}
    cfg = load_config(config, over)
    d = Daemon(cfg)
    viewer = None
    d.start()
    try:
        if view_port is not None:
            viewer = subprocess.Popen([sys.executable, "-m", "vsd.record.watch", f"ws://127.0.0.1:{view_port}",
                                       str(duration_s + 3.0)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                      text=True)
        time.sleep(2.0)  # warm-up (and the viewer's connection), not counted
        meter = CpuMeter(_control_tid())
        warm = d.stats.cycles, d.stats.missed
        rec0 = d.summary()["recording"] or {}
        a = meter.sample()
        t0 = time.monotonic()
        size0 = os.path.getsize(path) if path and os.path.exists(path) else 0
        d.wait(duration_s=duration_s)
        wall = time.monotonic() - t0
        cpu = cpu_pct(a, meter.sample())
        size1 = os.path.getsize(path) if path and os.path.exists(path) else 0
        rec1 = d.summary()["recording"] or {}
        killed = None
        if kill and path and d._bus_proc is not None:
            import signal

            kill_ns = time.time_ns()
            os.kill(d._bus_proc.pid, signal.SIGKILL)  # the recorder dies with its file open
            d._bus_proc.join(5.0)
            killed = lost_after_kill(path, kill_ns)
    finally:
        d.shutdown()
    s = d.stats.summary(skip=warm[0])
    cycles = s["cycles"] - warm[0]
    missed = s["missed_deadlines"] - warm[1]
    out = {"cycles": cycles, "missed": missed, "missed_pct": missed_pct(missed, cycles),
           "lateness_us": s["lateness_us"], "cpu_control_process_pct": cpu["process_pct"],
           "frames": d.frames, "camera_frames_dropped": d.frames_dropped,
           "recorder": {k2: rec1.get(k2, 0) - rec0.get(k2, 0) for k2 in rec1}}
    if killed is not None:
        out["sigkill"] = killed
    if path:
        final = os.path.getsize(path)
        # growth while measured (flushed chunks) and the whole file at close, per minute of run
        out["mcap_mb_per_min"] = round((size1 - size0) / 1e6 / wall * 60.0, 2)
        out["mcap_file_mb"] = round(final / 1e6, 2)
        # the size depends on how many frames reached the file: say how many per second did
        out["frames_recorded_per_s"] = round(out["recorder"].get("frames_sent", 0) / wall, 1)
        os.remove(path)
    if viewer is not None:
        try:
            o, _e = viewer.communicate(timeout=30)
            out["viewer"] = json.loads(o.strip().splitlines()[-1]) if o.strip() else None
        except (subprocess.TimeoutExpired, ValueError) as exc:
            viewer.kill()
            viewer.wait(5)
            out["viewer"] = {"error": str(exc)}
    return out


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="vsd bench record", description=doc_summary(__doc__))
    p.add_argument("--duration", type=float, default=60.0, help="seconds measured per variant (default 60)")
    p.add_argument("--variants", default=",".join(VARIANTS), help=f"comma-separated, of {', '.join(VARIANTS)}")
    p.add_argument("--config", help="daemon config (default: the embedded simulated default)")
    p.add_argument("--json", metavar="FILE")
    p.add_argument("--kill", action="store_true",
                   help="after each recording variant, SIGKILL the recorder and read the file: seconds lost")
    a = p.parse_args(argv)
    names = parse_variants("record", a.variants, VARIANTS, a.duration)
    if names is None:
        return 2
    results: dict = {}
    with tempfile.TemporaryDirectory(prefix="vsd-bench-record-") as workdir:
        for k, name in enumerate(names):
            key = name if name not in results else f"{name}#{k}"
            r = results[key] = run_variant(name, a.duration, a.config, workdir, k, kill=a.kill)
            lat = r["lateness_us"]
            extra = (f"  mcap {r['mcap_mb_per_min']} MB/min ({r['frames_recorded_per_s']} frames/s recorded)"
                     if "mcap_mb_per_min" in r else "")
            rec = r["recorder"]
            print(f"{key:8s} cycles {r['cycles']:6d}  missed {r['missed']} ({r['missed_pct']:.4f} %)  lateness p50 "
                  f"{lat['p50']:.1f} p99 {lat['p99']:.1f} max {lat['max']:.1f} us  camera dropped "
                  f"{r['camera_frames_dropped']}/{r['frames']}  ring: cycles dropped {rec.get('cycles_dropped', 0)}, "
                  f"frames sent {rec.get('frames_sent', 0)} dropped {rec.get('frames_dropped', 0)}{extra}", flush=True)
            if "sigkill" in r:
                print(f"{'':8s} SIGKILLed recorder: {r['sigkill']}", flush=True)
    checks = {}
    base = results.get("none")
    if base is not None:
        for key, r in results.items():
            if key == "none":
                continue
            added = round(r["missed_pct"] - base["missed_pct"], 4)
            p99 = base["lateness_us"]["p99"]
            checks[key] = {"added_missed_pp": added, "met": added <= MAX_ADDED_PP,
                           "p99_ratio": None if not p99 else round(r["lateness_us"]["p99"] / p99, 2)}
    with open("/proc/loadavg") as f:
        load = f.read().split()[:3]
    report = {"duration_s": a.duration, "loadavg": load, "results": results, "checks": checks}
    print(json.dumps(checks))
    print(f"load average at the end: {' '.join(load)}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(report, f, indent=2)
    return 0 if all(c["met"] for c in checks.values()) else 1
