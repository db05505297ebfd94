"""Drivers by name, loaded lazily (python-can's backend table is the model).

The core names drivers only as strings here, so a missing vendor library (ur-rtde,
dynamixel-sdk) only affects the user who asked for that driver.  A driver class is built
with ``cls.from_config(options, context)``: ``options`` is the raw ``[robot.options]`` or
``[camera.options]`` table (the driver validates it and raises ConfigError naming the key),
``context`` a :class:`DriverContext`.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any, Callable

from vsd.errors import ConfigError, DriverNotFound

ROBOT_DRIVERS: dict[str, str] = {
    "sim-arm": "vsd.sim_drivers.sim_arm:SimArm",
    "sim-ptu": "vsd.sim_drivers.sim_ptu:SimPTU",
    "ur": "vsd.drivers.ur_arm:URArm",
    "dynamixel-ptu": "vsd.drivers.dynamixel_ptu:DynamixelPTU",
}

CAMERA_DRIVERS: dict[str, str] = {
    "sim": "vsd.sim_drivers.sim_camera:SimCamera",
    "opencv": "vsd.drivers.opencv_camera:OpenCVCamera",
    "image-folder": "vsd.drivers.image_folder_camera:ImageFolderCamera",
}


@dataclass
class DriverContext:
    """What a driver may need from the daemon besides its own options.

    ``section``: the config key prefix for error messages (e.g. "robot.options").
    ``clock_ns``: the monotonic clock to stamp with.  ``config``: the whole validated
    :class:`vsd.config.Config` (simulated drivers read the world and target from it).
    ``pose_source``: for simulated cameras, a callable returning (stamp_ns, w_T_c) the camera
    pose in the world at the latest robot state.  ``extras``: anything else by name.
    """

    section: str
    clock_ns: Callable[[], int]
    config: Any = None
    pose_source: Callable[[], Any] | None = None
    extras: dict[str, Any] = field(default_factory=dict)


def load(table: dict[str, str], name: str, what: str):
    """Import and return the class registered as ``name`` in ``table``.

    An unknown name is a config error (``<what>.driver``); a known driver whose module (or
    vendor library) cannot be imported is DriverNotFound (an installation problem)."""
    try:
        target = table[name]
    except KeyError:
        known = ", ".join(sorted(table))
        raise ConfigError(f"{what}.driver", f"no {what} driver named {name!r} (known: {known})") from None
    module_name, _, attr = target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise DriverNotFound(f"{what} driver {name!r} cannot be loaded: {exc}") from exc
    return getattr(module, attr)


def robot_driver_class(name: str):
    return load(ROBOT_DRIVERS, name, "robot")


def camera_driver_class(name: str):
    return load(CAMERA_DRIVERS, name, "camera")
