"""The daemon's servo modes, published every cycle and checked by the setpoint rules.

servoing: commanding motion toward the goal; converged: at the goal (still servoing);
target_lost: no fresh measurement, the robot is brought to rest; armed: enabled and waiting for
the target, not seen since the start or the last enable (at rest; servoing begins when it is seen);
disabled: not commanding
motion (explicit disable, or after a robot fault once the robot is back); stopped: halted by
a stop setpoint or at shutdown; fault: the robot refuses motion (protective stop, servo error).
"""

SERVO_MODES = ("servoing", "converged", "target_lost", "disabled", "stopped", "fault", "armed")
