"""A pan-tilt unit of two Dynamixel X-series servos (Protocol 2.0) through dynamixel-sdk.

One job per module:
  * :mod:`.settings` -- ``[robot.options]`` validated into :class:`PTUSettings`;
  * :mod:`.link` -- the port: open and lock, OS errors -> :class:`BusLost`, reconnect thread;
  * :mod:`.protocol` -- packets, reply validation, sync read/write, the cyclic block;
  * :mod:`.safety` -- rest, Bus Watchdog, hardware errors, reboot;
  * :mod:`.bringup` -- finding and configuring the servos, their limits;
  * :mod:`.driver` -- :class:`DynamixelPTU`, the RobotDriver (registry name "dynamixel-ptu").

SDK flaws handled: outgoing packets are never byte-stuffed by its ``txPacket`` (packets are built
here), timeouts on the wall clock and a 36 ms busy-wait per missing reply (``link.PortHandler``),
no check that a reply answers the request (``protocol``).
"""

try:
    import dynamixel_sdk  # noqa: F401
except ImportError as exc:  # the registry turns this into DriverNotFound for this driver only
    raise ImportError(f"dynamixel-sdk is not installed ({exc}); pip install dynamixel-sdk") from exc

from vsd.drivers.dynamixel_ptu.driver import JOINTS, DynamixelPTU, dither  # noqa: E402
from vsd.drivers.dynamixel_ptu.link import BusLost  # noqa: E402
from vsd.drivers.dynamixel_ptu.settings import PTUSettings, parse_settings  # noqa: E402

__all__ = ["DynamixelPTU", "PTUSettings", "BusLost", "JOINTS", "dither", "parse_settings"]
