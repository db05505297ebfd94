"""``vsd bench record``: what recording and the live view cost the control loop (issue 12).

The same daemon run (simulated default, camera 640x480 at 30 fps, the target moving on a circle
so the arm never rests) in each variant, one after the other:
  * ``none``: no recording, no view (the reference);
  * ``jpeg``: ``[record]`` images = jpeg;
  * ``raw``: ``[record]`` images = raw (lossless);
  * ``view``: the live view with a connected client subscribed to every topic (a separate
    process speaking the Foxglove WebSocket protocol, vsd/record/watch.py);
  * ``jpeg+view``: recording JPEG and a connected live-view client at once.
A variant may carry its own duration: ``--variants none:600,jpeg+view:600,raw:30``.  For each:
missed deadlines (% of periods), lateness p50/p99/max (us), each also for the two halves of
the run, frames dropped by the camera pipeline and by the recorder's ring, cycle records
dropped, and for the recordings the MCAP size per minute; with ``--kill`` the recorder is
SIGKILLed at the end of each recording variant and the file read back with the ``mcap``
reader (seconds lost before the kill).

Targets (issue 12), each variant against ``none``: <= 0.05 percentage points of missed
deadlines added; lateness p99 not changed beyond run-to-run noise, where the noise is the
difference between the two halves of the ``none`` run (the same run, so only chance and the
machine differ); after a SIGKILL at most the last 2 s lost.  ``--plan quiet`` is the issue's
measurement on a quiet machine in about 21 minutes: ``none:600,jpeg+view:600,raw:30`` with
``--kill``.  Numbers are reported as measured; exit 1 when a target is not met.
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
VARIANTS = ("none", "jpeg", "raw", "view", "jpeg+view")
MAX_ADDED_PP = 0.05
MAX_LOST_S = 2.0  # after a SIGKILL
QUIET_PLAN = "none:600,jpeg+view:600,raw:30"  # --plan quiet (with --kill)


def lateness_summary(lateness_ns, missed: int) -> dict:
    """``{cycles, missed, missed_pct, lateness_us: {p50, p99, max}}`` of one stretch of cycles."""
    import numpy as np

    a = np.asarray(lateness_ns, dtype=np.float64) / 1000.0
    if a.size == 0:
        return {"cycles": 0, "missed": missed, "missed_pct": missed_pct(missed, 0), "lateness_us": None}
    p50, p99 = np.percentile(a, [50, 99])
    return {"cycles": int(a.size), "missed": int(missed), "missed_pct": missed_pct(missed, int(a.size)),
            "lateness_us": {"p50": round(float(p50), 1), "p99": round(float(p99), 1), "max": round(float(a.max()), 1)}}


def checks(results: dict) -> dict:
    """Each variant against ``none``: added missed deadlines (target <= MAX_ADDED_PP), the p99
    change against the run-to-run noise (|p99 of the first half - p99 of the second half| of
    ``none``), the seconds lost after a SIGKILL (target <= MAX_LOST_S)."""
    base = results.get("none")
    out = {}
    if base is None:
        return out
    halves = base.get("halves") or []
    noise_p99 = noise_pp = None
    if len(halves) == 2 and all(h["lateness_us"] for h in halves):
        noise_p99 = round(abs(halves[0]["lateness_us"]["p99"] - halves[1]["lateness_us"]["p99"]), 1)
        noise_pp = round(abs(halves[0]["missed_pct"] - halves[1]["missed_pct"]), 4)
    for key, r in results.items():
        if key == "none":
            continue
        added = round(r["missed_pct"] - base["missed_pct"], 4)
        p99, p99_base = r["lateness_us"]["p99"], base["lateness_us"]["p99"]
        change = round(p99 - p99_base, 1)
        c = {"added_missed_pp": added, "missed_met": added <= MAX_ADDED_PP,
             "p99_change_us": change, "p99_noise_us": noise_p99, "missed_noise_pp": noise_pp,
             "p99_ratio": None if not p99_base else round(p99 / p99_base, 2),
             "p99_met": None if noise_p99 is None else abs(change) <= noise_p99}
        if "sigkill" in r:
            lost = r["sigkill"].get("lost_s")
            c["lost_after_kill_s"] = lost
            c["kill_met"] = lost is not None and lost <= MAX_LOST_S
        c["met"] = all(v is not False for k2, v in c.items() if k2.endswith("_met"))
        out[key] = c
    return out


def parse_plan(text: str, default_s: float) -> list[tuple[str, float]] | None:
    """``name[:seconds],...`` -> [(name, seconds)]; None after a one-line usage error."""
    out = []
    for item in (t.strip() for t in text.split(",") if t.strip()):
        name, _, secs = item.partition(":")
        try:
            d = float(secs) if secs else default_s
        except ValueError:
            print(f"vsd bench record: {item!r}: the duration after ':' must be seconds", file=sys.stderr)
            return None
        if parse_variants("record", name, VARIANTS, d) is None:
            return None
        out.append((name, d))
    if not out:
        return parse_variants("record", "", VARIANTS, default_s)
    return out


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
    if name in ("jpeg", "raw", "jpeg+view"):
        images = name.split("+")[0]
        path = os.path.join(workdir, f"bench-{k}-{images}.mcap")
        over["record"] = {"enabled": True, "path": path, "images": images}
    if name in ("view", "jpeg+view"):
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
        d.wait(duration_s=duration_s / 2.0)  # the halves: the run-to-run noise of one run
        mid = d.stats.cycles, d.stats.missed
        d.wait(duration_s=duration_s / 2.0)
        end = d.stats.cycles, d.stats.missed  # before the shutdown's resting cycles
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
    halves = None
    lateness = s["lateness_us"]
    if end[0] <= d.stats.capacity:  # every cycle's lateness still in the stats ring
        lat = d.stats.lateness_ns
        whole = lateness_summary(lat[warm[0]:end[0]], end[1] - warm[1])
        cycles, missed, lateness = whole["cycles"], whole["missed"], whole["lateness_us"]
        halves = [lateness_summary(lat[warm[0]:mid[0]], mid[1] - warm[1]),
                  lateness_summary(lat[mid[0]:end[0]], end[1] - mid[1])]
    out = {"cycles": cycles, "missed": missed, "missed_pct": missed_pct(missed, cycles),
           "lateness_us": lateness, "halves": halves, "duration_s": duration_s,
           "cpu_control_process_pct": cpu["process_pct"],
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
    p.add_argument("--duration", type=float, default=60.0,
                   help="seconds measured per variant without its own ':SECONDS' (default 60)")
    p.add_argument("--variants", default=",".join(VARIANTS),
                   help=f"comma-separated name[:seconds], of {', '.join(VARIANTS)}")
    p.add_argument("--plan", choices=["quiet"],
                   help=f"quiet: the issue's measurement, {QUIET_PLAN} with --kill (about 21 min)")
    p.add_argument("--config", help="daemon config (default: the embedded simulated default)")
    p.add_argument("--json", metavar="FILE")
    p.add_argument("--kill", action="store_true",
                   help="after each recording variant, SIGKILL the recorder and read the file: seconds lost")
    a = p.parse_args(argv)
    plan = parse_plan(QUIET_PLAN if a.plan == "quiet" else a.variants, a.duration)
    if plan is None:
        return 2
    kill = a.kill or a.plan == "quiet"
    results: dict = {}
    with tempfile.TemporaryDirectory(prefix="vsd-bench-record-") as workdir:
        for k, (name, duration_s) in enumerate(plan):
            key = name if name not in results else f"{name}#{k}"
            r = results[key] = run_variant(name, duration_s, a.config, workdir, k, kill=kill)
            lat = r["lateness_us"]
            extra = (f"  mcap {r['mcap_mb_per_min']} MB/min ({r['frames_recorded_per_s']} frames/s recorded)"
                     if "mcap_mb_per_min" in r else "")
            rec = r["recorder"]
            print(f"{key:9s} {duration_s:5.0f} s cycles {r['cycles']:6d}  missed {r['missed']} ({r['missed_pct']:.4f} %)"
                  f"  lateness p50 {lat['p50']:.1f} p99 {lat['p99']:.1f} max {lat['max']:.1f} us  camera dropped "
                  f"{r['camera_frames_dropped']}/{r['frames']}  ring: cycles dropped {rec.get('cycles_dropped', 0)}, "
                  f"frames sent {rec.get('frames_sent', 0)} dropped {rec.get('frames_dropped', 0)}{extra}", flush=True)
            for h, half in enumerate(r.get("halves") or []):
                if half["lateness_us"]:
                    print(f"{'':9s} half {h + 1}: missed {half['missed']} ({half['missed_pct']:.4f} %)  lateness p99 "
                          f"{half['lateness_us']['p99']:.1f} us", flush=True)
            if "sigkill" in r:
                print(f"{'':9s} SIGKILLed recorder: {r['sigkill']}", flush=True)
    found = checks(results)
    with open("/proc/loadavg") as f:
        load = f.read().split()[:3]
    report = {"plan": [list(x) for x in plan], "loadavg": load, "results": results, "checks": found,
              "noise": "p99_noise_us / missed_noise_pp: the two halves of the none run"}
    print(json.dumps(found))
    print(f"load average at the end: {' '.join(load)}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(report, f, indent=2)
    return 0 if all(c["met"] for c in found.values()) else 1
