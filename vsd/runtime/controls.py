"""The daemon's controls as the setpoint handler sees them (vsd.telemetry.setpoints.DaemonControls).

In-process controls (tests, tools); remote setpoints arrive from the bus process through shared
memory (vsd/runtime/bus_process.py).  Every change is queued to the control thread
(ServoController.submit), which applies it at the start of its next cycle; nothing here
touches the robot directly.  A full queue raises Busy (the change is not made).
"""

from __future__ import annotations

import threading

import numpy as np

from vsd.config import AdaptiveGain
from vsd.control.laws import LAWS
from vsd.telemetry.setpoints import Busy


class Controls:
    def __init__(self, daemon):
        self._d = daemon

    @property
    def _ctl(self):
        return self._d.controller

    def _submit(self, name: str, *args) -> None:
        if self._ctl.submit(name, *args) is False:
            raise Busy()

    def mode(self) -> str:
        if self._d.fault is not None and self._ctl.status.mode not in ("stopped", "disabled"):
            return "fault"
        return self._ctl.status.mode

    def enable(self) -> None:
        """Servo again.  After a robot fault (protective stop, servo hardware error, ...) this is
        the explicit re-enable: the driver's ``reenable()`` (dashboard unlock, servo reboot; it
        may take seconds) runs in a helper thread, and servoing resumes once it succeeded."""
        d = self._d
        if d.needs_reenable():
            threading.Thread(target=self._reenable, name="vsd-reenable", daemon=True).start()
        else:
            self._ctl.submit("enable")

    def _reenable(self) -> None:
        d = self._d
        try:
            d.robot.reenable()
        except Exception as exc:
            d.event({"event": "reenable_failed", "reason": f"{type(exc).__name__}: {exc}"})
            return
        d.fault = None
        d.event({"event": "reenabled"})
        self._ctl.submit("enable")

    def disable(self) -> None:
        self._ctl.submit("disable")

    def stop(self) -> None:
        self._ctl.submit("stop")

    def known_laws(self) -> list[str]:
        kind = self._d.robot.info.command_space
        names = sorted(LAWS)
        if kind == "twist":
            names = [n for n in names if n != "ptu"]
        return names

    def set_law(self, name: str) -> None:
        self._submit("law", name)

    def set_gain(self, gain: float | None, adaptive: tuple[float, float, float] | None) -> None:
        if adaptive is not None:
            self._submit("gain", self._ctl.gain, AdaptiveGain(*map(float, adaptive)))
        else:
            self._submit("gain", float(gain), None)

    def n_points(self) -> int:
        return int(self._d.cfg.target.points.shape[0])

    def image_size(self) -> tuple[int, int]:
        c = self._d.cfg.camera
        return c.width, c.height

    def set_desired_features(self, points_px: np.ndarray) -> None:
        self._submit("goal_pixels", np.asarray(points_px, float).copy())

    def teach(self) -> bool:
        m = self._d.last_meas
        if m is None or not m.valid:
            return False
        self._submit("teach")
        return True

    def hard_limits(self):
        v, a, j = self._ctl.hard_limits
        return v.copy(), a.copy(), j.copy()

    def set_limits(self, velocity, acceleration, jerk) -> None:
        self._submit("limits", np.asarray(velocity, float), np.asarray(acceleration, float),
                         np.asarray(jerk, float))

    def set_target_lost_timeout(self, timeout_s: float) -> None:
        self._submit("timeout", float(timeout_s))

    def status(self) -> dict:
        return self._d.status()
