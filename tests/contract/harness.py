"""What a driver implementation provides to the contract suites.

Each ``tests/contract/impl_<name>.py`` module defines ``ROBOT_IMPLEMENTATIONS`` and/or
``CAMERA_IMPLEMENTATIONS`` (lists of the dataclasses below).  The contract suites
(test_robot_contract.py, test_camera_contract.py) import every impl module and run every
check against every implementation: simulated, emulated, and real hardware when an
environment variable names it (the impl sets ``skip_reason`` otherwise).

``make()`` is a context manager yielding ``(driver, advance)``: the driver constructed but not
opened, and ``advance(seconds)`` which lets that much robot time pass (steps a fake clock for
simulated drivers, sleeps for emulated or real ones).  Leaving the context must stop every
thread and process the implementation started.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, ContextManager


@dataclass
class RobotImpl:
    name: str
    make: Callable[[], ContextManager]
    #: a small safe speed for motion checks along the first command axis (m/s or rad/s)
    test_speed: float = 0.02
    #: relative tolerance of "moved by about v*t" (ramps, discretisation, network jitter)
    motion_tolerance: float = 0.35
    skip_reason: str | None = None


@dataclass
class CameraImpl:
    name: str
    make: Callable[[], ContextManager]
    skip_reason: str | None = None
