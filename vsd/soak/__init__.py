"""Fault-injection soak of the real daemon (``vsd soak``).

``vsd run`` runs as a subprocess on an emulated UR arm, an emulated Dynamixel pan-tilt unit or the
embedded simulated default; seeded random faults go in through the emulators' own fault
interfaces, the simulated camera's control port and zenoh setpoints; what the daemon does is
observed from outside (an independent zenoh session, the emulators' motion records on their own
clocks, /proc) and checked per fault.

scenario.py   the faults per robot and the seeded schedule
injectors.py  the hardware under the daemon (emulators, camera port, floods) and how to hurt it
observers.py  zenoh events/state with receive stamps, /proc (RSS, children), daemon stderr
checks.py     pure checks on what was observed (event and mode deadlines, rest, limits, RSS)
report.py     the table and the JSON
runner.py     one soak: start, inject, observe, recover, check, clean up
"""
