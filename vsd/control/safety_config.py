"""The ``[safety]`` config section (issue 13): the tool's envelope, joint margins, the
singularity guard.  Parsed here, hooked into :func:`vsd.config.parse_config`; every bad value is
one ConfigError line naming the key.

```toml
[safety]
margin_m = 0.03                  # soft margin of the envelope's faces (m): commands slow down in it
margin_deg = 5.0                 # soft margin of the tilt and joint limits (deg)

[safety.envelope]                # the tool point (TCP, origin of b_T_e) in the base frame
workspace_min = [0.2, -0.4, 0.1] # m; both or neither
workspace_max = [0.8, 0.4, 0.8]
keepout = [{ min = [0.3, -0.1, 0.0], max = [0.5, 0.1, 0.3] }]   # boxes the tool stays out of
max_tilt_deg = 45.0              # angle between the tool axis and the reference axis
tool_axis = [0.0, 0.0, 1.0]      # in the tool frame e
tilt_reference = [0.0, 0.0, -1.0]  # in the base frame (tool pointing down)
max_distance_m = 0.5             # from the tool's position when the daemon started

[safety.joints]
limits_deg = [[-360, 360], ...]  # per joint; default: the driver's own limits
kinematics = "ur5e"              # a twist robot's model (its Jacobian maps twists to joints)

[safety.singularity]             # a twist robot with kinematics; condition number of its Jacobian
lower = 40.0                     # decelerate above (when moving toward the singularity)
hard = 80.0                      # halt at and beyond
```
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from vsd.config_reader import Section
from vsd.errors import ConfigError

KINEMATICS = ("ur5e", "ur10e", "ur5", "ur10")


@dataclass(frozen=True)
class EnvelopeConfig:
    workspace_min_b: np.ndarray | None = None  # (3,) m
    workspace_max_b: np.ndarray | None = None
    keepout_b: tuple[tuple[np.ndarray, np.ndarray], ...] = ()  # ((3,) min, (3,) max) per box, m
    max_tilt_rad: float | None = None
    tool_axis_e: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    tilt_reference_b: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, -1.0]))
    max_distance_m: float | None = None

    @property
    def active(self) -> bool:
        return (self.workspace_min_b is not None or bool(self.keepout_b) or self.max_tilt_rad is not None
                or self.max_distance_m is not None)


@dataclass(frozen=True)
class JointsConfig:
    enabled: bool = False  # [safety.joints] present
    limits_rad: np.ndarray | None = None  # (n, 2); None: the driver's
    kinematics: str | None = None


@dataclass(frozen=True)
class SingularityConfig:
    enabled: bool = False
    lower: float = 40.0
    hard: float = 80.0


@dataclass(frozen=True)
class SafetyConfig:
    margin_m: float = 0.03
    margin_rad: float = math.radians(5.0)
    envelope: EnvelopeConfig = field(default_factory=EnvelopeConfig)
    joints: JointsConfig = field(default_factory=JointsConfig)
    singularity: SingularityConfig = field(default_factory=SingularityConfig)

    @property
    def active(self) -> bool:
        return self.envelope.active or self.joints.enabled or self.singularity.enabled


def _unit(s: Section, name: str, default) -> np.ndarray:
    v = s.vec(name, 3, default)
    n = float(np.linalg.norm(v))
    if n < 1e-9:
        raise ConfigError(s.key(name), "must be a non-zero direction")
    return v / n


def _box(lo: np.ndarray, hi: np.ndarray, key: str) -> None:
    if np.any(hi <= lo):
        i = int(np.argmax(hi <= lo))
        raise ConfigError(key, f"max[{i}] = {hi[i]:g} must be above min[{i}] = {lo[i]:g} (m)")


def parse_safety(root: Section, n_axes: int) -> SafetyConfig:
    """``[safety]`` of the document ``root``; ``n_axes``: the robot's command axes."""
    if not root.has("safety"):
        root.sub("safety")  # marks the key used
        return SafetyConfig()
    s = root.sub("safety")
    margin_m = s.float("margin_m", 0.03, lo=0.0, lo_open=True, hi=1.0)
    margin_rad = math.radians(s.float("margin_deg", 5.0, lo=0.0, lo_open=True, hi=90.0))

    e = s.sub("envelope")
    lo = e.vec("workspace_min", 3, None) if e.has("workspace_min") else None
    hi = e.vec("workspace_max", 3, None) if e.has("workspace_max") else None
    if (lo is None) != (hi is None):
        raise ConfigError(e.key("workspace_max" if hi is None else "workspace_min"),
                          "is required with " + ("workspace_min" if hi is None else "workspace_max"))
    if lo is not None:
        _box(lo, hi, e.key("workspace_max"))
        if np.any(hi - lo <= 2.0 * margin_m):
            raise ConfigError(e.key("workspace_max"), f"the box must be wider than twice safety.margin_m ({margin_m:g} m)")
    boxes = []
    raw = e.raw("keepout", [])
    if not isinstance(raw, list):
        raise ConfigError(e.key("keepout"), "must be a list of tables { min = [x, y, z], max = [x, y, z] }")
    for i, item in enumerate(raw):
        b = Section(item, f"{e.key('keepout')}[{i}]")
        blo, bhi = b.vec("min", 3), b.vec("max", 3)
        b.finish()
        _box(blo, bhi, b.key("max"))
        boxes.append((blo, bhi))
    max_tilt = None
    if e.has("max_tilt_deg"):
        max_tilt = math.radians(e.float("max_tilt_deg", lo=0.0, lo_open=True, hi=180.0))
        if max_tilt <= margin_rad:
            raise ConfigError(e.key("max_tilt_deg"), "must be above safety.margin_deg")
    tool_axis = _unit(e, "tool_axis", [0.0, 0.0, 1.0])
    ref = _unit(e, "tilt_reference", [0.0, 0.0, -1.0])
    max_dist = e.float("max_distance_m", lo=0.0, lo_open=True, hi=100.0) if e.has("max_distance_m") else None
    if max_dist is not None and max_dist <= margin_m:
        raise ConfigError(e.key("max_distance_m"), "must be above safety.margin_m")
    e.finish()
    envelope = EnvelopeConfig(lo, hi, tuple(boxes), max_tilt, tool_axis, ref, max_dist)

    joints = JointsConfig()
    if s.has("joints"):
        j = s.sub("joints")
        limits = None
        if j.has("limits_deg"):
            limits = np.radians(j.array("limits_deg", (None, 2)))
            if np.any(limits[:, 1] <= limits[:, 0]):
                k = int(np.argmax(limits[:, 1] <= limits[:, 0]))
                raise ConfigError(j.key("limits_deg"), f"[{k}]: the upper limit must be above the lower")
            if np.any(limits[:, 1] - limits[:, 0] <= 2.0 * margin_rad):
                raise ConfigError(j.key("limits_deg"), "each range must be wider than twice safety.margin_deg")
        kin = j.str("kinematics", "", choices=("",) + KINEMATICS) or None
        joints = JointsConfig(True, limits, kin)
        j.finish()
    sing = SingularityConfig()
    if s.has("singularity"):
        g = s.sub("singularity")
        sing = SingularityConfig(True, g.float("lower", 40.0, lo=1.0, hi=1e6), g.float("hard", 80.0, lo=1.0, hi=1e6))
        g.finish()
        if sing.hard <= sing.lower:
            raise ConfigError("safety.singularity.hard", f"must be above safety.singularity.lower ({sing.lower:g})")
        if joints.kinematics is None:
            raise ConfigError("safety.singularity", "needs safety.joints.kinematics (the arm's model)")
    s.finish()
    return SafetyConfig(margin_m, margin_rad, envelope, joints, sing)
