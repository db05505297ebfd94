"""The full daemon keeps a moving simulated target centred through the emulated servo chain.

configs/ptu-emulated.toml as shipped (law ptu, 200 Hz, the real dynamixel-sdk into
``vsd emulate dynamixel`` started by the driver), with only the adapter path and the zenoh port
made unique.  The target slides on a 5 cm circle at 1 m (10 s period: +-2.9 deg, about +-30 px
if the unit stood still).  Measured: the centring error, i.e. the distance in px between the
centroid of the tracked dots and the centroid of their goal positions (the image centre), on
every processed frame after a 3 s settling time, over one full period of the motion.
"""

import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from vsd.config import load_config
from vsd.runtime.daemon import Daemon

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "ptu-emulated.toml"
SETTLE_S = 3.0
MEASURE_S = 10.0  # one period of the target's circle
# measured 0.6 px RMS (max 1.3 px) with the daemon's target-motion feed-forward on the quiet 2-core
# VM (2.2-4.7 px before it, the higher at load average 10); a unit standing still: 42.4 px RMS
RMS_BOUND_PX = 3.0
MAX_BOUND_PX = 10.0


def still_unit_rms_px(cfg) -> float:
    """RMS centring error if the unit did not move: the target's centre runs on a circle of radius
    A through its start point, so its distance from the start has RMS sqrt(2) A (in px at depth d)."""
    d = float(np.linalg.norm(cfg.sim.w_T_o[:3, 3] - (cfg.sim.w_T_b @ np.array([0, 0, 0.05, 1]))[:3]))
    return float(cfg.camera.K[0, 0] * cfg.sim.motion_amplitude_m / d * np.sqrt(2.0))


def centring_run(duration_s: float, port: int) -> dict:
    d = tempfile.mkdtemp(prefix="vsd-ptu-")
    link = f"{d}/ttyDXL"
    cfg = load_config(CONFIG, {"robot": {"options": {"port": link}},
                               "zenoh": {"listen": [f"tcp/127.0.0.1:{port}"]}})
    daemon = Daemon(cfg)
    samples, seen = [], set()
    pan = []
    try:
        daemon.start()
        assert Path(link).is_symlink(), "the driver should have started the emulator"
        t_end = time.monotonic() + duration_s
        while time.monotonic() < t_end:
            m = daemon.last_meas
            if m is not None and m.valid and m.seq not in seen:
                seen.add(m.seq)
                goal = daemon.controller.goal_px
                err = np.linalg.norm(m.points_px.mean(axis=0) - goal.mean(axis=0))
                samples.append((m.capture_s, err))
            if daemon.last_state is not None:
                pan.append(float(daemon.last_state.q[0]))
            time.sleep(0.01)
        robot = daemon.robot
        counters = dict(robot.counters)
        events = robot.pop_events()
    finally:
        daemon.shutdown()
        shutil.rmtree(d, ignore_errors=True)
    assert not Path(link).exists(), "closing the driver stops its emulator"
    t0 = daemon.control_start_s
    a = np.array(samples)
    late = a[a[:, 0] > t0 + SETTLE_S]
    return {"rms_px": float(np.sqrt(np.mean(late[:, 1] ** 2))), "max_px": float(late[:, 1].max()),
            "frames": int(len(late)), "pan_range_deg": float(np.degrees(np.ptp(pan[len(pan) // 3:]))),
            "fault": daemon.fault, "counters": counters, "events": events, "summary": daemon.summary(),
            "still_rms_px": still_unit_rms_px(cfg)}


@pytest.mark.timeout(60)
def test_daemon_keeps_moving_target_centred_through_the_emulator():
    r = centring_run(SETTLE_S + MEASURE_S + 2.5, port=17463)  # +2.5 s: vision start-up before control
    print(f"\nPTU centring through the emulator: RMS {r['rms_px']:.2f} px, max {r['max_px']:.2f} px over "
          f"{r['frames']} frames (unit standing still: {r['still_rms_px']:.1f} px RMS, ratio "
          f"{r['still_rms_px'] / r['rms_px']:.1f}); pan swept {r['pan_range_deg']:.1f} deg; bus {r['counters']}; "
          f"summary {r['summary']}")
    assert r["fault"] is None, r["fault"]
    assert r["frames"] > 0.4 * 30 * MEASURE_S  # vision at 30 fps, starved on a loaded machine
    assert r["pan_range_deg"] > 3.0  # the unit really followed the target (+-2.9 deg of motion)
    assert r["counters"]["cycles"] > 150 * MEASURE_S  # ~200 Hz sync read + sync write
    assert r["rms_px"] < RMS_BOUND_PX, r
    assert r["max_px"] < MAX_BOUND_PX, r
