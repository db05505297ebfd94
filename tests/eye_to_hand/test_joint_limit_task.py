"""Joint-limit avoidance in the null space of the visual task (vsd/control/nullspace.py,
vsd/control/joint_limit_task.py): the pure projections, the config, and the controller on a
kinematic UR5e (tests/eye_to_hand/joint_loop.py) with wrist 3 driven into its activation band."""

from __future__ import annotations

import numpy as np
import pytest

from vsd.config import load_config
from vsd.control.nullspace import (classical_projector, joint_limit_gradient, norm_projector,
                                   secondary_joint_velocity, switch_weight)
from vsd.errors import ConfigError

from tests.eye_to_hand.joint_loop import JointLoop, overrides

#: wrist 3's upper limit 20 deg (range 80 deg): the goal (14.3 deg) lies in a 0.2 band (above 4 deg)
LIMITS_DEG = [[-360.0, 360.0]] * 5 + [[-60.0, 20.0]]
AVOID = {"gain": 3.0, "activation": 0.2}


def test_gradient_is_zero_inside_the_band_and_pushes_back_beyond():
    lim = np.array([[-1.0, 1.0], [-1.0, 1.0], [-1.0, 1.0]])
    g = joint_limit_gradient(np.array([0.0, 0.9, -0.95]), lim, 0.1, 2.0)  # band edges at +-0.8
    assert g[0] == 0.0 and g[1] == pytest.approx(-0.2) and g[2] == pytest.approx(0.3)


def test_projectors_keep_the_primary_task():
    rng = np.random.default_rng(0)
    J, e, g = rng.normal(size=(3, 6)), rng.normal(size=3), rng.normal(size=6)
    assert np.allclose(J @ classical_projector(J) @ g, 0.0)  # every component kept
    P_n = norm_projector(J, e)
    assert np.dot(e, J @ P_n @ g) == pytest.approx(0.0, abs=1e-12)  # d||e||/dt kept
    assert np.linalg.norm(J @ P_n @ g) > 1e-3  # while the error's direction may change
    J8 = rng.normal(size=(8, 6))  # 4 points on 6 joints: no freedom left near the goal
    assert np.allclose(classical_projector(J8), 0.0, atol=1e-9)
    assert np.allclose(secondary_joint_velocity(J8, np.full(8, 1e-4), g, e_switch=1e-2), 0.0, atol=1e-9)
    assert switch_weight(0.5, 1.0) == 0.0 and switch_weight(3.0, 1.0) == 1.0 and 0 < switch_weight(1.5, 1.0) < 1


def test_the_task_needs_the_joint_limits_and_the_model():
    over = overrides(AVOID, LIMITS_DEG)
    del over["safety"]["joints"]["kinematics"]
    with pytest.raises(ConfigError) as exc:
        load_config(None, over)
    assert exc.value.key == "control.joint_limit_avoidance"
    over = overrides({**AVOID, "activation": 0.6}, LIMITS_DEG)
    with pytest.raises(ConfigError) as exc:
        load_config(None, over)
    assert exc.value.key == "control.joint_limit_avoidance.activation"


@pytest.mark.parametrize("mount", ["hand", "fixed"])
def test_wrist_kept_away_from_its_limit_with_the_same_error_decay(mount):
    off, on = (JointLoop(avoid, LIMITS_DEG, mount=mount).run(3.0) for avoid in (None, AVOID))
    q6_off, q6_on = (np.degrees(np.array(r.q_log)[:, 5]) for r in (off, on))
    # the primary error's decay: the same trajectory (||s - s*|| per frame, px) within 1 % of the start
    e_off, e_on = np.array(off.error_norm_px), np.array(on.error_norm_px)
    assert e_off[0] > 100 and e_off[-1] < 0.1 * e_off[0]
    assert np.max(np.abs(e_on - e_off)) < 0.01 * e_off[0]
    # wrist 3 enters its band (above 4 deg) without the task; with it, it stays lower (never higher),
    # by more than 3 deg at some point of the approach
    assert q6_off.max() > 10.0
    assert np.max(q6_off - q6_on) > 3.0 and np.all(q6_on <= q6_off + 0.1)
    assert q6_on.max() < q6_off.max()
    assert not on.ctl.safety or on.ctl.status.limits_reason == off.ctl.status.limits_reason


def test_outside_the_band_the_task_changes_nothing():
    wide = [[-360.0, 360.0]] * 6
    off, on = JointLoop(None, wide).run(0.5), JointLoop(AVOID, wide).run(0.5)
    assert on.ctl.joint_task is not None and not on.ctl.joint_task.active
    assert np.array_equal(np.array(on.q_log), np.array(off.q_log))
