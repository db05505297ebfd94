"""An emulated chain of Dynamixel X-series servos (Protocol 2.0) behind a pseudo-terminal.

The unmodified dynamixel-sdk opens the pty like a USB adapter (``vsd emulate dynamixel --link
PATH``).  Modules, one job each:

* ``protocol``: CRC-16, byte stuffing, packet building, a stream parser (pure);
* ``servo``: one servo's control table (from vsd.drivers.dynamixel_control_table: EEPROM/RAM,
  access rights, ranges, factory defaults), instruction semantics, Bus Watchdog, hardware
  errors, first-order motor dynamics (explicit time);
* ``chain``: instruction dispatch on the bus, reply timing (baud, Return Delay), fault injection;
* ``server``: the pty, the symlink, the control socket (JSON lines) and the serving loop;
* ``control``: a client of the control socket; ``launcher``: start it as a child process;
* ``cli``: the command line (``vsd emulate dynamixel`` and ``python -m`` this package).

Not emulated: Fast Sync/Bulk Read (0x8A/0x9A, no status sent), control-table backup (0x20),
current/PWM dynamics (those modes hold still), Protocol 1.0.
"""
