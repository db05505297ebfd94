"""A loopback Universal Robots controller emulator that the unmodified ur-rtde client talks to.

RTDE on 30004 (protocol v2, recipes), the dashboard server on 29999, the script port on 30003,
and behind them an emulation of ur_rtde's control script (its register command protocol and
watchdog) driving a kinematic UR5e/UR10e (or CB3 UR5/UR10) model.  Faults are injected from
the command line or the JSON fault port (see fault_port.py).  Each instance binds its own
127.0.0.N address because the ports are fixed.  Modules: rtde_types (field table),
rtde_server, line_servers (dashboard, script port), script (the control script), controller
(modes, registers, watchdog, safety), arm + kinematics (the model), emulator (wiring),
cli, process (start/stop as a child process).
"""
