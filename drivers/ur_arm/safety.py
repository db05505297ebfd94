"""UR safety state: the enumerations, the mapping of robot/safety/program state to a vsd mode,
and the explicit re-enable procedure (unlock, power on, brake release, new control script).

Pure functions here except ``reenable_robot``, which talks to the dashboard server.
"""

from __future__ import annotations

import math
import time

from vsd.errors import SafetyStop, Timeout

# UR enumerations (ur-rtde-notes.md section 3)
ROBOT_MODE_RUNNING, ROBOT_MODE_POWER_OFF, ROBOT_MODE_IDLE = 7, 3, 5
SAFETY_NORMAL, SAFETY_REDUCED, SAFETY_PROTECTIVE, SAFETY_SAFEGUARD = 1, 2, 3, 5
SAFETY_ESTOPS = (6, 7)
RUNTIME_PLAYING = 2


def mode_from_status(connected: bool, robot_mode: int, safety_mode: int, runtime_state: int,
                     latch: str | None, loss: str | None = None) -> tuple[str, tuple[str, ...]]:
    """Map the robot's status to a vsd.interfaces.ROBOT_MODES entry and fault strings.

    ``latch``: the reason the driver still refuses motion (cleared by ``reenable()``), or None.
    ``loss``: what happened to a lost link (``link.describe_loss``), when known.
    """
    if not connected:
        return "disconnected", (loss or "RTDE connection lost",)
    if safety_mode in SAFETY_ESTOPS:
        return "emergency_stop", (f"emergency stop (safety mode {safety_mode})",)
    if safety_mode in (SAFETY_PROTECTIVE, SAFETY_SAFEGUARD, 12, 13):
        return "protective_stop", (f"protective/safeguard stop (safety mode {safety_mode})",)
    if safety_mode not in (SAFETY_NORMAL, SAFETY_REDUCED):
        return "fault", (f"safety fault (safety mode {safety_mode})",)
    if robot_mode != ROBOT_MODE_RUNNING:
        return "idle", (f"robot not running (robot mode {robot_mode})",)
    if runtime_state != RUNTIME_PLAYING:
        return "program_stopped", (f"control script not running (runtime state {runtime_state})",)
    if latch is not None:
        return "idle", (f"re-enable required: {latch}",)
    return "running", ()


def limit_twist(v: list[float], last: list[float], v_max: list[float],
                dv_max: list[float]) -> tuple[list[float], bool, bool]:
    """Hard limits on a twist (6 floats, m/s and rad/s): the velocity bound ``v_max`` (direction
    kept) and the change since ``last`` bounded by ``dv_max`` (one control period's worth of
    acceleration).  Returns (limited twist, velocity clipped, acceleration clipped).

    Plain floats: six numpy operations on (6,) arrays cost ~10x more per control cycle."""
    clipped_v = clipped_a = False
    ratio = max(abs(x) / m for x, m in zip(v, v_max))
    if ratio > 1.0:
        v = [x / ratio for x in v]
        clipped_v = True
    dv = [x - y for x, y in zip(v, last)]
    ratio = max(abs(d) / s for d, s in zip(dv, dv_max))
    if ratio > 1.0:
        v = [y + d / ratio for y, d in zip(last, dv)]
        clipped_a = True
    return v, clipped_v, clipped_a


def speedl_ramp(v: list[float], last: list[float], period_s: float, a_linear: float, a_angular: float,
                cap: float) -> float:
    """The acceleration argument of one speedL (m/s^2 for the linear part of the twist, and the
    same number in rad/s^2 for the angular part: speedL has one).

    speedL moves the robot's TCP twist toward the command at that rate, per part by vector
    norm, on the robot's own tick.  A fixed rate above the limits let a tick take two
    commands' steps at once whenever two writes landed between two ticks (a late cycle, then
    an on-time one; or a late tick of the controller): measured on the emulator's clock, 1.7-1.85x
    the limit for one tick and up to 1.14x over 10 ms.  Here the rate is this command's own
    step since ``last`` (the last command sent), so a tick never takes more than one step: two
    writes between two ticks are spread over two ticks.

    The two parts share the rate: it is the smaller part's step (the other part then ramps
    more slowly than commanded, never faster); a part whose command did not change counts at
    its own limit (``a_linear`` / ``a_angular``: the smallest per-axis acceleration limit of
    the part, under which no axis of it can exceed its limit whatever it still has to catch
    up).  At least the smaller of those two (a robot a step behind still catches up), at most
    ``cap`` (speedl_acceleration)."""
    lin = math.sqrt((v[0] - last[0]) ** 2 + (v[1] - last[1]) ** 2 + (v[2] - last[2]) ** 2) / period_s
    ang = math.sqrt((v[3] - last[3]) ** 2 + (v[4] - last[4]) ** 2 + (v[5] - last[5]) ** 2) / period_s
    need = min(lin if lin > 0.0 else a_linear, ang if ang > 0.0 else a_angular)
    return min(cap, max(min(a_linear, a_angular), need))


def wait_until(pred, deadline: float, what: str) -> None:
    """Poll ``pred`` every 10 ms until true; Timeout at ``deadline`` (time.monotonic s)."""
    while not pred():
        if time.monotonic() > deadline:
            raise Timeout(f"ur: timed out waiting for {what}")
        time.sleep(0.01)


def release_safety_stop(receive, host: str, deadline: float) -> None:
    """The dashboard part of a re-enable: unlock a protective stop (retried while the
    controller's 5 s rule refuses) and close the popup; after a released emergency stop, power
    on and release the brakes.  SafetyStop while an emergency stop is engaged; Timeout at
    ``deadline``; RuntimeError from ur-rtde."""
    import dashboard_client

    r = receive
    if r.getSafetyMode() in SAFETY_ESTOPS or r.isEmergencyStopped():
        raise SafetyStop("ur: emergency stop engaged: release it on the robot first")
    db = dashboard_client.DashboardClient(host)
    db.connect(2000)
    try:
        if r.getSafetyMode() == SAFETY_PROTECTIVE or r.isProtectiveStopped():
            while True:
                try:
                    db.unlockProtectiveStop()
                    break
                except RuntimeError as exc:  # "Cannot unlock ... until 5s after occurrence"
                    if time.monotonic() > deadline:
                        raise Timeout(f"ur: protective stop not released: {exc}") from None
                    time.sleep(0.25)
            db.closeSafetyPopup()
            wait_until(lambda: r.getSafetyMode() == SAFETY_NORMAL, deadline, "safety mode NORMAL")
        if r.getRobotMode() in (ROBOT_MODE_POWER_OFF, ROBOT_MODE_IDLE):
            db.powerOn()
            wait_until(lambda: r.getRobotMode() in (ROBOT_MODE_IDLE, ROBOT_MODE_RUNNING), deadline, "power on")
            db.brakeRelease()
            wait_until(lambda: r.getRobotMode() == ROBOT_MODE_RUNNING, deadline, "brake release")
    finally:
        try:
            db.disconnect()
        except Exception:
            pass
