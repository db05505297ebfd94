"""The daemon's typed configuration, loaded from TOML and validated before any hardware is touched.

``load_config(path)`` (or ``load_config(None)`` for the embedded simulated default) returns a
:class:`Config`.  Any problem raises :class:`vsd.errors.ConfigError` whose message is one line
naming the key; the CLI prints it and exits with code 2.  Driver-specific tables
(``[robot.options]``, ``[camera.options]``, ``[vision.options]``) are kept raw here and
validated by the driver or tracker that owns them, when it is built (still before opening).
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from vsd.config_reader import Section
from vsd.control.tracking_config import LQConfig, ObserverConfig, parse_lq, parse_observer
from vsd.control.safety_config import SafetyConfig, parse_safety
from vsd.ros2.config import Ros2Config, parse_ros2
from vsd.errors import ConfigError
from vsd.geometry.camera import intrinsics

DEFAULT_CONFIG_NAME = "default.toml"


@dataclass(frozen=True)
class Limits:
    """Per-axis hard limits of the robot command space (m/s, rad/s and derivatives)."""

    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray


@dataclass(frozen=True)
class RobotConfig:
    driver: str
    rate_hz: float
    e_T_c: np.ndarray  # (4,4) camera pose in the end-effector (flange / tilt link) frame
    limits: Limits
    options: dict
    # "hand" (eye-in-hand: e_T_c) or "fixed" (eye-to-hand: b_T_c (4,4), the camera in the base
    # frame, watching a target carried by the tool); vsd/control/mount.py maps the laws' twist
    camera_mount: str = "hand"
    b_T_c: np.ndarray | None = None


@dataclass(frozen=True)
class CameraConfig:
    driver: str
    width: int
    height: int
    fps: float
    K: np.ndarray
    dist: np.ndarray
    options: dict


@dataclass(frozen=True)
class TargetConfig:
    """The known target model: ``points`` (N,3) in the object frame o (m), a planar target
    in o's z = 0 plane; ``kind`` says how the simulated camera draws it."""

    kind: str
    points: np.ndarray
    dot_radius_m: float
    size_m: float  # side of the printed square the points sit on (for rendering)
    dictionary: str = "DICT_4X4_50"  # kind "aruco": the marker's OpenCV dictionary
    marker_id: int = 0  # kind "aruco": the marker's id in that dictionary


@dataclass(frozen=True)
class GoalConfig:
    """The goal: ``cd_T_o`` the desired pose of the target in the desired camera frame."""

    cd_T_o: np.ndarray


@dataclass(frozen=True)
class AdaptiveGain:
    """lambda(x) = (l0 - linf) exp(-slope0 x / (l0 - linf)) + linf, x = ||e|| (see gains.py)."""

    lambda_0: float
    lambda_inf: float
    slope_0: float


@dataclass(frozen=True)
class ControlConfig:
    law: str
    gain: float
    adaptive_gain: AdaptiveGain | None
    target_lost_timeout_s: float
    convergence_px: float
    convergence_hold_s: float
    startup_time_constant_s: float
    rcond: float
    delay_aware: bool  # clamp the gain to the delay-aware oscillation-free bound
    predict: bool  # move measured features to "now" with the robot's own motion
    target_motion: str  # "estimate": estimate the target's velocity, predict it and feed it forward
    target_velocity_filter_s: float  # time constant of that estimate's low-pass filter
    # "kalman": the target observer's table; the LQ servo's table (vsd/control/tracking_config.py)
    observer: ObserverConfig = field(default_factory=ObserverConfig)
    lq: LQConfig = field(default_factory=LQConfig)
    # [control.joint_limit_avoidance]: the null-space secondary task (vsd/control/joint_limit_task.py)
    joint_limit_avoidance: object = None


@dataclass(frozen=True)
class VisionConfig:
    tracker: str
    process: bool  # run acquisition + processing in a separate spawned process
    options: dict


@dataclass(frozen=True)
class SimConfig:
    """The simulated world (used by sim drivers only).

    ``w_T_b``: robot base in the world; ``w_T_o``: target in the world at t = 0;
    ``b_T_e0``: initial end-effector pose in the base frame; ``target_motion``: "none" or
    "circle" (the target moves on a circle of ``motion_amplitude_m`` in its own plane with
    period ``motion_period_s``); ``seed`` for all noise.
    """

    w_T_b: np.ndarray
    w_T_o: np.ndarray
    b_T_e0: np.ndarray
    target_motion: str
    motion_amplitude_m: float
    motion_period_s: float
    seed: int
    e_T_o: np.ndarray | None = None  # robot.camera_mount = "fixed": the target on the tool (4,4)


@dataclass(frozen=True)
class ZenohConfig:
    mode: str
    listen: list[str]
    connect: list[str]
    multicast_scouting: bool
    config_file: str  # optional zenoh JSON5 file merged first (TLS, access control)


@dataclass(frozen=True)
class TelemetryConfig:
    enabled: bool
    state_rate_hz: float
    bus_restart: bool = True  # restart a bus process that died (else the run ends, exit 1)
    bus_max_restarts: int = 3  # per run; one more death ends the run


@dataclass(frozen=True)
class RuntimeConfig:
    fifo_priority: int  # 0 disables SCHED_FIFO for the control thread
    spin_us: float  # sleep until deadline - spin_us, then busy-wait
    gc_mode: str  # "freeze" (gc.freeze after start-up) | "default"
    lock_memory: bool
    cpu_dma_latency: bool
    progress: str  # "auto" | "always" | "never"


@dataclass(frozen=True)
class RecordConfig:
    """``[record]``: MCAP recording in the bus process (vsd/record/recorder.py)."""

    enabled: bool = False  # record from the start (``vsd run --record FILE`` sets it)
    path: str = ""  # the first file; rotation adds .1, .2 ... before .mcap
    dir: str = ""  # where the ``record`` setpoint starts a file ("": the directory of path, else .)
    images: str = "jpeg"  # jpeg | raw (lossless, for replay) | none
    jpeg_quality: int = 85
    rotate_mb: float = 0.0  # start a new file past this size (0: never)
    rotate_s: float = 0.0  # start a new file after this long (0: never)
    flush_s: float = 0.5  # chunks end at least this often: a SIGKILL loses at most about this much (+ the backlog)
    chunk_kb: int = 1024  # target uncompressed chunk size
    compression: str = "zstd"  # zstd | lz4 (faster, larger) | none


@dataclass(frozen=True)
class ViewConfig:
    """``[view]``: the Foxglove WebSocket live view in the bus process (vsd/record/view.py)."""

    enabled: bool = False
    host: str = "127.0.0.1"
    port: int = 8765
    image_rate_hz: float = 15.0  # images at most this often
    image_scale: float = 1.0  # downscale of the viewed images, (0, 1]
    cycle_rate_hz: float = 50.0  # per-cycle topics (command, timing, cycle) at most this often


@dataclass(frozen=True)
class Config:
    name: str
    robot: RobotConfig
    camera: CameraConfig
    target: TargetConfig
    goal: GoalConfig
    control: ControlConfig
    vision: VisionConfig
    sim: SimConfig
    zenoh: ZenohConfig
    telemetry: TelemetryConfig
    runtime: RuntimeConfig
    source: str = "<embedded default>"
    raw: dict = field(default_factory=dict, repr=False)
    record: RecordConfig = field(default_factory=RecordConfig)
    view: ViewConfig = field(default_factory=ViewConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)  # [safety] (vsd/control/safety_config.py)
    ros2: Ros2Config = field(default_factory=Ros2Config)  # [ros2] (vsd/ros2/config.py)


def _limits(s: Section, n: int) -> Limits:
    """Hard limits, each inside the limiter's range (vsd/control/limit_bounds.py)."""
    from vsd.control.limit_bounds import limit_problem

    vecs = {}
    for q in ("velocity", "acceleration", "jerk"):
        vecs[q] = s.vec(q, n, lo=0.0, lo_open=True)
        problem = limit_problem(q, vecs[q])
        if problem is not None:
            raise ConfigError(s.key(q), problem)
    s.finish()
    return Limits(**vecs)


def _options(s: Section, name: str) -> dict:
    v = s.raw(name, {})
    if not isinstance(v, dict):
        raise ConfigError(s.key(name), "must be a table")
    return v


def parse_config(data: dict, source: str = "<dict>") -> Config:
    """Validate a parsed TOML document into a Config (ConfigError on the first problem)."""
    root = Section(data, "")
    name = root.str("name", "sim")
    if not name or any(c in name for c in "/*?#$ ") :
        raise ConfigError("name", "must be a non-empty zenoh key chunk (no / * ? # $ or spaces)")

    r = root.sub("robot")
    driver = r.str("driver")
    n_axes = r.int("axes", 6, lo=1, hi=7)
    mount = r.str("camera_mount", "hand", choices=("hand", "fixed"))
    if mount == "fixed" and not r.has("b_T_c"):
        raise ConfigError("robot.b_T_c", 'is required with robot.camera_mount = "fixed" (the camera in the base frame)')
    if mount == "hand" and r.has("b_T_c"):
        raise ConfigError("robot.b_T_c", 'is only for robot.camera_mount = "fixed" (on the hand: robot.e_T_c)')
    robot = RobotConfig(
        driver=driver,
        rate_hz=r.float("rate_hz", 500.0, lo=1.0, hi=2000.0),
        e_T_c=r.pose("e_T_c", {"xyz": [0.0, 0.0, 0.0]}),
        limits=_limits(r.sub("limits"), n_axes),
        options=_options(r, "options"),
        camera_mount=mount,
        b_T_c=r.pose("b_T_c") if mount == "fixed" else None,
    )
    r.finish()

    c = root.sub("camera")
    width = c.int("width", 640, lo=16, hi=16384)
    height = c.int("height", 480, lo=16, hi=16384)
    fx = c.float("fx", 600.0, lo=1.0, lo_open=True)
    fy = c.float("fy", 600.0, lo=1.0, lo_open=True)
    cx = c.float("cx", (width - 1) / 2.0, lo=0.0, hi=float(width))
    cy = c.float("cy", (height - 1) / 2.0, lo=0.0, hi=float(height))
    camera = CameraConfig(
        driver=c.str("driver"),
        width=width, height=height,
        fps=c.float("fps", 30.0, lo=0.1, hi=1000.0),
        K=intrinsics(fx, fy, cx, cy),
        # 5 numbers (k1 k2 p1 p2 k3) or 8 (OpenCV's rational model: ... k4 k5 k6)
        dist=c.vec("dist", 8 if isinstance(c.table.get("dist"), list) and len(c.table["dist"]) == 8 else 5, [0.0] * 5),
        options=_options(c, "options"),
    )
    c.finish()

    t = root.sub("target")
    size_m = t.float("size_m", 0.12, lo=0.0, lo_open=True, hi=10.0)
    half = 0.5 * size_m * 0.75
    default_points = [[-half, -half, 0.0], [half, -half, 0.0], [half, half, 0.0], [-half, half, 0.0]]
    points = t.array("points", (None, 3), default_points)
    if points.shape[0] < 4:
        raise ConfigError("target.points", f"needs at least 4 points, got {points.shape[0]}")
    kind = t.str("kind", "dots", choices=("dots", "texture", "aruco"))
    for key in ("dictionary", "marker_id"):
        if kind != "aruco" and t.has(key):
            raise ConfigError(t.key(key), f'is only for target.kind = "aruco" (kind is {kind!r})')
    target = TargetConfig(
        kind=kind,
        points=points,
        dot_radius_m=t.float("dot_radius_m", 0.006, lo=0.0, lo_open=True, hi=1.0),
        size_m=size_m,
        dictionary=_marker_dictionary(t) if kind == "aruco" else TargetConfig.dictionary,
        marker_id=t.int("marker_id", 0, lo=0, hi=100000) if kind == "aruco" else TargetConfig.marker_id,
    )
    t.finish()

    g = root.sub("goal")
    goal = GoalConfig(cd_T_o=g.pose("cd_T_o"))
    g.finish()
    if np.any((goal.cd_T_o[:3, :3] @ target.points.T).T[:, 2] + goal.cd_T_o[2, 3] <= 0.0):
        raise ConfigError("goal.cd_T_o", "puts target points behind the desired camera")
    _check_goal_in_image(goal, target, camera)

    k = root.sub("control")
    adaptive = None
    if k.has("adaptive_gain"):
        a = k.sub("adaptive_gain")
        adaptive = AdaptiveGain(
            lambda_0=a.float("lambda_0", lo=0.0, lo_open=True, hi=1000.0),
            lambda_inf=a.float("lambda_inf", lo=0.0, lo_open=True, hi=1000.0),
            slope_0=a.float("slope_0", lo=0.0, lo_open=True, hi=1e6),
        )
        a.finish()
        if adaptive.lambda_0 < adaptive.lambda_inf:
            raise ConfigError("control.adaptive_gain.lambda_0", "must be >= lambda_inf")
    control = ControlConfig(
        law=k.str("law", "ibvs"),
        gain=k.float("gain", 1.0, lo=0.0, lo_open=True, hi=100.0),
        adaptive_gain=adaptive,
        target_lost_timeout_s=k.float("target_lost_timeout_s", 0.25, lo=0.001, hi=60.0),
        convergence_px=k.float("convergence_px", 1.0, lo=0.0, lo_open=True, hi=1000.0),
        convergence_hold_s=k.float("convergence_hold_s", 0.3, lo=0.0, hi=60.0),
        startup_time_constant_s=k.float("startup_time_constant_s", 0.1, lo=0.0, hi=10.0),
        rcond=k.float("rcond", 1e-6, lo=0.0, lo_open=True, hi=0.5),
        delay_aware=k.bool("delay_aware", True),
        predict=k.bool("predict", True),
        # a fixed camera's target rides on the tool: its motion is the robot's own, never estimated
        target_motion=_target_motion(k, mount),
        target_velocity_filter_s=k.float("target_velocity_filter_s", 0.3, lo=0.0, lo_open=True, hi=60.0),
        observer=parse_observer(k),
        lq=parse_lq(k),
        joint_limit_avoidance=_joint_limit_avoidance(k),
    )
    k.finish()
    _check_law(control.law)

    v = root.sub("vision")
    vision = VisionConfig(
        tracker=v.str("tracker", "dots"),
        process=v.bool("process", True),
        options=_options(v, "options"),
    )
    v.finish()
    _check_tracker_target(vision, target)

    s = root.sub("sim")
    sim = SimConfig(
        w_T_b=s.pose("w_T_b", {"xyz": [0.0, 0.0, 0.0]}),
        w_T_o=s.pose("w_T_o", {"xyz": [0.4, 0.0, 0.0]}),
        b_T_e0=s.pose("b_T_e0", {"xyz": [0.4, 0.0, 0.5], "rpy_deg": [180.0, 0.0, 0.0]}),
        target_motion=s.str("target_motion", "none", choices=("none", "circle")),
        motion_amplitude_m=s.float("motion_amplitude_m", 0.02, lo=0.0, hi=10.0),
        motion_period_s=s.float("motion_period_s", 8.0, lo=0.01, hi=1e6),
        seed=s.int("seed", 0, lo=0),
        e_T_o=_sim_e_T_o(s, mount),
    )
    s.finish()
    if mount == "fixed" and sim.target_motion != "none":
        raise ConfigError("sim.target_motion", 'must be "none" with robot.camera_mount = "fixed" (the target rides on the tool)')

    z = root.sub("zenoh")
    zenoh = ZenohConfig(
        mode=z.str("mode", "peer", choices=("peer", "client", "router")),
        listen=z.str_list("listen", ["tcp/127.0.0.1:7447"]),
        connect=z.str_list("connect", []),
        multicast_scouting=z.bool("multicast_scouting", False),
        config_file=z.str("config_file", ""),
    )
    z.finish()
    _check_zenoh(zenoh)

    tl = root.sub("telemetry")
    telemetry = TelemetryConfig(
        enabled=tl.bool("enabled", True),
        state_rate_hz=tl.float("state_rate_hz", 50.0, lo=0.1, hi=1000.0),
        bus_restart=tl.bool("bus_restart", True),
        bus_max_restarts=tl.int("bus_max_restarts", 3, lo=0, hi=100),
    )
    tl.finish()
    if telemetry.state_rate_hz > robot.rate_hz:
        raise ConfigError("telemetry.state_rate_hz", f"must not exceed robot.rate_hz ({robot.rate_hz:g})")

    rt = root.sub("runtime")
    runtime = RuntimeConfig(
        fifo_priority=rt.int("fifo_priority", 80, lo=0, hi=99),
        spin_us=rt.float("spin_us", 200.0, lo=0.0, hi=5000.0),
        gc_mode=rt.str("gc", "freeze", choices=("freeze", "default")),
        lock_memory=rt.bool("lock_memory", True),
        cpu_dma_latency=rt.bool("cpu_dma_latency", True),
        progress=rt.str("progress", "auto", choices=("auto", "always", "never")),
    )
    rt.finish()
    record, view = _record_view(root)
    safety = parse_safety(root, n_axes)
    if control.joint_limit_avoidance is not None and (safety.joints.limits_rad is None or safety.joints.kinematics is None):
        raise ConfigError("control.joint_limit_avoidance", "needs [safety.joints] with limits_deg and kinematics "
                                                           "(the arm's joint limits and model)")
    ros2 = parse_ros2(root.sub("ros2"), name, telemetry.state_rate_hz)
    root.finish()
    if not telemetry.enabled and (record.enabled or view.enabled):
        key = "record.enabled" if record.enabled else "view.enabled"
        raise ConfigError(key, "needs telemetry.enabled = true (the recorder and the live view run in the bus process)")

    return Config(name=name, robot=robot, camera=camera, target=target, goal=goal,
                  control=control, vision=vision, sim=sim, zenoh=zenoh, telemetry=telemetry,
                  runtime=runtime, source=source, raw=data, record=record, view=view,
                  safety=safety, ros2=ros2)


def _joint_limit_avoidance(k: Section):
    from vsd.control.joint_limit_task import parse_joint_limit_avoidance  # noqa: PLC0415

    return parse_joint_limit_avoidance(k)


def _target_motion(k: Section, mount: str) -> str:
    if mount == "hand":
        return k.str("target_motion", "estimate", choices=("estimate", "kalman", "none"))
    value = k.str("target_motion", "none", choices=("estimate", "kalman", "none"))
    if value != "none":
        raise ConfigError("control.target_motion", 'must be "none" with robot.camera_mount = "fixed" '
                                                   "(the target rides on the tool: its motion is the robot's own)")
    return value


def _sim_e_T_o(s: Section, mount: str):
    """``sim.e_T_o``: the simulated target's pose on the tool (fixed camera only; default 5 cm
    along the tool's z axis, facing along it)."""
    if mount == "hand":
        if s.has("e_T_o"):
            raise ConfigError("sim.e_T_o", 'is only for robot.camera_mount = "fixed" (the target carried by the tool)')
        return None
    return s.pose("e_T_o", {"xyz": [0.0, 0.0, 0.05]})


def _record_view(root: Section) -> tuple[RecordConfig, ViewConfig]:
    """``[record]`` and ``[view]`` (issue 12); paths are checked here, not when the file opens."""
    import ipaddress
    import os

    d = RecordConfig()
    s = root.sub("record")
    record = RecordConfig(
        enabled=s.bool("enabled", d.enabled), path=s.str("path", d.path), dir=s.str("dir", d.dir),
        images=s.str("images", d.images, choices=("jpeg", "raw", "none")),
        jpeg_quality=s.int("jpeg_quality", d.jpeg_quality, lo=1, hi=100),
        rotate_mb=s.float("rotate_mb", d.rotate_mb, lo=0.0, hi=1e6),
        rotate_s=s.float("rotate_s", d.rotate_s, lo=0.0, hi=1e7),
        flush_s=s.float("flush_s", d.flush_s, lo=0.05, hi=60.0),
        chunk_kb=s.int("chunk_kb", d.chunk_kb, lo=16, hi=1 << 20),
        compression=s.str("compression", d.compression, choices=("zstd", "lz4", "none")),
    )
    s.finish()
    if record.rotate_mb and record.rotate_mb < 0.1:
        raise ConfigError("record.rotate_mb", f"must be 0 (never) or >= 0.1, got {record.rotate_mb:g}")
    if record.rotate_s and record.rotate_s < 1.0:
        raise ConfigError("record.rotate_s", f"must be 0 (never) or >= 1, got {record.rotate_s:g}")
    if record.enabled and not record.path:
        raise ConfigError("record.path", "is required when record.enabled is true")
    if record.path:
        if not record.path.endswith(".mcap"):
            raise ConfigError("record.path", f"must end in .mcap, got {record.path!r}")
        parent = os.path.dirname(os.path.abspath(record.path))
        if not os.path.isdir(parent):
            raise ConfigError("record.path", f"directory {parent} does not exist")
    if record.dir and not os.path.isdir(record.dir):
        raise ConfigError("record.dir", f"{record.dir!r} is not a directory")

    dv = ViewConfig()
    v = root.sub("view")
    view = ViewConfig(
        enabled=v.bool("enabled", dv.enabled), host=v.str("host", dv.host),
        port=v.int("port", dv.port, lo=0, hi=65535),
        image_rate_hz=v.float("image_rate_hz", dv.image_rate_hz, lo=0.0, lo_open=True, hi=1000.0),
        image_scale=v.float("image_scale", dv.image_scale, lo=0.0, lo_open=True, hi=1.0),
        cycle_rate_hz=v.float("cycle_rate_hz", dv.cycle_rate_hz, lo=0.0, lo_open=True, hi=2000.0),
    )
    v.finish()
    try:
        ipaddress.ip_address(view.host)
    except ValueError:
        if view.host != "localhost":
            raise ConfigError("view.host", f"must be an IP address or localhost, got {view.host!r}") from None
    return record, view


def _check_zenoh(z: ZenohConfig) -> None:
    """Endpoint syntax, a client that can find no router, and a readable, valid config file."""
    from vsd.telemetry.endpoints import endpoint_problem

    for key, endpoints in (("zenoh.listen", z.listen), ("zenoh.connect", z.connect)):
        for i, endpoint in enumerate(endpoints):
            problem = endpoint_problem(endpoint, listen=key == "zenoh.listen")
            if problem is not None:
                raise ConfigError(f"{key}[{i}]", problem)
    if z.mode == "client" and not z.connect and not z.multicast_scouting:
        raise ConfigError("zenoh.connect", "mode = \"client\" needs a router to connect to "
                                           "(zenoh.connect), or zenoh.multicast_scouting = true")
    if z.config_file:
        _check_zenoh_file(z.config_file)


def _check_zenoh_file(path: str) -> None:
    try:
        Path(path).read_bytes()
    except OSError as exc:
        raise ConfigError("zenoh.config_file", f"cannot read {path}: {exc.strerror or exc}") from None
    import zenoh  # only here: parsing the rest of a config never needs it

    try:
        zenoh.Config.from_file(path)
    except Exception as exc:  # zenoh raises ZError with a multi-line parser report
        text = re.sub(r"\s+at /\S+:\d+\.?$", "", " ".join(str(exc).split()))  # no Rust source path
        raise ConfigError("zenoh.config_file", f"{path} is not a valid zenoh config: {text}") from None


def _check_goal_in_image(goal: GoalConfig, target: TargetConfig, camera: CameraConfig) -> None:
    """At the goal every target point must be in the image: a goal the camera cannot see is
    never reached (the tracker reports the target lost as it gets there)."""
    from vsd.geometry.camera import project, transform_points

    px = project(camera.K, transform_points(goal.cd_T_o, target.points))
    outside = (px[:, 0] < 0) | (px[:, 0] > camera.width - 1) | (px[:, 1] < 0) | (px[:, 1] > camera.height - 1)
    if np.any(outside):
        i = int(np.flatnonzero(outside)[0])
        raise ConfigError("goal.cd_T_o", f"puts target.points[{i}] at ({px[i, 0]:.1f}, {px[i, 1]:.1f}) px, "
                                         f"outside the {camera.width}x{camera.height} camera image")


def check_against_robot(cfg: Config, info) -> None:
    """What the config asks of the robot, checked against the driver's ``info``
    (:class:`vsd.interfaces.RobotInfo`, valid before ``open()``): called by the daemon after
    building the driver and before opening it.  ConfigError naming the keys otherwise.

    * ``control.law = "ptu"`` is joint-space: it needs a joint-velocity robot (on a twist robot
      it has no Jacobian and the daemon would sit in ``target_lost``).  The camera-twist laws
      run on a joint-velocity robot too (the twist is mapped through the Jacobian's
      pseudo-inverse), so they are not refused there.
    * The limit vectors have one value per command axis (6 for a twist, one per joint).
    """
    driver = cfg.robot.driver
    if cfg.robot.camera_mount == "fixed" and info.kind != "arm":
        raise ConfigError("robot.camera_mount", f'"fixed" needs an arm carrying the target, but robot.driver = '
                                                f"{driver!r} is a {info.kind}: it cannot carry a target in view "
                                                "of a fixed camera")
    if cfg.control.joint_limit_avoidance is not None and info.command_space != "twist":
        raise ConfigError("control.joint_limit_avoidance", f"runs on a twist robot with an arm model; robot.driver = "
                                                           f"{driver!r} takes {info.command_space} commands")
    if cfg.control.law == "ptu" and info.command_space != "joint_velocity":
        from vsd.control.laws import CAMERA_LAWS

        raise ConfigError("control.law", f'"ptu" is a joint-space law, but robot.driver = {driver!r} takes '
                                         f"{info.command_space} commands (use one of {', '.join(CAMERA_LAWS)})")
    n = 6 if info.command_space == "twist" else len(info.joint_names)
    if cfg.robot.limits.velocity.size != n:
        raise ConfigError("robot.axes", f"robot.driver = {driver!r} has {n} command axes; robot.axes and "
                                        f"robot.limits have {cfg.robot.limits.velocity.size}")
    from vsd.control.safety import check_safety_against_robot  # noqa: PLC0415

    check_safety_against_robot(cfg, info)


def _marker_dictionary(t: Section) -> str:
    """``target.dictionary``: an OpenCV ArUco/AprilTag dictionary name (checked only when given:
    the default needs no OpenCV import)."""
    if not t.has("dictionary"):
        return TargetConfig.dictionary
    name = t.str("dictionary")
    from vsd.sim_drivers.textures import aruco_dictionary  # imports cv2

    try:
        aruco_dictionary(name)
    except ValueError as exc:
        raise ConfigError(t.key("dictionary"), str(exc)) from None
    return name


def _check_tracker_target(vision: VisionConfig, target: TargetConfig) -> None:
    """The tracker can find the target (vsd/vision/trackers/compat.py holds the table)."""
    from vsd.vision.trackers.compat import MARKER_TRACKERS, mismatch

    default_dictionary = None
    if vision.tracker in MARKER_TRACKERS and target.kind == "aruco":
        from vsd.vision.trackers import tracker_class  # the tracker's own default dictionary

        default_dictionary = tracker_class(vision.tracker).default_dictionary
    problem = mismatch(vision.tracker, vision.options, target.kind, target.dictionary, target.marker_id,
                       default_dictionary)
    if problem is not None:
        raise ConfigError(*problem)


def _check_law(name: str) -> None:
    from vsd.control.laws import LAWS  # local: laws import numpy only

    if name not in LAWS:
        raise ConfigError("control.law", f"unknown law {name!r} (known: {', '.join(sorted(LAWS))})")


def default_config_text() -> str:
    return resources.files("vsd.data").joinpath(DEFAULT_CONFIG_NAME).read_text()


def load_config(path: str | Path | None, overrides: dict | None = None) -> Config:
    """Load and validate ``path`` (None: the embedded simulated default).

    ``overrides``: nested dict merged over the file's content (used by tests and the CLI).
    """
    if path is None:
        text, source = default_config_text(), "<embedded default>"
    else:
        p = Path(path)
        try:
            raw = p.read_bytes()
        except OSError as exc:
            raise ConfigError("--config", f"cannot read {p}: {exc.strerror or exc}") from None
        source = str(p)
        text = decode_toml_text(raw, source)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(source, f"not valid TOML: {exc}") from None
    if overrides:
        data = merge(data, overrides)
    return parse_config(data, source)


def decode_toml_text(raw: bytes, source: str) -> str:
    """A config file's bytes as text: TOML is UTF-8 (ConfigError naming the line and byte)."""
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        col = exc.start - (raw.rfind(b"\n", 0, exc.start) + 1) + 1
        raise ConfigError(source, f"not UTF-8 text (TOML must be UTF-8): byte 0x{raw[exc.start]:02x} "
                                  f"at line {line}, column {col}") from None


def merge(base: dict, over: dict) -> dict:
    """Recursive dict merge (``over`` wins); returns a new dict."""
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = merge(out[k], v)
        else:
            out[k] = v
    return out
