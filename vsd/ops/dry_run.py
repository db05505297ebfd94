"""``vsd check-config FILE`` / ``vsd run --dry-run``: validate a config and look at the
hardware read-only (no motion, no torque change), then say what a run would start from.

Steps: the config (ConfigError: exit 2, one line); the robot driver built and checked against
the config (still no I/O); the robot read through its driver's read-only probe (PROBES below,
by driver name, loaded lazily like the drivers; simulated robots are simply opened); the
camera opened for about a second (frame rate and stamps measured) with the robot's pose fed
to a simulated camera; the tracker run on the newest frame (target seen, where, its pose);
the goal's tool pose from that measurement checked against [safety.envelope].
"""

from __future__ import annotations

import importlib
import math
import time
from dataclasses import dataclass, field

import numpy as np

from vsd.errors import ConfigError, HardwareError, VsdError

#: robot driver name -> "module:function" of its read-only probe(driver) -> dict
PROBES = {
    "ur": "vsd.drivers.ur_arm.probe:probe",
    "dynamixel-ptu": "vsd.drivers.dynamixel_ptu.probe:probe",
}
CAMERA_SECONDS = 1.0


@dataclass
class DryRun:
    """The report: ``lines`` to print, ``problems`` (each one line: exit 1), ``data`` (JSON-able)."""

    lines: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    data: dict = field(default_factory=dict)

    def say(self, key: str, text: str) -> None:
        self.lines.append(f"{key + ':':22s}{text}")


def _fmt(v, digits=4) -> str:
    return "[" + ", ".join(f"{x:.{digits}f}" for x in np.asarray(v, float).reshape(-1)) + "]"


def _probe_robot(cfg, robot) -> dict:
    target = PROBES.get(cfg.robot.driver)
    if target is None:  # a simulated robot: opening it touches no hardware
        robot.open()
        try:
            s = robot.read_state(timeout_s=1.0)
            return {"b_T_e": s.b_T_e, "q": s.q, "robot_mode": s.mode, "forced": "nothing (simulated)"}
        finally:
            robot.close()
    module, _, fn = target.partition(":")
    return getattr(importlib.import_module(module), fn)(robot)


def _camera(cfg, b_T_e, report: DryRun):
    """Open the camera ~1 s: rate, stamps, the newest frame (or None)."""
    from vsd.registry import DriverContext, camera_driver_class
    from vsd.runtime.clock import MonotonicClock

    clock = MonotonicClock()
    t0_ns = clock.now_ns()
    # a simulated camera renders from (stamp_s, b_T_e), as the vision process's pose source
    # gives it (vsd/runtime/vision_worker.py): the robot's pose just read, held still
    ctx = DriverContext(section="camera.options", clock_ns=clock.now_ns, config=cfg,
                        pose_source=lambda: ((clock.now_ns() - t0_ns) * 1e-9, b_T_e),
                        extras={"clock": clock, "t0_ns": t0_ns})
    cam = camera_driver_class(cfg.camera.driver).from_config(cfg.camera.options, ctx)
    cam.open()
    frames = []
    try:
        t_end = time.monotonic() + CAMERA_SECONDS
        while time.monotonic() < t_end:
            try:
                frames.append(cam.read(timeout_s=0.5))
            except VsdError:
                break
    finally:
        cam.close()
    if len(frames) < 2:
        report.problems.append(f"camera {cfg.camera.driver}: {len(frames)} frame(s) in {CAMERA_SECONDS:g} s")
        report.say("camera", f"{len(frames)} frame(s) in {CAMERA_SECONDS:g} s")
        return cam, (frames[-1] if frames else None)
    stamps = np.array([f.stamp_ns for f in frames], dtype=np.int64)
    seqs = np.array([f.seq for f in frames])
    fps = (len(frames) - 1) / ((stamps[-1] - stamps[0]) * 1e-9) if stamps[-1] > stamps[0] else math.inf
    monotonic = bool(np.all(np.diff(stamps) > 0))
    gaps = int(np.sum(np.diff(seqs) - 1))
    report.data["camera"] = {"frames": len(frames), "fps": fps, "nominal_fps": cam.info.fps,
                             "stamps_increasing": monotonic, "seq_gaps": gaps,
                             "device_stamps": frames[-1].device_stamp_ns is not None}
    report.say("camera", f"{cfg.camera.driver} {cam.info.width}x{cam.info.height}, {fps:.1f} frames/s measured "
                         f"(nominal {cam.info.fps:g}), stamps {'increasing' if monotonic else 'NOT increasing'}, "
                         f"{gaps} frame(s) skipped, device stamps {'yes' if frames[-1].device_stamp_ns else 'no'}")
    if not monotonic:
        report.problems.append("camera: frame stamps are not increasing")
    return cam, frames[-1]


def _goal_check(cfg, b_T_e, meas, report: DryRun) -> None:
    """Where the goal puts the tool (from the measured target pose) against the envelope."""
    env = cfg.safety.envelope
    if meas is None or not meas.valid or meas.c_T_o is None:
        report.say("goal", "not checked (no target pose)")
        return
    from vsd.control.mount import Mount  # the goal's tool pose depends on where the camera is

    b_T_e_goal = Mount.from_config(cfg.robot).goal_tool_pose(b_T_e, meas.c_T_o, cfg.goal.cd_T_o)
    p = b_T_e_goal[:3, 3]
    report.data["goal_b_T_e"] = b_T_e_goal.tolist()
    outside = []
    if env.workspace_min_b is not None and (np.any(p < env.workspace_min_b) or np.any(p > env.workspace_max_b)):
        outside.append("outside the workspace box")
    for i, (lo, hi) in enumerate(env.keepout_b):
        if np.all(p > lo) and np.all(p < hi):
            outside.append(f"inside keep-out box {i}")
    if env.max_tilt_rad is not None:
        z = b_T_e_goal[:3, :3] @ env.tool_axis_e
        tilt = math.acos(float(np.clip(z @ env.tilt_reference_b, -1.0, 1.0)))
        if tilt > env.max_tilt_rad:
            outside.append(f"tilted {math.degrees(tilt):.1f} deg (max {math.degrees(env.max_tilt_rad):g})")
    if env.max_distance_m is not None:
        dist = float(np.linalg.norm(p - b_T_e[:3, 3]))
        if dist > env.max_distance_m:
            outside.append(f"{dist:.3f} m from the start (max {env.max_distance_m:g})")
    where = f"tool at {_fmt(p, 3)} m"
    if not env.active:
        report.say("goal", f"{where}; no envelope configured")
    elif outside:
        report.say("goal", f"{where}: {'; '.join(outside)}")
        report.problems.append(f"the goal is {outside[0]} ([safety.envelope])")
    else:
        report.say("goal", f"{where}: inside the envelope")


def dry_run(cfg) -> DryRun:
    """The report for ``cfg`` (validated).  ConfigError for what the drivers reject (exit 2);
    HardwareError when the robot cannot be read (exit 1)."""
    from vsd.config import check_against_robot
    from vsd.registry import DriverContext, robot_driver_class

    report = DryRun()
    ctx = DriverContext(section="robot.options", clock_ns=time.monotonic_ns, config=cfg)
    robot = robot_driver_class(cfg.robot.driver).from_config(cfg.robot.options, ctx)
    check_against_robot(cfg, robot.info)
    report.say("config", f"{cfg.source}: valid (name {cfg.name!r}, law {cfg.control.law}, {cfg.robot.rate_hz:g} Hz)")
    st = _probe_robot(cfg, robot)
    b_T_e, q = st["b_T_e"], np.asarray(st["q"], float)
    report.data["robot"] = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in st.items()}
    mode = st.get("robot_mode", "?") + (f", safety {st['safety_mode']}" if "safety_mode" in st else "")
    report.say("robot", f"{cfg.robot.driver} {mode}; forced by the vendor library: {st['forced']}")
    report.say("tool pose", f"{_fmt(b_T_e[:3, 3], 4)} m, axis z {_fmt(b_T_e[:3, 2], 3)} (base frame)")
    report.say("joints", f"{_fmt(np.degrees(q), 2)} deg")
    lim = cfg.safety.joints.limits_rad if cfg.safety.joints.limits_rad is not None else robot.info.joint_position_limits_rad
    if "servo_limits_rad" in st:
        report.say("servo limits", f"{_fmt(np.degrees(st['servo_limits_rad']), 1)} deg; torque "
                                   f"{'on' if any(st['torque_enabled']) else 'off'}; hardware error {st['hardware_error']}")
    if lim is not None:
        lim = np.asarray(lim, float)
        report.say("joint limits", f"{_fmt(np.degrees(lim), 1)} deg")
        out = [k for k in range(min(len(q), lim.shape[0])) if not lim[k, 0] <= q[k] <= lim[k, 1]]
        if out:
            report.problems.append(f"joint {out[0]} at {math.degrees(q[out[0]]):.2f} deg is outside its limits")
    L = cfg.robot.limits
    report.say("command limits", f"velocity {_fmt(L.velocity, 3)}, acceleration {_fmt(L.acceleration, 3)}, "
                                 f"jerk {_fmt(L.jerk, 3)} ({robot.info.command_space})")
    if cfg.safety.envelope.workspace_min_b is not None:
        p = b_T_e[:3, 3]
        e = cfg.safety.envelope
        if np.any(p < e.workspace_min_b) or np.any(p > e.workspace_max_b):
            report.problems.append("the tool is outside the workspace box now")
    from vsd.vision.processing import Processor

    cam, frame = _camera(cfg, b_T_e, report)
    meas = None
    if frame is not None:
        meas = Processor(cfg, cam.info, frame.stamp_ns).process(frame)
        if meas.valid:
            c = meas.points_px.mean(axis=0)
            depth = f", {float(meas.c_T_o[2, 3]):.3f} m away" if meas.c_T_o is not None else ""
            report.say("target", f"seen ({cfg.vision.tracker}), centre at ({c[0]:.1f}, {c[1]:.1f}) px{depth}")
            report.data["target_px"] = meas.points_px.tolist()
        else:
            report.say("target", f"not seen ({cfg.vision.tracker})")
    _goal_check(cfg, b_T_e, meas, report)
    report.data["problems"] = report.problems
    return report


__all__ = ["dry_run", "DryRun", "PROBES", "ConfigError", "HardwareError"]
