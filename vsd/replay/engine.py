"""The replay: the recorded cycles fed again to a ServoController built from the recorded
config (plus overrides).  Nothing moves: no driver is opened, the robot states are the
recorded ones, and each replayed command is compared with the recorded one.

Per cycle, in the control loop's order (vsd/runtime/control_loop.py; the record's fields are
described in vsd.record.schema.CycleLayout):

1. ``resting`` -> ``controller.resting``; the stop/disable/enable requests -> ``submit`` (an
   enable served by the driver's ``reenable`` is not submitted, as in the loop);
2. a cycle in the fault backoff, or one whose state read failed, runs no step;
3. the setpoint records -> ``records.apply_command``; the measurement: a new Measurement
   object when the record says a new one was read (the step tells "new" by identity), re-made
   from the raw frame by the configured tracker when frames were recorded raw, else the
   recorded one;
4. ``step(now_s, state, measurement)`` with ``command_time_s()`` returning the recorded value,
   then ``limiter.took_effect`` with the recorded write time; a new robot fault or a hardware
   error disables the controller (and the error resets the limiter), as the loop did.

A record whose ``resting`` flag says False though the step saw True (Daemon.shutdown sets it
from another thread, between the record's read and the step's) shows as a recorded "stopped"
with no stop pending: resting is set then (noted).

Reproduction: with the recorded config the replayed commands equal the recorded ones to
``tol`` (1e-9) -- the step is deterministic in these inputs; the first cycle where they do not
is reported (:class:`vsd.replay.compare.Divergence`), and so is the first re-made measurement
that differs from the recorded one.  With overrides (another law, gain, tracker...) the
commands are what the robot would have been commanded at the recorded states (open loop: the
recorded robot did not move the way the replayed commands would have moved it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from vsd.record import schema as sc
from vsd.replay.compare import Divergence, field_name, first_difference, max_abs_difference
from vsd.replay.recording import FrameSource, Recording, RecordingError

TOLERANCE = 1e-9


@dataclass
class ReplayOptions:
    """``overrides``: config overrides (nested dict, as ``--set``); ``kernels``: the step's
    implementation ("numpy", the reference; "compiled"; "auto"); ``use_frames``: re-run the
    tracker on raw frames when recorded ("auto": yes when there are raw frames); ``tol``:
    reproduction tolerance; ``max_cycles``: stop after this many cycles (None: all)."""

    overrides: dict = field(default_factory=dict)
    kernels: str = "numpy"
    use_frames: str = "auto"  # "auto" | "always" | "never"
    tol: float = TOLERANCE
    max_cycles: int | None = None


@dataclass
class ReplayResult:
    """Per replayed cycle: ``cycle`` numbers, ``t_s`` (now_s), ``recorded`` and ``replayed``
    commands (k, n_axes), ``recorded_mode`` / ``replayed_mode``; the summary fields."""

    path: str
    command_space: str
    law: str
    gain: float
    tracker: str
    overrides: dict
    kernels: str
    measurements: str  # "frames" (re-made by the tracker) or "recorded"
    cycles: list = field(default_factory=list)
    t_s: list = field(default_factory=list)
    recorded: list = field(default_factory=list)
    replayed: list = field(default_factory=list)
    recorded_mode: list = field(default_factory=list)
    replayed_mode: list = field(default_factory=list)
    first_divergence: Divergence | None = None
    first_measurement_divergence: Divergence | None = None
    files: list = field(default_factory=list)  # the files replayed, in order (rotation)
    remade: list = field(default_factory=list, repr=False)  # (seq, capture_s, valid, points_px) re-made
    frames_processed: int = 0
    frames_missing: int = 0
    starts_at_cycle: int = 0
    state_restored_after: int | None = None  # a file started mid-run: the recorded state's cycle
    cycles_before_state: int = 0  # that file's records before it (not replayed)
    cycle_gaps: int = 0  # records the recorder dropped (cycle numbers skipped)
    truncated: bool = False
    notes: list = field(default_factory=list)
    adaptive_gain: dict | None = None  # {lambda_0, lambda_inf, slope_0} when the gain is adaptive
    resting_inferred_at: int | None = None  # the cycle resting was inferred from the recorded mode
    config_raw: dict = field(default_factory=dict, repr=False)  # the replayed config (parse_config input)

    @property
    def reproduced(self) -> bool:
        return (self.first_divergence is None and self.first_measurement_divergence is None
                and bool(self.cycles))

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = len(self.recorded[0]) if self.recorded else 0
        return (np.asarray(self.t_s, float), np.asarray(self.recorded, float).reshape(-1, n),
                np.asarray(self.replayed, float).reshape(-1, n))

    def summary(self) -> dict:
        _t, rec, rep = self.arrays()
        return {
            "file": self.path, "files": self.files, "cycles": len(self.cycles), "command_space": self.command_space,
            "law": self.law, "gain": self.gain, "adaptive_gain": self.adaptive_gain,
            "tracker": self.tracker, "overrides": self.overrides,
            "kernels": self.kernels, "measurements": self.measurements,
            "reproduced": self.reproduced,
            "max_abs_command_difference": max_abs_difference(rec, rep),
            "first_divergence": None if self.first_divergence is None else self.first_divergence.to_json(),
            "first_measurement_divergence": (None if self.first_measurement_divergence is None
                                             else self.first_measurement_divergence.to_json()),
            "frames_processed": self.frames_processed, "frames_missing": self.frames_missing,
            "starts_at_cycle": self.starts_at_cycle, "cycle_gaps": self.cycle_gaps,
            "state_restored_after": self.state_restored_after, "cycles_before_state": self.cycles_before_state,
            "truncated": self.truncated, "notes": self.notes,
        }

    def to_json(self) -> dict:
        """The summary and the per-cycle series (non-finite numbers as null)."""
        out = self.summary()
        out.update({"cycle": self.cycles, "t_s": self.t_s, "recorded_command": self.recorded,
                    "replayed_command": self.replayed, "recorded_mode": self.recorded_mode,
                    "replayed_mode": self.replayed_mode})
        return sc.clean(out)


def flat_overrides(d: dict, prefix: str = ""):
    """("control.gain", 3.0), ... of a nested override dict."""
    for k, v in d.items():
        if isinstance(v, dict):
            yield from flat_overrides(v, f"{prefix}{k}.")
        else:
            yield f"{prefix}{k}", v


def _offline(raw: dict) -> dict:
    """The recorded config without what only the live daemon reads and the replaying machine
    may not have: ``zenoh.config_file`` (parsing opens it; the replay talks to no one)."""
    z = raw.get("zenoh")
    if isinstance(z, dict) and "config_file" in z:
        raw = dict(raw, zenoh={k: v for k, v in z.items() if k != "config_file"})
    return raw


def build_config(rec: Recording, overrides: dict):
    """The recorded config with ``overrides`` merged in (ConfigError naming a bad key).  A
    ``control.gain`` override without an ``adaptive_gain`` one is a fixed gain: it replaces a
    recorded adaptive gain (as the ``gain`` setpoint does)."""
    from vsd.config import merge, parse_config

    raw = _offline(rec.config_raw)
    if not overrides:
        return parse_config(raw, rec.config_source)
    raw = merge(raw, overrides)
    ctl_over = overrides.get("control")
    if isinstance(ctl_over, dict) and "gain" in ctl_over and "adaptive_gain" not in ctl_over:
        if isinstance(raw.get("control"), dict):
            raw["control"] = {k: v for k, v in raw["control"].items() if k != "adaptive_gain"}
    return parse_config(raw, rec.config_source)


def robot_facts(rec: Recording, cfg):
    """(RobotInfo, ticks, jacobian): the robot's info with the hard limits the recorded
    controller had, whether the limiter ran in tick mode (the driver applies commands on its
    own tick), and for a joint-velocity robot the driver's ``jacobian(q)`` (pure kinematics
    from its settings).

    The driver is built from the config, never opened (no port, no connection).  Drivers may
    narrow their limits at open (the servos' own Velocity Limit): the ``hard_limits`` metadata
    (the controller's min(config, driver) after open) replaces the built driver's, so limits
    raised by an override stay capped at the recorded ones.  ``limiter_ticks`` likewise; absent,
    the built driver says (``command_effect_ns``)."""
    import dataclasses

    from vsd.errors import ConfigError
    from vsd.registry import DriverContext, robot_driver_class

    ctx = DriverContext(section="robot.options", clock_ns=lambda: 0, config=cfg,
                        extras={"clock": None, "t0_ns": 0})
    try:
        robot = robot_driver_class(cfg.robot.driver).from_config(cfg.robot.options, ctx)
    except ConfigError:
        raise
    except Exception as exc:  # noqa: BLE001 - a driver that cannot even be built here
        raise RecordingError(f"{rec.path}: robot driver {cfg.robot.driver!r} cannot be built "
                             f"({type(exc).__name__}: {exc})") from None
    info = robot.info
    hard = rec.meta_json("hard_limits")
    if hard is not None:
        try:
            arr = {k: np.asarray(hard[k], float) for k in ("velocity", "acceleration", "jerk")}
        except (KeyError, TypeError, ValueError) as exc:
            raise RecordingError(f"{rec.path}: metadata vsd.hard_limits malformed ({exc})") from None
        if any(a.shape != info.max_velocity.shape for a in arr.values()):
            raise RecordingError(f"{rec.path}: metadata vsd.hard_limits has not {info.max_velocity.size} axes")
        info = dataclasses.replace(info, max_velocity=arr["velocity"], max_acceleration=arr["acceleration"],
                                   max_jerk=arr["jerk"])
    ticks = rec.vsd.get("limiter_ticks")
    if ticks is None:
        ticks = getattr(robot, "command_effect_ns", None) is not None
    else:
        ticks = ticks in ("1", "true", "True")
    jacobian = getattr(robot, "jacobian", None) if info.command_space == "joint_velocity" else None
    if info.command_space == "joint_velocity" and jacobian is None:
        raise RecordingError(f"{rec.path}: robot driver {cfg.robot.driver!r} gives no jacobian(q): a "
                             f"joint-velocity step cannot be replayed")
    return info, ticks, jacobian


def camera_info(rec: Recording, cfg):
    """The camera's info the recorded processing used (``camera_info`` metadata), else the
    config's."""
    from vsd.interfaces import CameraInfo

    d = rec.meta_json("camera_info")
    if d is not None:
        try:
            return CameraInfo(int(d["width"]), int(d["height"]), float(d["fps"]),
                              np.asarray(d["K"], float).reshape(3, 3),
                              np.asarray(d.get("dist", [0.0] * 5), float))
        except (KeyError, TypeError, ValueError) as exc:
            raise RecordingError(f"{rec.path}: metadata vsd.camera_info malformed ({exc})") from None
    c = cfg.camera
    return CameraInfo(c.width, c.height, c.fps, c.K, c.dist)


class _Remeasure:
    """Measurements re-made from the raw frames by the configured tracker (Processor)."""

    def __init__(self, rec: Recording, cfg):
        from vsd.vision.processing import Processor

        self.frames = FrameSource(rec)
        self.epoch_t0_ns = rec.epoch_t0_ns
        # stamps relative to t0 = 0: capture_s = (stamp_ns - 0) * 1e-9, the recorded value
        self.processor = Processor(cfg, camera_info(rec, cfg), 0)
        self.processed = 0
        self.missing = 0

    def measure(self, m_rec):
        """A Measurement like ``m_rec`` (the recorded one) with the tracker's points, depths and
        pose; None when the recording has no frame for it."""
        from vsd.interfaces import Frame
        from vsd.vision.measurement import Measurement

        stamp_ns = int(round(m_rec.capture_s * 1e9))
        img = self.frames.get(sc.wall_ns(m_rec.capture_s, self.epoch_t0_ns))
        if img is None:
            self.missing += 1
            return None
        m = self.processor.process(Frame(img, m_rec.seq, stamp_ns))
        self.processed += 1
        # the step reads validity, points, depths, pose and the capture stamp
        return Measurement(valid=m.valid, seq=m_rec.seq, capture_s=m_rec.capture_s, done_s=m_rec.done_s,
                           points_px=m.points_px, Z=m.Z, c_T_o=m.c_T_o, quality=m.quality,
                           processing_s=m.processing_s, frames=m_rec.frames,
                           frames_dropped=m_rec.frames_dropped, frames_processed=m_rec.frames_processed,
                           iterations=m.iterations)


def _measurement_divergence(m_rec, m_new, tol: float):
    """(field, recorded, replayed) of the first difference between two measurements, or None."""
    if m_rec.valid != m_new.valid:
        return "measurement.valid", float(m_rec.valid), float(m_new.valid)
    if not m_rec.valid:
        return None
    for name, a, b in (("points_px", m_rec.points_px, m_new.points_px), ("Z", m_rec.Z, m_new.Z)):
        idx = first_difference(a, b, tol)
        if idx is not None:
            if idx == (-1,):
                return f"measurement.{name}.shape", float("nan"), float("nan")
            return field_name(f"measurement.{name}", idx), float(np.asarray(a)[idx]), float(np.asarray(b)[idx])
    if (m_rec.c_T_o is None) != (m_new.c_T_o is None):
        return "measurement.c_T_o", float(m_rec.c_T_o is not None), float(m_new.c_T_o is not None)
    if m_rec.c_T_o is not None:
        idx = first_difference(m_rec.c_T_o, m_new.c_T_o, tol)
        if idx is not None:
            return field_name("measurement.c_T_o", idx), float(m_rec.c_T_o[idx]), float(m_new.c_T_o[idx])
    return None


def replay(rec: Recording, options: ReplayOptions | None = None) -> ReplayResult:
    """Run the recorded cycles through a controller built from the recorded config + overrides.
    Raises ConfigError (bad override), RecordingError (a record the replay cannot use)."""
    from vsd.config import check_against_robot
    from vsd.runtime.controller import ServoController
    from vsd.runtime.records import apply_command

    opts = options or ReplayOptions()
    cfg = build_config(rec, opts.overrides)
    info, ticks, jacobian = robot_facts(rec, cfg)
    check_against_robot(cfg, info)
    ctl = ServoController(cfg, info, jacobian, kernels=opts.kernels)
    ctl.limiter.ticks = ticks
    ctl.state_t0_ns = 0  # the recorded states' stamps are rebuilt from t0 = 0 (state_from_dict)
    clock = [None]  # the recorded command_time_s of the cycle being replayed
    ctl.command_time_s = lambda: clock[0]
    n_points, n_axes = cfg.target.points.shape[0], ctl.n_axes

    use_frames = opts.use_frames == "always" or (opts.use_frames == "auto" and rec.has_raw_frames)
    if use_frames and not rec.has_raw_frames:
        raise RecordingError(f"{rec.path}: no raw frames ({sc.TOPIC_IMAGE_RAW}): images recorded as "
                             f"{rec.images!r}; the tracker cannot be run again")
    remeasure = _Remeasure(rec, cfg) if use_frames else None
    res = ReplayResult(path=rec.path, command_space=info.command_space, law=cfg.control.law,
                       gain=cfg.control.gain, tracker=cfg.vision.tracker, overrides=opts.overrides,
                       kernels=ctl.kernels, measurements="frames" if use_frames else "recorded",
                       truncated=rec.any_truncated, config_raw=cfg.raw, files=rec.paths)
    a = cfg.control.adaptive_gain
    if a is not None:
        res.adaptive_gain = {"lambda_0": a.lambda_0, "lambda_inf": a.lambda_inf, "slope_0": a.slope_0}
    if ctl.kernels != rec.vsd.get("kernels", ctl.kernels):
        res.notes.append(f"the recorded step ran on {rec.vsd['kernels']} kernels, the replay on {ctl.kernels} "
                         f"(they agree to rounding)")
    meas = None  # the Measurement object the step holds (identity tells it "new")
    last_seq = None
    prev_cycle = None
    state_after = None  # the cycle after which the recorded controller state was restored
    for c in rec.cycles():
        if opts.max_cycles is not None and len(res.cycles) >= opts.max_cycles:
            break
        try:
            cycle = int(c["cycle"])
            now_s = float(c["now_s"])
        except (KeyError, TypeError, ValueError):
            raise RecordingError(f"{rec.path}: a {sc.TOPIC_CYCLE} record without cycle/now_s") from None
        if prev_cycle is None and state_after is None and cycle > 1:
            state_after = _restore_state(rec, ctl, opts, res, cycle)
            if state_after is not None:
                meas = ctl._last_meas  # the object the step holds: "new" is told by identity
                last_seq = None if meas is None else meas.seq
        if state_after is not None and cycle <= state_after:
            res.cycles_before_state += 1  # before the state the file's replay starts from
            continue
        if prev_cycle is None:
            res.starts_at_cycle = cycle
            if cycle > 1 and state_after is None:
                res.notes.append(f"the recording starts at cycle {cycle}: the controller's state before it is "
                                 f"not recorded, so the first commands need not reproduce")
        elif cycle != prev_cycle + 1:
            res.cycle_gaps += 1
        prev_cycle = cycle
        try:
            meas, last_seq = _replay_cycle(ctl, c, remeasure, res, opts, n_points, n_axes, clock,
                                           apply_command, meas, last_seq)
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise RecordingError(f"{rec.path}: cycle {cycle}: malformed record ({type(exc).__name__}: {exc})") from None
        rec_cmd = np.asarray(c["command"], float)
        rep_cmd = ctl.limiter.velocity.copy()
        res.cycles.append(cycle)
        res.t_s.append(now_s)
        res.recorded.append(rec_cmd.tolist())
        res.replayed.append(rep_cmd.tolist())
        res.recorded_mode.append(c.get("mode"))
        res.replayed_mode.append(ctl.status.mode)
        if res.first_divergence is None:
            idx = first_difference(rec_cmd, rep_cmd, opts.tol)
            if idx is not None:
                name = "command.shape" if idx == (-1,) else field_name("command", idx)
                v_rec = float("nan") if idx == (-1,) else float(rec_cmd[idx])
                v_rep = float("nan") if idx == (-1,) else float(rep_cmd[idx])
                res.first_divergence = Divergence(cycle, now_s, name, v_rec, v_rep)
    if res.resting_inferred_at is not None:
        res.notes.append(f"cycle {res.resting_inferred_at}: the record's resting flag was read before the "
                         f"shutdown set it; the recorded mode 'stopped' says the step saw it")
    if remeasure is not None:
        res.frames_processed, res.frames_missing = remeasure.processed, remeasure.missing
        if remeasure.missing:
            res.notes.append(f"{remeasure.missing} measurement(s) had no recorded frame (dropped by the "
                             f"recorder): the recorded measurement was used for those")
    if not res.cycles:
        raise RecordingError(f"{rec.path}: no {sc.TOPIC_CYCLE} records: nothing to replay")
    return res


def _restore_state(rec: Recording, ctl, opts: ReplayOptions, res: ReplayResult, first_cycle: int) -> int | None:
    """A file that starts mid-run (cycle ``first_cycle``): restore the controller's state the
    recorder logged at the file's start (``/vsd/replay_state``, vsd/record/snapshot.py) into
    ``ctl``; returns the cycle it follows, or None (no usable state: a note says why)."""
    from vsd.record import snapshot

    if opts.overrides:
        res.notes.append(f"the recording starts at cycle {first_cycle}: with overrides the controller starts "
                         f"afresh (the recorded state belongs to the recorded config)")
        return None
    for _topic, _t, data in rec.messages([snapshot.TOPIC]):
        try:
            snap = snapshot.read(data)
        except ValueError as exc:
            res.notes.append(f"the controller state at the start of {rec.path} is unusable: {exc}")
            return None
        if snap["after_cycle"] + 1 < first_cycle:
            continue  # older than this file's first cycle (cannot happen within one file)
        snapshot.restore(ctl, snap)
        res.state_restored_after = snap["after_cycle"]
        res.notes.append(f"the recording starts at cycle {first_cycle}: the controller's recorded state after "
                         f"cycle {snap['after_cycle']} was restored; the replay starts at the next cycle")
        if snap["missing"]:
            res.notes.append(f"not in the recorded controller state (did not pickle): {', '.join(snap['missing'])}")
        return snap["after_cycle"]
    res.notes.append(f"the recording starts at cycle {first_cycle} and holds no controller state "
                     f"({snapshot.TOPIC}): the first commands need not reproduce")
    return None


def _replay_cycle(ctl, c: dict, remeasure, res: ReplayResult, opts: ReplayOptions, n_points: int,
                  n_axes: int, clock: list, apply_command, meas, last_seq):
    """One recorded cycle into ``ctl``; returns the (measurement object, its seq) the step holds."""
    if c.get("resting"):
        ctl.resting = True
    for req in c.get("requests") or ():
        if req in ("stop", "disable", "enable"):
            ctl.submit(req)
    for sp in c.get("setpoints") or ():  # recorded as submitted (a step that then raised still had them)
        apply_command(ctl, np.asarray(sp, dtype=np.float64).tobytes(), n_points, n_axes)
    if c.get("stepped"):
        m_d = c.get("measurement")
        if m_d is None:
            meas = None
        elif meas is None or c.get("new_measurement") or int(m_d["seq"]) != last_seq:
            m_rec = sc.measurement_from_dict(m_d)
            meas = m_rec
            if remeasure is not None:
                m_new = remeasure.measure(m_rec)
                if m_new is not None:
                    meas = m_new
                    res.remade.append((m_new.seq, m_new.capture_s, m_new.valid,
                                       m_new.points_px.tolist() if m_new.valid else None))
                    if res.first_measurement_divergence is None:
                        d = _measurement_divergence(m_rec, m_new, opts.tol)
                        if d is not None:
                            res.first_measurement_divergence = Divergence(int(c["cycle"]), float(c["now_s"]), *d)
            last_seq = m_rec.seq
        st = c.get("state")
        if st is None:
            raise ValueError("a stepped cycle without its robot state")
        state = sc.state_from_dict(st)
        # a stop submitted and not yet applied (the controller's request counters): this step applies it
        stop_pending = ctl._requests["stop"] != ctl._requests_seen["stop"]
        if not ctl.resting and c.get("mode") == "stopped" and not ctl.stopped and not stop_pending:
            # Daemon.shutdown() sets resting from another thread: it can land after the record
            # read the flag and before the step did.  "stopped" without a stop is resting.
            ctl.resting = True
            res.resting_inferred_at = int(c["cycle"])
        t = c.get("command_time_s")
        clock[0] = float(t) if t is not None else math.nan
        ctl.step(float(c["now_s"]), state, meas)
        if c.get("robot_fault"):
            ctl.enabled = False
        if c.get("wrote") and c.get("took_effect_s") is not None:
            ctl.limiter.took_effect(float(c["took_effect_s"]))
    if c.get("hw_error"):
        ctl.enabled = False
        ctl.limiter.reset()
    return meas, last_seq
