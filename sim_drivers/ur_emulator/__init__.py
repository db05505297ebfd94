"""A loopback Universal Robots controller emulator that the unmodified ur-rtde client talks to.

RTDE on 30004 (protocol v2, recipes), the dashboard server on 29999, the script port on 30003,
and behind them an emulation of ur_rtde's control script (its register command protocol and
watchdog) driving a kinematic UR5e/UR10e (or CB3 UR5/UR10) model.  Faults are injected from
the command line or the JSON fault port (see fault_port.py).  Each instance binds its own
127.0.0.N address because the ports are fixed.  Modules: rtde_types (field table),
rtde_server, line_servers (dashboard, script port), script (the control script), controller
(modes, registers, watchdog, safety), arm + kinematics (the model), emulator (wiring),
cli, process (start/stop as a child process).

Fidelity.  Measured against ur-rtde 1.6.5 (it connects, streams and commands unmodified): the
wire protocol, recipe numbering, the NOT_FOUND / IN_USE replies, the handshake order, the
dashboard strings ur-rtde compares, the status/latch protocol of the script.  Modelled from UR's
documentation: speedl/stopl ramps, servoj-like tracking (first order, time constant = lookahead),
movel/movej trapezoids, joint speed scaling, the watchdog's "stop" action.  Inferred, not
checked against a real controller: the program is PAUSED by a protective stop and needs a new
script after the unlock; an emergency stop ends the program and powers the arm off; the 5 s
unlock rule's reply text; decelerations of the safety stops (PROTECTIVE_STOP_DECEL,
EMERGENCY_STOP_DECEL in controller.py).  Not modelled: dynamics, forces, I/O, tool
communication, the primary/secondary client interfaces (30001/30002), URScript other than
ur_rtde's control script (a received program is reported and ignored).
"""
