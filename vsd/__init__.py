"""vsd: a hardware-in-the-loop visual-servo controller daemon.

Import paths: ``vsd`` (the core, this folder), ``vsd.drivers`` (the repository's ``drivers/``
folder: real hardware) and ``vsd.sim_drivers`` (``sim_drivers/``: simulated and emulated
hardware).  The core never imports a driver module directly; see :mod:`vsd.registry`.
"""

__version__ = "0.1.0"
