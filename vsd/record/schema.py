"""The recorded and live-viewed channels of a ``vsd run``: topic names, the per-cycle record,
and pure functions building the messages (issue 12).

Writers (the recorder and the live view in the bus process, ``vsd sim --record``) and readers
(``vsd replay``, tests) share this module, so a topic or a field is named once.

Times: every stamp inside a record is seconds since the daemon's time origin ``t0`` (the
control clock, ``*_s``); the MCAP log time and the foxglove ``timestamp`` fields are
nanoseconds since the Unix epoch: ``wall_ns(t_s, epoch_t0_ns)``, where ``epoch_t0_ns`` is the
wall-clock time of ``t0`` (stored in the ``vsd`` metadata record).

Encodings: the foxglove well-known types as the SDK stores them (protobuf); the vsd topics as
JSON (schema encoding ``jsonschema``) whose floats are written with ``repr`` precision, so a
replay reads back the exact float64 values (NaN and infinities are written as ``null``; the
per-cycle record has none where a replay needs a number).

Frames (FrameTransforms on ``/tf``): ``base`` -> ``tool`` (the robot's b_T_e), ``tool`` ->
``camera`` (the hand-eye e_T_c), ``camera`` -> ``target`` (the measured c_T_o, when the tracker
gives a pose), ``target`` -> ``goal_camera`` (inv(cd_T_o): where the camera should be).
"""

from __future__ import annotations

import math

import numpy as np

from vsd.telemetry.codec import clean  # noqa: F401  (the one JSON cleaner; schema.clean for callers)

from vsd.modes import SERVO_MODES
from vsd.interfaces import ROBOT_MODES

SCHEMA_VERSION = 1

# -- topics ---------------------------------------------------------------------------------------
TOPIC_IMAGE = "/camera/image"  # foxglove.CompressedImage, JPEG (viewing)
TOPIC_IMAGE_RAW = "/camera/image_raw"  # foxglove.RawImage, lossless (mono8 / bgr8; replay)
TOPIC_CALIBRATION = "/camera/calibration"  # foxglove.CameraCalibration (pinhole, no distortion)
TOPIC_ANNOTATIONS = "/camera/annotations"  # foxglove.ImageAnnotations: tracked + goal points
TOPIC_TF = "/tf"  # foxglove.FrameTransforms
TOPIC_STATE = "/vsd/state"  # JSON: the state message (as on zenoh), at telemetry.state_rate_hz
TOPIC_COMMAND = "/vsd/command"  # JSON: {t_s, cycle, space, values}, every control cycle
TOPIC_TIMING = "/vsd/timing"  # JSON: {t_s, cycle, lateness_us, compute_us, missed}, every cycle
TOPIC_MEASUREMENT = "/vsd/measurement"  # JSON: each new measurement the control step read
TOPIC_SETPOINTS = "/vsd/setpoints"  # JSON: every setpoint request and its reply (applied or not)
TOPIC_EVENTS = "/vsd/events"  # JSON: the daemon's events as published on zenoh
TOPIC_LOG = "/vsd/log"  # foxglove.Log: the same events as log lines
TOPIC_CYCLE = "/vsd/cycle"  # JSON: the per-cycle record (every input and output of the step)
TOPIC_RECORDER = "/vsd/recorder"  # JSON: recorder statistics (drops) about once a second

FRAME_BASE, FRAME_TOOL, FRAME_CAMERA, FRAME_TARGET, FRAME_GOAL = "base", "tool", "camera", "target", "goal_camera"

METADATA_CONFIG = "config"  # MCAP metadata: {"toml": effective config as TOML-like JSON, "source": ...}
METADATA_VSD = "vsd"  # MCAP metadata: schema_version, epoch_t0_ns, n_axes, n_points, command_space, ...

JSON_TOPICS = (TOPIC_STATE, TOPIC_COMMAND, TOPIC_TIMING, TOPIC_MEASUREMENT, TOPIC_SETPOINTS,
               TOPIC_EVENTS, TOPIC_CYCLE, TOPIC_RECORDER)

# -- time -----------------------------------------------------------------------------------------


def wall_ns(t_s: float, epoch_t0_ns: int) -> int:
    """Seconds since t0 -> integer nanoseconds since the Unix epoch."""
    return int(epoch_t0_ns + round(t_s * 1e9))


def _ts(t_s: float, epoch_t0_ns: int):
    from foxglove.messages import Timestamp

    ns = wall_ns(t_s, epoch_t0_ns)
    return Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def finite_or_none(x: float):
    x = float(x)
    return x if math.isfinite(x) else None


# -- the per-cycle record -------------------------------------------------------------------------
# Flags of a cycle (bit values).
F_STEPPED = 1  # ServoController.step ran this cycle
F_WROTE = 2  # the command was written to the robot (then took_effect_s is set)
F_BACKOFF = 4  # inside the fault backoff: no read, no step
F_HW_ERROR = 8  # read/step/write raised a HardwareError/SafetyStop: enabled=False, halt, limiter.reset()
F_ROBOT_FAULT = 16  # the state said the robot cannot move and a new fault was raised: enabled=False
F_RESTING = 32  # the daemon is stopping: controller.resting was set before this cycle
F_NEW_MEAS = 64  # a new measurement was read this cycle (the slot's record changed)
F_HAS_MEAS = 128  # the step had a measurement (new or kept)
F_HAS_STATE = 256  # read_state returned this cycle (the state fields are the state the step read)

# Request codes (stop/disable/enable reached the controller through ctl.submit in this order).
REQUEST_CODES = {"stop": 1, "disable": 2, "enable": 3, "reenable": 4}  # reenable: served by the driver, not submit
REQUEST_NAMES = {v: k for k, v in REQUEST_CODES.items()}

MAX_REQUESTS = 3
MAX_SETPOINTS = 8  # = control_loop.MAX_COMMANDS_PER_CYCLE


class CycleLayout:
    """Offsets of the float64 per-cycle record the control thread writes into its ring.

    ``n_axes``: command values; ``n_joints``: q/dq entries of the robot state; ``n_points``:
    target points; ``meas_n``: vision.measurement.record_size(n_points); ``setpoint_n``: floats
    of the largest command record (runtime.records.command_record_bytes / 8).

    Fixed part, in order: cycle, now_s, command_time_s (what the controller's
    ``command_time_s()`` returned inside the step: the limiter's time; NaN: not called),
    took_effect_s (what ``limiter.took_effect`` got; NaN: not called), flags, mode (index in
    SERVO_MODES after the cycle's fault handling), lateness_us, compute_us, missed,
    n_requests, requests[MAX_REQUESTS], n_setpoints, state_stamp_s, state_mode (index in
    ROBOT_MODES), q[n_joints], dq[n_joints], b_T_e[16], v_b[6], meas[meas_n] (the measurement
    record the step used, as encoded by vision.measurement.encode; all zero when none),
    goal_px[2 n_points] (the controller's goal after the step), command[n_axes] (the step's
    output = what was written), then setpoints[MAX_SETPOINTS][1 + setpoint_n] (the command
    records applied this cycle: [length in floats, record..., zero padding]).
    """

    _FIXED = ("cycle", "now_s", "command_time_s", "took_effect_s", "flags", "mode", "lateness_us",
              "compute_us", "missed", "n_requests")

    def __init__(self, n_axes: int, n_joints: int, n_points: int, meas_n: int, setpoint_n: int):
        self.n_axes, self.n_joints, self.n_points = int(n_axes), int(n_joints), int(n_points)
        self.meas_n, self.setpoint_n = int(meas_n), int(setpoint_n)
        self.idx = {name: i for i, name in enumerate(self._FIXED)}
        o = len(self._FIXED)
        self.requests = o
        o += MAX_REQUESTS
        self.idx["n_setpoints"] = o
        self.idx["state_stamp_s"] = o + 1
        self.idx["state_mode"] = o + 2
        o += 3
        self.q = o
        o += self.n_joints
        self.dq = o
        o += self.n_joints
        self.b_T_e = o
        o += 16
        self.v_b = o
        o += 6
        self.meas = o
        o += self.meas_n
        self.goal_px = o
        o += 2 * self.n_points
        self.command = o
        o += self.n_axes
        self.setpoints = o
        self.setpoint_stride = 1 + self.setpoint_n
        o += MAX_SETPOINTS * self.setpoint_stride
        self.size = o

    @property
    def nbytes(self) -> int:
        return 8 * self.size

    def as_dict(self) -> dict:
        """The layout's sizes (stored in the ``vsd`` metadata: a reader rebuilds the layout)."""
        return {"n_axes": self.n_axes, "n_joints": self.n_joints, "n_points": self.n_points,
                "meas_n": self.meas_n, "setpoint_n": self.setpoint_n}

    def decode(self, rec: np.ndarray, cache: dict | None = None) -> dict:
        """One record (float64 array of ``size``, or its first ``size`` values) as the JSON-ready
        per-cycle message (see record-schema notes; floats exact, NaN -> None).  ``cache``: a
        dict the caller keeps between calls, so an unchanged measurement is decoded once."""
        from vsd.vision.measurement import decode as decode_meas

        i = self.idx
        flags = int(rec[i["flags"]])
        n_req = int(rec[i["n_requests"]])
        n_sp = int(rec[i["n_setpoints"]])
        st_mode = int(rec[i["state_mode"]])
        mode = int(rec[i["mode"]])
        out = {
            "cycle": int(rec[i["cycle"]]),
            "now_s": float(rec[i["now_s"]]),
            "command_time_s": finite_or_none(rec[i["command_time_s"]]),
            "took_effect_s": finite_or_none(rec[i["took_effect_s"]]),
            "flags": flags,
            "stepped": bool(flags & F_STEPPED), "wrote": bool(flags & F_WROTE),
            "backoff": bool(flags & F_BACKOFF), "hw_error": bool(flags & F_HW_ERROR),
            "robot_fault": bool(flags & F_ROBOT_FAULT), "resting": bool(flags & F_RESTING),
            "new_measurement": bool(flags & F_NEW_MEAS),
            "mode": SERVO_MODES[mode] if 0 <= mode < len(SERVO_MODES) else "?",
            "lateness_us": float(rec[i["lateness_us"]]), "compute_us": float(rec[i["compute_us"]]),
            "missed": int(rec[i["missed"]]),
            "requests": [REQUEST_NAMES.get(int(rec[self.requests + k]), "?") for k in range(min(n_req, MAX_REQUESTS))],
            "setpoints": [self._setpoint(rec, k) for k in range(min(n_sp, MAX_SETPOINTS))],
            "state": None,
            "measurement": None,
            "goal_px": rec[self.goal_px:self.command].reshape(self.n_points, 2).tolist(),
            "command": rec[self.command:self.setpoints].tolist(),
        }
        # Setpoint records are kept whole (zero padded to setpoint_n): runtime.records.apply_command
        # takes a record of the exact length for its code (see records.command_length).
        if flags & F_HAS_STATE:
            out["state"] = {
                "stamp_s": float(rec[i["state_stamp_s"]]),
                "mode": ROBOT_MODES[st_mode] if 0 <= st_mode < len(ROBOT_MODES) else "?",
                "q": rec[self.q:self.dq].tolist(), "dq": rec[self.dq:self.b_T_e].tolist(),
                "b_T_e": rec[self.b_T_e:self.v_b].reshape(4, 4).tolist(),
                "v_b": rec[self.v_b:self.meas].tolist(),
            }
        if flags & F_HAS_MEAS:
            raw = rec[self.meas:self.meas + self.meas_n].tobytes()
            if cache is not None and cache.get("raw") == raw:
                out["measurement"] = cache["dict"]
            else:
                m = decode_meas(rec[self.meas:self.meas + self.meas_n])
                out["measurement"] = measurement_dict(m)
                if cache is not None:
                    cache["raw"], cache["dict"] = raw, out["measurement"]
        return out


    def _setpoint(self, rec: np.ndarray, k: int) -> list[float]:
        o = self.setpoints + k * self.setpoint_stride
        n = min(int(rec[o]), self.setpoint_n)
        return rec[o + 1:o + 1 + n].tolist()


def measurement_dict(m) -> dict:
    """A vision.measurement.Measurement as JSON-ready values (exact floats; c_T_o None when absent)."""
    return {
        "seq": int(m.seq), "valid": bool(m.valid), "capture_s": float(m.capture_s), "done_s": float(m.done_s),
        "points_px": m.points_px.tolist(), "Z": m.Z.tolist(),
        "c_T_o": None if m.c_T_o is None else m.c_T_o.tolist(),
        "quality": finite_or_none(m.quality), "processing_s": float(m.processing_s),
        "frames": int(m.frames), "frames_dropped": int(m.frames_dropped),
        "frames_processed": int(m.frames_processed), "iterations": int(m.iterations),
    }


def measurement_from_dict(d: dict):
    """Inverse of :func:`measurement_dict` (replay): the exact Measurement the step read."""
    from vsd.vision.measurement import Measurement

    n = len(d["points_px"])
    return Measurement(valid=bool(d["valid"]), seq=int(d["seq"]), capture_s=float(d["capture_s"]),
                       done_s=float(d["done_s"]), points_px=np.asarray(d["points_px"], float).reshape(n, 2),
                       Z=np.asarray(d["Z"], float).reshape(n),
                       c_T_o=None if d["c_T_o"] is None else np.asarray(d["c_T_o"], float),
                       quality=float(d["quality"] or 0.0), processing_s=float(d["processing_s"]),
                       frames=int(d["frames"]), frames_dropped=int(d["frames_dropped"]),
                       frames_processed=int(d["frames_processed"]), iterations=int(d["iterations"]))


def state_from_dict(d: dict, t0_ns: int = 0):
    """The RobotState a cycle's step read (``stamp_ns`` rebuilt from stamp_s and t0_ns)."""
    from vsd.interfaces import RobotState

    return RobotState(stamp_ns=int(round(t0_ns + d["stamp_s"] * 1e9)), q=np.asarray(d["q"], float),
                      dq=np.asarray(d["dq"], float), b_T_e=np.asarray(d["b_T_e"], float),
                      v_b=np.asarray(d["v_b"], float), mode=d["mode"])


# -- derived JSON messages ------------------------------------------------------------------------


def command_message(cycle: dict, command_space: str) -> dict:
    return {"t_s": cycle["now_s"], "cycle": cycle["cycle"], "space": command_space,
            "values": cycle["command"], "wrote": cycle["wrote"], "mode": cycle["mode"]}


def timing_message(cycle: dict) -> dict:
    return {"t_s": cycle["now_s"], "cycle": cycle["cycle"], "lateness_us": cycle["lateness_us"],
            "compute_us": cycle["compute_us"], "missed": cycle["missed"]}


def setpoint_message(t_s: float, key: str, request, reply: dict) -> dict:
    """One setpoint as it reached the bus process: ``key`` (zenoh key expression), the request
    (``{"payload": text, "via": "query"|"put"}``) and the handler's reply
    (``{"applied": bool, "reason": str, "field": str, "value": ...}``: a rejection says why)."""
    return clean({"t_s": t_s, "key": key, "request": request, "reply": reply,
                  "applied": bool(reply.get("applied", False))})


# -- foxglove messages ----------------------------------------------------------------------------


def compressed_image(jpeg: bytes, t_s: float, epoch_t0_ns: int):
    from foxglove.messages import CompressedImage

    return CompressedImage(timestamp=_ts(t_s, epoch_t0_ns), frame_id=FRAME_CAMERA, data=jpeg, format="jpeg")


def raw_image(image: np.ndarray, t_s: float, epoch_t0_ns: int):
    """``image``: (H,W) uint8 -> mono8, (H,W,3) uint8 BGR -> bgr8."""
    from foxglove.messages import RawImage

    h, w = image.shape[:2]
    enc = "mono8" if image.ndim == 2 else "bgr8"
    step = w * (1 if image.ndim == 2 else image.shape[2])
    return RawImage(timestamp=_ts(t_s, epoch_t0_ns), frame_id=FRAME_CAMERA, width=w, height=h,
                    encoding=enc, step=step, data=np.ascontiguousarray(image).tobytes())


def camera_calibration(K: np.ndarray, width: int, height: int, t_s: float, epoch_t0_ns: int, scale: float = 1.0):
    """Pinhole K (3x3, px) for an image of width x height (already scaled by ``scale``)."""
    from foxglove.messages import CameraCalibration

    Ks = np.asarray(K, float).copy()
    Ks[:2] *= scale
    P = np.zeros((3, 4))
    P[:, :3] = Ks
    return CameraCalibration(timestamp=_ts(t_s, epoch_t0_ns), frame_id=FRAME_CAMERA, width=int(width),
                             height=int(height), distortion_model="plumb_bob", D=[0.0] * 5,
                             K=Ks.reshape(-1).tolist(), R=np.eye(3).reshape(-1).tolist(), P=P.reshape(-1).tolist())


def image_annotations(points_px: np.ndarray | None, goal_px: np.ndarray | None, t_s: float, epoch_t0_ns: int,
                      scale: float = 1.0, label: str | None = None):
    """Tracked points (green circles joined as a loop) and goal points (red), in pixels of the
    image as shown (``scale``: the live view's downscale)."""
    from foxglove.messages import (Color, ImageAnnotations, Point2, PointsAnnotation, PointsAnnotationType,
                                   TextAnnotation)

    ts = _ts(t_s, epoch_t0_ns)
    points = []
    for pts, color in ((goal_px, Color(r=1.0, g=0.2, b=0.2, a=1.0)), (points_px, Color(r=0.1, g=1.0, b=0.2, a=1.0))):
        if pts is None or len(pts) == 0 or not np.all(np.isfinite(pts)):
            continue
        p2 = [Point2(x=float(x) * scale, y=float(y) * scale) for x, y in np.asarray(pts).reshape(-1, 2)]
        points.append(PointsAnnotation(timestamp=ts, type=PointsAnnotationType.LineLoop, points=p2,
                                       outline_color=color, thickness=2.0))
        points.append(PointsAnnotation(timestamp=ts, type=PointsAnnotationType.Points, points=p2,
                                       outline_color=color, fill_color=color, thickness=8.0))
    texts = []
    if label:
        texts.append(TextAnnotation(timestamp=ts, position=Point2(x=8.0, y=20.0), text=label, font_size=14.0,
                                    text_color=Color(r=1.0, g=1.0, b=1.0, a=1.0),
                                    background_color=Color(r=0.0, g=0.0, b=0.0, a=0.5)))
    return ImageAnnotations(points=points, texts=texts)


def _quat(R: np.ndarray) -> tuple[float, float, float, float]:
    """Rotation matrix -> unit quaternion (x, y, z, w)."""
    m = np.asarray(R, float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        w, x, y, z = 0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        w, x, y, z = (m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        w, x, y, z = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        w, x, y, z = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s
    n = math.sqrt(x * x + y * y + z * z + w * w) or 1.0
    return x / n, y / n, z / n, w / n


def frame_transform(parent: str, child: str, p_T_c: np.ndarray, t_s: float, epoch_t0_ns: int):
    """The pose of ``child`` in ``parent`` (4x4) as a foxglove FrameTransform."""
    from foxglove.messages import FrameTransform, Quaternion, Vector3

    T = np.asarray(p_T_c, float)
    x, y, z, w = _quat(T[:3, :3])
    return FrameTransform(timestamp=_ts(t_s, epoch_t0_ns), parent_frame_id=parent, child_frame_id=child,
                          translation=Vector3(x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
                          rotation=Quaternion(x=x, y=y, z=z, w=w))


def frame_transforms(t_s: float, epoch_t0_ns: int, b_T_e: np.ndarray | None, e_T_c: np.ndarray,
                     c_T_o: np.ndarray | None, cd_T_o: np.ndarray | None, camera_parent: str = FRAME_TOOL):
    """The frame tree at ``t_s``: base->tool, tool->camera (``camera_parent`` "base": base->camera,
    ``e_T_c`` is then b_T_c: a fixed camera), camera->target (when measured), target->goal_camera
    (when the target is measured: the goal is relative to it)."""
    from foxglove.messages import FrameTransforms

    from vsd.geometry.se3 import inv

    tfs = []
    if b_T_e is not None:
        tfs.append(frame_transform(FRAME_BASE, FRAME_TOOL, b_T_e, t_s, epoch_t0_ns))
    tfs.append(frame_transform(camera_parent, FRAME_CAMERA, e_T_c, t_s, epoch_t0_ns))
    if c_T_o is not None and np.all(np.isfinite(c_T_o)):
        tfs.append(frame_transform(FRAME_CAMERA, FRAME_TARGET, c_T_o, t_s, epoch_t0_ns))
        if cd_T_o is not None:
            tfs.append(frame_transform(FRAME_TARGET, FRAME_GOAL, inv(np.asarray(cd_T_o, float)), t_s, epoch_t0_ns))
    return FrameTransforms(transforms=tfs)


_LOG_LEVELS = {"fault": "Error", "run_ended": "Error", "warning": "Warning", "reenable_failed": "Warning",
               "bus_restarted": "Warning"}


def log_message(ev: dict, epoch_t0_ns: int, name: str = "vsd"):
    """A daemon event (dict) as a foxglove Log line."""
    from foxglove.messages import Log, LogLevel

    from vsd.ops.journal import format_event

    level = getattr(LogLevel, _LOG_LEVELS.get(str(ev.get("event")), "Info"))
    try:
        text = format_event(dict(ev))
    except Exception:
        text = str(ev)
    return Log(timestamp=_ts(float(ev.get("t_s", 0.0) or 0.0), epoch_t0_ns), level=level, message=text,
               name=f"{name}.{ev.get('source', 'daemon')}")


# -- JSON schemas (jsonschema encoding, loose: foxglove reads the fields for plots) ----------------

def json_schema(topic: str) -> dict:
    """A JSON schema for a vsd JSON topic (describes the main fields; extra fields allowed)."""
    num = {"type": ["number", "null"]}
    arr = {"type": "array", "items": num}
    props = {
        TOPIC_COMMAND: {"t_s": num, "cycle": {"type": "integer"}, "space": {"type": "string"}, "values": arr,
                        "wrote": {"type": "boolean"}, "mode": {"type": "string"}},
        TOPIC_TIMING: {"t_s": num, "cycle": {"type": "integer"}, "lateness_us": num, "compute_us": num,
                       "missed": {"type": "integer"}},
        TOPIC_STATE: {"t_s": num, "cycle": {"type": "integer"}, "mode": {"type": "string"},
                      "feature_error_px": num, "command": arr, "gain": num},
        TOPIC_MEASUREMENT: {"seq": {"type": "integer"}, "valid": {"type": "boolean"}, "capture_s": num,
                            "done_s": num, "points_px": {"type": "array"}, "Z": arr},
        TOPIC_SETPOINTS: {"t_s": num, "key": {"type": "string"}, "applied": {"type": "boolean"},
                          "reply": {"type": "object"}},
        TOPIC_EVENTS: {"t_s": num, "event": {"type": "string"}, "source": {"type": "string"}},
        TOPIC_CYCLE: {"cycle": {"type": "integer"}, "now_s": num, "command_time_s": num, "took_effect_s": num,
                      "flags": {"type": "integer"}, "mode": {"type": "string"}, "command": arr,
                      "goal_px": {"type": "array"}, "requests": {"type": "array"}, "setpoints": {"type": "array"},
                      "state": {"type": ["object", "null"]}, "measurement": {"type": ["object", "null"]}},
        TOPIC_RECORDER: {"t_s": num, "frames_dropped": {"type": "integer"}, "cycles_dropped": {"type": "integer"}},
    }[topic]
    return {"type": "object", "title": "vsd" + topic.replace("/vsd/", ".").replace("/", "."), "properties": props}
