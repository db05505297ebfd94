"""The observer's state, 1-sigma and counters in the daemon's state record and message."""

from types import SimpleNamespace

import numpy as np

from vsd.geometry.se3 import hom, rot_from_thetau
from vsd.interfaces import RobotInfo
from vsd.runtime.control_loop import StateWriter
from vsd.runtime.controller import ServoController
from vsd.runtime.records import StateLayout, state_message
from vsd.sim.tracking import config_for


class _Slot:
    def write(self, r):
        self.rec = r.copy()


def _daemon(observer):
    cfg = config_for("arm", observer, False)
    lim = cfg.robot.limits
    info = RobotInfo(name="t", kind="arm", command_space="twist", joint_names=tuple("abcdef"),
                     control_rate_hz=cfg.robot.rate_hz, max_velocity=lim.velocity,
                     max_acceleration=lim.acceleration, max_jerk=lim.jerk)
    ctl = ServoController(cfg, info, kernels="numpy")
    return SimpleNamespace(controller=ctl, stats=SimpleNamespace(cycles=7, missed=0), frames=0,
                           frames_dropped=0, last_meas=None, fault=None, last_state=None)


def test_the_state_message_carries_the_observer():
    d = _daemon("kalman")
    R = rot_from_thetau([0.0, 0.0, 0.3])
    R_meas = np.diag([1e-6] * 3 + [1e-4] * 3)
    for k in range(10):
        d.controller.observer.update(k / 30.0, hom(R, [0.4 + 0.1 * k / 30.0, 0.0, 0.0]), R_meas)
    d.controller.observer.update(10 / 30.0, hom(R, [0.9, 0.0, 0.0]), R_meas)  # an outlier: gated
    lay, slot = StateLayout(6), _Slot()
    w = StateWriter(slot, lay)
    w.write(d, 1.0, "servoing", 0, 0)
    msg = state_message(lay.decode(slot.rec), "twist")
    o = msg["observer"]
    assert o["accepted"] == 10 and o["rejected"] == 1 and o["restarts"] == 0
    assert o["t_s"] == 9 / 30.0
    assert abs(o["b_p_o"][0] - (0.4 + 0.1 * 9 / 30.0)) < 1e-3 and abs(o["v"][0] - 0.1) < 0.05
    np.testing.assert_allclose(o["b_thetau_o"], [0.0, 0.0, 0.3], atol=1e-6)
    assert len(o["sigma"]) == 12 and all(s > 0 for s in o["sigma"])


def test_no_observer_no_block():
    d = _daemon("lowpass")
    lay, slot = StateLayout(6), _Slot()
    StateWriter(slot, lay).write(d, 1.0, "servoing", 0, 0)
    assert "observer" not in state_message(lay.decode(slot.rec), "twist")
