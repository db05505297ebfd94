"""Universal Robots arm through ur-rtde: the ``ur`` robot driver (vsd/registry.py names
``vsd.drivers.ur_arm:URArm``).

Modules: options (``[robot.options]``, parsed before any connection), link (probe, building
the ur-rtde pair within a deadline, naming what happened to a lost link), rtde_process (the
pair in a child process, so ur-rtde's own crashes are lost links), safety (UR modes,
the hard limiter, the re-enable procedure), events (reported once, repeats summarised),
driver (the RobotDriver: control-thread calls and the supervisor thread).

Options (``[robot.options]``): host (required), series "e-series" | "cb3", command,
speedl_acceleration, speedl_time, stop_acceleration, servo_lookahead_s, servo_gain,
watchdog_hz, connect_timeout_s, reconnect, reconnect_backoff_s [min, max],
remote_control_check, upper_range_registers, reenable_timeout_s, rtde_thread_priority,
max_state_age_s, tcp_nodelay, rtde_process, start_emulator, emulator_args.  See configs/ur-eseries.toml.
"""

from .driver import URArm
from .link import probe_rtde
from .options import URSettings, parse_settings
from .safety import mode_from_status

__all__ = ["URArm", "URSettings", "mode_from_status", "parse_settings", "probe_rtde"]
