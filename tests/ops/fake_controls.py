"""An in-memory DaemonControls test double (unit and fuzz tests of the setpoint handler only;
the integration tests run the real daemon).  It records every call and every contract
violation (an argument the handler should never have passed), so tests can assert both the
effect and that nothing invalid got through."""

from __future__ import annotations

import copy
import math

import numpy as np


class FakeControls:
    def __init__(self, n_points: int = 4, image_size=(640, 480), n_axes: int = 6, mode: str = "disabled"):
        self._mode = mode
        self.law = "ibvs"
        self.laws = ["ibvs", "pbvs", "ibvs_desired"]
        self.gain: float | None = 1.5
        self.adaptive: tuple[float, float, float] | None = None
        self._n_points = n_points
        self._image_size = image_size
        self.desired = np.array([[270.0, 190.0], [370.0, 190.0], [370.0, 290.0], [270.0, 290.0]])[:n_points]
        self.hard = (np.array([0.25, 0.25, 0.25, 1.0, 1.0, 1.0])[:n_axes],
                     np.array([1.0, 1.0, 1.0, 3.0, 3.0, 3.0])[:n_axes],
                     np.array([20.0, 20.0, 20.0, 60.0, 60.0, 60.0])[:n_axes])
        self.limits = tuple(a.copy() for a in self.hard)
        self.target_lost_timeout_s = 0.25
        self.measurement_valid = True
        self.measurement = np.array([[250.0, 170.0], [390.0, 175.0], [385.0, 300.0], [255.0, 310.0]])[:n_points]
        self.calls: list[str] = []
        self.violations: list[str] = []
        self.fail_next: str | None = None  # name of a setter that raises once

    # -- helpers for tests ---------------------------------------------------------------
    def snapshot(self) -> dict:
        return copy.deepcopy({
            "mode": self._mode, "law": self.law, "gain": self.gain, "adaptive": self.adaptive,
            "desired": self.desired.tolist(), "limits": [a.tolist() for a in self.limits],
            "target_lost_timeout_s": self.target_lost_timeout_s,
        })

    def _call(self, name: str) -> None:
        self.calls.append(name)
        if self.fail_next == name:
            self.fail_next = None
            raise RuntimeError(f"{name} refused by the fake daemon")

    # -- DaemonControls ------------------------------------------------------------------
    def mode(self) -> str:
        return self._mode

    def enable(self) -> None:
        self._call("enable")
        self._mode = "servoing"

    def disable(self) -> None:
        self._call("disable")
        self._mode = "disabled"

    def stop(self) -> None:
        self._call("stop")
        self._mode = "stopped"

    def known_laws(self) -> list[str]:
        return list(self.laws)

    def set_law(self, name: str) -> None:
        self._call("set_law")
        if name not in self.laws:
            self.violations.append(f"set_law({name!r})")
        self.law = name

    def set_gain(self, gain, adaptive) -> None:
        self._call("set_gain")
        if (gain is None) == (adaptive is None):
            self.violations.append(f"set_gain({gain!r}, {adaptive!r})")
        if gain is not None and not (math.isfinite(gain) and 0 < gain <= 100):
            self.violations.append(f"set_gain({gain!r})")
        if adaptive is not None and not all(math.isfinite(x) and x > 0 for x in adaptive):
            self.violations.append(f"set_gain(adaptive={adaptive!r})")
        self.gain, self.adaptive = gain, adaptive

    def n_points(self) -> int:
        return self._n_points

    def image_size(self):
        return self._image_size

    def set_desired_features(self, points_px) -> None:
        self._call("set_desired_features")
        p = np.asarray(points_px)
        w, h = self._image_size
        if p.shape != (self._n_points, 2) or not np.all(np.isfinite(p)) or np.any(p < 0) \
                or np.any(p[:, 0] >= w) or np.any(p[:, 1] >= h):
            self.violations.append(f"set_desired_features({p!r})")
        self.desired = p.copy()

    def teach(self) -> bool:
        self._call("teach")
        if not self.measurement_valid:
            return False
        self.desired = self.measurement.copy()
        return True

    def hard_limits(self):
        return tuple(a.copy() for a in self.hard)

    def set_limits(self, velocity, acceleration, jerk) -> None:
        self._call("set_limits")
        for new, hard in zip((velocity, acceleration, jerk), self.hard):
            new = np.asarray(new)
            if new.shape != hard.shape or not np.all(np.isfinite(new)) or np.any(new <= 0) or np.any(new > hard):
                self.violations.append(f"set_limits({new!r})")
        self.limits = tuple(np.asarray(a, float).copy() for a in (velocity, acceleration, jerk))

    def set_target_lost_timeout(self, timeout_s: float) -> None:
        self._call("set_target_lost_timeout")
        if not (math.isfinite(timeout_s) and 0 < timeout_s <= 60):
            self.violations.append(f"set_target_lost_timeout({timeout_s!r})")
        self.target_lost_timeout_s = timeout_s

    def status(self) -> dict:
        return {"mode": self._mode, "law": self.law}

