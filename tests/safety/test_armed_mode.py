"""Mode ``armed`` (enabled, waiting for the target; lagadic/visp#1109) apart from ``target_lost``
(the target was being servoed and is gone), in the control step, the state record and the
setpoint rules."""

from __future__ import annotations

import numpy as np

from vsd.modes import SERVO_MODES
from vsd.runtime.records import S, StateLayout, state_message
from vsd.telemetry.setpoints import ENGAGED_MODES

from tests.test_controller import Loop


def test_armed_until_the_target_is_seen_then_target_lost_and_armed_after_enable():
    loop = Loop()
    loop.hidden = lambda t: t < 0.5 or 1.5 <= t
    loop.run(0.4)
    assert loop.ctl.status.mode == "armed"
    assert np.allclose(loop.commands, 0.0)  # waiting: no motion
    loop.run(0.8)  # t = 1.2: seen since 0.5
    assert loop.ctl.status.mode in ("servoing", "converged")
    loop.run(0.7)  # t = 1.9: hidden since 1.5
    assert loop.ctl.status.mode == "target_lost"
    loop.ctl.submit("disable")
    loop.run(0.1)
    assert loop.ctl.status.mode == "disabled"
    loop.ctl.submit("enable")
    loop.run(0.1)
    assert loop.ctl.status.mode == "armed"  # enabled again, the target not seen since


def test_armed_in_the_state_message_and_the_setpoint_rules():
    assert "armed" in SERVO_MODES and "armed" in ENGAGED_MODES  # enable while armed: "already enabled"
    lay = StateLayout(6)
    rec = np.zeros(lay.size)
    rec[S["mode"]] = SERVO_MODES.index("armed")
    assert state_message(lay.decode(rec), "twist")["mode"] == "armed"


def test_vsd_watch_line_names_the_limits_reason():
    from vsd.cli.client import format_state

    line = format_state({"mode": "armed", "limits_hit": True, "limits_reason": ["workspace", "velocity"]})
    assert "[armed]" in line and "limits hit (workspace, velocity)" in line
    assert "limits hit True" in format_state({"mode": "servoing", "limits_hit": True, "limits_reason": 5})


def test_limits_reason_in_the_state_message():
    from vsd.control.envelope import REASON_BITS

    lay = StateLayout(6)
    rec = np.zeros(lay.size)
    rec[S["limits_hit"]] = 1.0
    rec[S["limits_reason"]] = REASON_BITS["keepout"] | REASON_BITS["velocity"]
    msg = state_message(lay.decode(rec), "twist")
    assert msg["limits_hit"] is True and msg["limits_reason"] == ["velocity", "keepout"]
