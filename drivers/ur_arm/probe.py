"""A read-only look at a UR controller for ``vsd check-config`` / ``vsd run --dry-run``.

Only ur-rtde's RTDEReceiveInterface is used: it subscribes to the controller's output stream
and uploads no script, writes no register and sends no motion (RTDEControlInterface, which
the driver uses to move the arm, uploads and starts its control script: not used here).
"""

from __future__ import annotations

import numpy as np

from vsd.errors import HardwareError
from vsd.geometry.se3 import hom, rot_from_thetau

#: ur-rtde's robot and safety mode numbers -> names (UR's RTDE guide)
ROBOT_MODES = {-1: "NO_CONTROLLER", 0: "DISCONNECTED", 1: "CONFIRM_SAFETY", 2: "BOOTING", 3: "POWER_OFF",
               4: "POWER_ON", 5: "IDLE", 6: "BACKDRIVE", 7: "RUNNING", 8: "UPDATING_FIRMWARE"}
SAFETY_MODES = {1: "NORMAL", 2: "REDUCED", 3: "PROTECTIVE_STOP", 4: "RECOVERY", 5: "SAFEGUARD_STOP",
                6: "SYSTEM_EMERGENCY_STOP", 7: "ROBOT_EMERGENCY_STOP", 8: "VIOLATION", 9: "FAULT",
                10: "VALIDATE_JOINT_ID", 11: "UNDEFINED_SAFETY_MODE", 12: "AUTOMATIC_MODE_SAFEGUARD_STOP",
                13: "SYSTEM_THREE_POSITION_ENABLING_STOP"}


def probe(arm) -> dict:
    """The robot's state, read only: ``arm`` is a built (not opened) URArm (its settings name
    the controller).  HardwareError when it cannot be reached."""
    try:
        import rtde_receive
    except ImportError as exc:  # pragma: no cover - the driver class imported it already
        raise HardwareError(f"ur: ur-rtde is not installed ({exc})") from None
    host = arm.settings.host
    try:
        r = rtde_receive.RTDEReceiveInterface(host, float(arm.info.control_rate_hz))
    except RuntimeError as exc:
        hint = ""
        if getattr(arm.settings, "start_emulator", False):
            hint = " (robot.options.start_emulator = true: vsd run starts the emulator; check-config only reads a running one)"
        raise HardwareError(f"ur: cannot read {host}: {exc}{hint}") from None
    try:
        pose = np.asarray(r.getActualTCPPose(), float)
        q = np.asarray(r.getActualQ(), float)
        out = {
            "b_T_e": hom(rot_from_thetau(pose[3:]), pose[:3]),
            "q": q,
            "robot_mode": ROBOT_MODES.get(int(r.getRobotMode()), str(r.getRobotMode())),
            "safety_mode": SAFETY_MODES.get(int(r.getSafetyMode()), str(r.getSafetyMode())),
            "forced": "nothing (RTDE output stream only)",
        }
    finally:
        r.disconnect()
    return out
