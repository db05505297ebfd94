"""Moving targets through the daemon's control step (vsd/sim/tracking.py): the observer and the
LQ servo inside ServoController, on the simulated arm, in simulated time."""

import json

import numpy as np
import pytest

from vsd.runtime.controller import ServoController
from vsd.sim.tracking import CameraModel, TargetMotion, config_for, outlier_response_mm, run_tracking


def _rms(r, from_s):
    return r.summary(from_s, 2.0)["rms_px"]


def test_kalman_follows_a_conveyor_closer_than_the_lowpass_estimate():
    motion = TargetMotion("line", speed_mps=0.1)
    low = run_tracking("arm", motion, "lowpass", False, CameraModel(), duration_s=3.0)
    kal = run_tracking("arm", motion, "kalman", False, CameraModel(), duration_s=3.0)
    assert _rms(kal, 2.0) < 0.5 * _rms(low, 2.0)
    assert not kal.summary(2.0, 2.0)["target_lost"]


def test_the_gate_rejects_10px_outlier_frames_in_the_closed_loop():
    """Every outlier frame (10 px, 1 in 30) is rejected and counted, and the feature error stays
    what it is without them.  (The tool-motion target, 0.2 mm, is the bench's: vsd bench tracking;
    the loop's weakly restored orbit mode makes it a measurement, not a test.)"""
    still = TargetMotion("none")
    clean = run_tracking("arm", still, "kalman", False, CameraModel(), 2.0)
    bad = run_tracking("arm", still, "kalman", False, CameraModel(outlier_every=30, outlier_px=10.0), 2.0)
    assert len(bad.outlier_s) == 2 and bad.rejected >= 2 and clean.rejected < bad.rejected
    assert bad.summary(1.0, 2.0)["max_px"] < 1.5 * clean.summary(1.0, 2.0)["max_px"] + 0.5
    assert outlier_response_mm(clean, clean) == 0.0


def test_lq_servo_in_the_controller_stays_under_the_delay_aware_bound():
    cfg = config_for("arm", "kalman", True, {"control": {"lq": {"q_error": 1e8, "r_command": 1e-6}}})
    from vsd.interfaces import RobotInfo

    lim = cfg.robot.limits
    info = RobotInfo(name="t", kind="arm", command_space="twist", joint_names=tuple("abcdef"),
                     control_rate_hz=cfg.robot.rate_hz, max_velocity=lim.velocity,
                     max_acceleration=lim.acceleration, max_jerk=lim.jerk)
    ctrl = ServoController(cfg, info, kernels="auto")
    assert ctrl.kernels == "numpy"  # the in-flight terms have no compiled version
    for delay_s in (0.0, ctrl.period_s, 2.5 * ctrl.period_s):
        ctrl._delay_s = delay_s
        gain = ctrl.current_gain(0.0)
        assert gain <= ctrl.status.gain_bound
        assert ctrl.status.gain_clamped == (delay_s > 0)  # without delay the dead-beat gain is the bound


def test_lq_servo_tracks_a_noise_free_conveyor():
    r = run_tracking("arm", TargetMotion("line", speed_mps=0.05), "kalman", True,
                     CameraModel(pixel_noise_px=1e-4), duration_s=2.0)
    assert _rms(r, 1.5) < 0.05


@pytest.mark.parametrize("kind", ["circle", "step", "random-walk"])
def test_target_motions_are_continuous_where_they_should_be(kind):
    m = TargetMotion(kind, speed_mps=0.1, radius_m=0.03, period_s=2.0, step_m=0.02, step_at_s=1.0, seed=3)
    t = np.arange(0.0, 3.0, 0.01)
    p = np.array([m.local_offset(x) for x in t])
    assert np.all(p[:, 2] == 0.0) and np.allclose(p[0], 0.0)
    jumps = np.linalg.norm(np.diff(p, axis=0), axis=1)
    if kind == "step":
        assert np.count_nonzero(jumps) == 1 and jumps.max() == pytest.approx(0.02)
    else:
        assert jumps.max() < 0.1 * 0.011 * 2  # at most ~speed x dt
    if kind == "circle":
        assert np.allclose(np.linalg.norm(p[:, :2] - [-0.03, 0.0], axis=1), 0.03)


def test_vsd_sim_target_motion_json_and_plot(tmp_path, capsys):
    from vsd.cli.main import main

    out, plot = tmp_path / "t.json", tmp_path / "t.png"
    assert main(["sim", "--target-motion", "line", "--observer", "lowpass,kalman", "--duration", "1",
                 "--steady-from", "0.5", "--json", str(out), "--plot", str(plot)]) == 0
    doc = json.loads(out.read_text())
    assert [r["observer"] for r in doc["runs"]] == ["lowpass", "kalman"]
    assert len(doc["runs"][0]["t_s"]) == len(doc["runs"][0]["error_px"]) == 501  # 500 Hz, 1 s
    assert plot.stat().st_size > 0 and "steady RMS" in capsys.readouterr().out


@pytest.mark.parametrize("argv, expected", [
    (["--target-motion", "line", "--observer", "magic"], "--observer: unknown 'magic'"),
    (["--target-motion", "line", "--case", "general"], "no --law, --compare or --case"),
    (["--target-motion", "circle", "--fps", "0"], "--fps must be > 0"),
    (["--target-motion", "circle", "--steady-from", "9"], "--steady-from must be in [0, --duration)"),
    ([], "give one of --case CASE or --case-file FILE"),
])
def test_vsd_sim_target_motion_usage_errors(argv, expected, capsys):
    from vsd.cli.main import main

    assert main(["sim", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and expected in err[0]


def test_observer_and_lq_config_errors_name_the_key():
    from vsd.config import load_config
    from vsd.errors import ConfigError

    with pytest.raises(ConfigError, match="control.observer.model"):
        load_config(None, {"control": {"observer": {"model": "jerk"}}})
    with pytest.raises(ConfigError, match="control.lq.q_error"):
        load_config(None, {"control": {"lq": {"q_error": 0.0}}})
    with pytest.raises(ConfigError, match="control.target_motion"):
        load_config(None, {"control": {"target_motion": "psychic"}})
