"""Regenerate the replay fixture: a few seconds of ``vsd run`` on the simulated default, recorded
with raw frames, with a gain setpoint and a disable/enable in the middle (so a replay goes
through setpoints, requests and a restart of the servo), stopped with SIGTERM (the resting
cycles and a cleanly closed file).

    python tests/replay/make_fixture.py [OUT.mcap]      (default: tests/replay/data/sim-default-raw.mcap)
    python tests/replay/make_fixture.py --ptu [OUT.mcap] (default: tests/replay/data/ptu-emulated.mcap)

``--ptu``: 2.5 s of configs/ptu-emulated.toml (the Dynamixel driver on its emulator, a
joint-velocity robot: the replay needs the driver's Jacobian), measurements only (no images).

Kept small (< 2 MB): the camera is 320 x 240 px (fx = fy = 300 px, the same field of view as
the default's 640 x 480 at 600 px) without sensor noise (noise does not compress), the run
lasts about 3 s of control.  The daemon listens on a free loopback port.  The fixture is what
the run did (timing, dropped frames): regenerate it when the recording schema changes, then
check ``vsd replay OUT`` reproduces it.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

HERE = Path(__file__).resolve().parent
DEFAULT_OUT = HERE / "data" / "sim-default-raw.mcap"
PTU_OUT = HERE / "data" / "ptu-emulated.mcap"
REPO = HERE.parent.parent
ATTEMPTS = 3

OVERRIDES = [
    'record.images="raw"',
    "camera.width=320", "camera.height=240",
    "camera.fx=300.0", "camera.fy=300.0", "camera.cx=159.5", "camera.cy=119.5",
    "camera.options.noise_sigma=0.0",
    "runtime.progress=\"never\"",
]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", nargs="?", default=None)
    ap.add_argument("--ptu", action="store_true", help="the emulated Dynamixel pan-tilt unit instead")
    args = ap.parse_args(argv)
    out = Path(args.out or (PTU_OUT if args.ptu else DEFAULT_OUT))
    out.parent.mkdir(parents=True, exist_ok=True)
    for attempt in range(1, ATTEMPTS + 1):
        if out.exists():
            out.unlink()
        (ptu if args.ptu else sim_default)(out)
        problem = check(out)
        if problem is None:
            return 0
        print(f"attempt {attempt}: {problem}")
    return 1


def sim_default(out: Path) -> None:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    cmd = [sys.executable, "-m", "vsd.cli.main", "run", "--record", str(out),
           "--set", f'zenoh.listen=["{endpoint}"]']
    for o in OVERRIDES:
        cmd += ["--set", o]
    daemon = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        from vsd.cli.client import open_session, query
        from vsd.telemetry import keys

        session = open_session(SimpleNamespace(zenoh_config=None, connect=endpoint, timeout=60.0))
        try:
            def status() -> dict | None:
                r = query(session, keys.status("sim"), None, 2.0)
                return json.loads(r[0][1]) if r and r[0][0] else None

            def setpoint(field: str, value: str = "") -> None:
                r = query(session, keys.setpoint("sim", field), value.encode(), 3.0)
                print(f"setpoint {field} {value!r}: {r[0][1].decode() if r else 'no answer'}")

            deadline = time.monotonic() + 120.0
            while time.monotonic() < deadline:
                if daemon.poll() is not None:
                    raise SystemExit(f"the daemon exited: {daemon.stdout.read()}")
                s = status()
                if s is not None and s.get("mode") in ("servoing", "converged"):
                    break
                time.sleep(0.1)
            else:
                raise SystemExit("the daemon never started servoing")
            time.sleep(1.0)
            setpoint("gain", "2.5")
            time.sleep(0.7)
            setpoint("disable")
            time.sleep(0.3)
            setpoint("enable")
            time.sleep(1.0)
        finally:
            session.close()
        daemon.send_signal(signal.SIGTERM)
        text, _ = daemon.communicate(timeout=60)
        print(text.strip())
    finally:
        if daemon.poll() is None:
            daemon.kill()
            daemon.wait()


def ptu(out: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    link = f"/tmp/vsd-fixture-ptu-{os.getpid()}"
    cmd = [sys.executable, "-m", "vsd.cli.main", "run", "--config", str(REPO / "configs" / "ptu-emulated.toml"),
           "--duration", "2.5", "--record", str(out), "--set", 'record.images="none"',
           "--set", f'robot.options.port="{link}"', "--set", f'zenoh.listen=["{endpoint}"]',
           "--set", 'runtime.progress="never"']
    r = subprocess.run(cmd, text=True, capture_output=True, timeout=180)
    print(r.stdout.strip(), r.stderr.strip()[-2000:])


def check(out: Path) -> str | None:
    """None when the recording is a good fixture: it replays exactly and (raw frames) the
    recorder kept at least 90 % of the frames the step used; else what is wrong."""
    from vsd.replay.engine import replay
    from vsd.replay.recording import open_recording

    size = os.path.getsize(out)
    print(f"{out}: {size / 1e6:.2f} MB")
    if size > 2e6:
        return f"{size / 1e6:.2f} MB is too big for a fixture"
    res = replay(open_recording(str(out)))
    print(res.summary())
    if not res.reproduced:
        return "the recording does not replay exactly"
    used = res.frames_processed + res.frames_missing
    if res.measurements == "frames" and res.frames_missing > 0.1 * used:
        return f"the recorder dropped {res.frames_missing} of the {used} frames the step used (loaded machine?)"
    return None


if __name__ == "__main__":
    sys.exit(main())
