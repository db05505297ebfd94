"""The daemon: wiring, lifecycle and the control thread.

Start order (matters for realtime, DESIGN.md): open the robot (a bad device fails here, exit
1), create the shared-memory slots, spawn the vision process (import cv2 first), open zenoh
and start the telemetry thread, then start the control thread, which raises only itself to
SCHED_FIFO.  ``gc.freeze()`` after start-up keeps full collections from scanning the start-up
heap (86 ms pauses measured otherwise).

Stop: the control thread keeps cycling with a zero target until ruckig and the robot are at
rest (bounded), then halts the driver; then vision, telemetry and zenoh stop.
"""

from __future__ import annotations

import gc
import logging
import multiprocessing as mp
import queue
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from vsd.errors import ConfigError, HardwareError, SafetyStop, VsdError
from vsd.interfaces import RobotCommand
from vsd.registry import DriverContext, robot_driver_class
from vsd.runtime.clock import MonotonicClock
from vsd.runtime.controller import ServoController
from vsd.runtime.loop import FixedPeriodScheduler, TimingStats
from vsd.runtime.realtime import RealtimeReport, make_current_thread_realtime
from vsd.runtime.slots import Ring, SharedArraySlot
from vsd.runtime.vision_worker import POSE_RECORD, VisionPipeline, vision_process_main
from vsd.vision.measurement import decode, record_size

log = logging.getLogger("vsd")

@dataclass
class Snapshot:
    """One telemetry sample taken by the control thread (plain values, cheap to make)."""

    t_s: float
    cycle: int
    mode: str
    law: str
    feature_error_px: float
    measurement_age_s: float
    command: list
    limits_hit: bool
    gain: float
    gain_bound: float
    gain_clamped: bool
    rank: int
    lateness_us: float
    compute_us: float
    missed: int
    b_T_e: list = field(default_factory=list)


class Daemon:
    """``Daemon(cfg).start()``, then ``wait(...)``, then ``shutdown()``.  Thread-safe controls
    (enable/disable/stop/law/gain/goal/limits/timeout) go through the controller's queue."""

    def __init__(self, cfg, clock=None, record_commands: int = 0):
        """``record_commands``: keep the last N commands sent, as rows [t_s, command...] in
        ``command_log`` (preallocated; for tests and diagnostics)."""
        self.cfg = cfg
        self.clock = clock or MonotonicClock()
        self.t0_ns = self.clock.now_ns()
        self.command_log = np.zeros((record_commands, 1 + cfg.robot.limits.velocity.size)) if record_commands else None
        self.commands_logged = 0
        self.stop_event = threading.Event()
        self._control_done = threading.Event()
        self.stats = TimingStats(capacity=1 << 18)
        self.snapshots: Ring[Snapshot] = Ring(256)
        self.events: Ring[dict] = Ring(256)
        self.robot = None
        self.controller: ServoController | None = None
        self.bus = None
        self.realtime = RealtimeReport()
        self.fault: str | None = None
        self.last_state = None
        self.last_meas = None
        self.last_cycle_end_ns = 0
        self.control_start_s = 0.0
        self._control_started = False
        self._control_running = False
        self.stall_s = 0.0  # debug hook: make the control thread stall once (tests of the watchdog)
        self._threads: list[threading.Thread] = []
        self._vision_proc = None
        self._meas_slot = self._pose_slot = None
        self._errors: "mp.Queue | queue.Queue" = queue.Queue()
        self.frames_dropped = 0
        self.frames = 0

    # -- lifecycle ------------------------------------------------------------------------------
    def start(self) -> None:
        cfg = self.cfg
        n_points = cfg.target.points.shape[0]
        self._meas_slot = SharedArraySlot(record_size(n_points))
        self._pose_slot = SharedArraySlot(POSE_RECORD)
        self._pose_rec = np.zeros(POSE_RECORD)
        ctx = DriverContext(section="robot.options", clock_ns=self.clock.now_ns, config=cfg,
                            extras={"clock": self.clock, "t0_ns": self.t0_ns})
        robot_cls = robot_driver_class(cfg.robot.driver)
        self.robot = robot_cls.from_config(cfg.robot.options, ctx)  # ConfigError before any I/O
        self._validate_camera_config()
        try:
            self.robot.open()
            state = self.robot.read_state(timeout_s=1.0)
        except VsdError:
            self._close_robot()
            raise
        except Exception as exc:
            self._close_robot()
            raise HardwareError(f"robot {cfg.robot.driver}: {type(exc).__name__}: {exc}") from exc
        # After open: drivers narrow their info to what the hardware reports (e.g. the servos'
        # own Velocity Limit), and the limiter must know the narrowed limits.
        self.controller = ServoController(cfg, self.robot.info, getattr(self.robot, "jacobian", None))
        self._publish_pose(state)
        self._start_vision()
        self._start_bus()
        t = threading.Thread(target=self._telemetry_loop, name="vsd-telemetry", daemon=True)
        t.start()
        self._threads.append(t)
        gc.collect()
        if cfg.runtime.gc_mode == "freeze":
            gc.freeze()
        t = threading.Thread(target=self._control_loop, name="vsd-control", daemon=True)
        self._control_started = True
        t.start()
        self._threads.append(t)

    def _validate_camera_config(self) -> None:
        """Build (never open) the camera driver here too, so a bad ``[camera.options]`` is a
        config error before any hardware is touched, not a failure inside the vision process."""
        from vsd.registry import camera_driver_class
        from vsd.vision.processing import build_tracker
        from vsd.interfaces import CameraInfo

        cfg = self.cfg
        ctx = DriverContext(section="camera.options", clock_ns=self.clock.now_ns, config=cfg,
                            pose_source=lambda: None, extras={"clock": self.clock, "t0_ns": self.t0_ns})
        cam = camera_driver_class(cfg.camera.driver).from_config(cfg.camera.options, ctx)
        info = getattr(cam, "info", None) or CameraInfo(cfg.camera.width, cfg.camera.height, cfg.camera.fps, cfg.camera.K)
        build_tracker(cfg, info)  # [vision.options] too

    def _start_vision(self) -> None:
        cfg = self.cfg
        if cfg.vision.process:
            import cv2  # noqa: F401  (import before spawning: it briefly rewrites sys.path)

            ctx = mp.get_context("spawn")
            self._mp_stop = ctx.Event()
            ready = ctx.Event()
            self._errors = ctx.Queue()
            self._vision_proc = ctx.Process(
                target=vision_process_main, name="vsd-vision", daemon=True,
                args=(cfg.raw, cfg.source, self.t0_ns, self._meas_slot.name, self._meas_slot.n,
                      self._pose_slot.name, self._mp_stop, ready, self._errors))
            self._vision_proc.start()
            t_end = time.monotonic() + 30.0
            while not ready.wait(timeout=0.1):
                if not self._vision_proc.is_alive():
                    raise HardwareError(f"vision process exited during start-up (code {self._vision_proc.exitcode})")
                if time.monotonic() > t_end:
                    raise HardwareError("vision process did not start within 30 s")
            try:
                detail, msg = self._errors.get_nowait()
            except queue.Empty:
                detail = msg = None
            if detail is not None:
                raise ConfigError(*detail)
            if msg:
                raise HardwareError(msg)
        else:
            self._mp_stop = threading.Event()
            pipeline = VisionPipeline(cfg, self.t0_ns, self._meas_slot, self._pose_slot, self._mp_stop)
            try:
                pipeline.open()
            except VsdError:
                raise
            except Exception as exc:
                raise HardwareError(f"camera {cfg.camera.driver}: {type(exc).__name__}: {exc}") from exc
            t = threading.Thread(target=pipeline.run, name="vsd-vision", daemon=True)
            t.start()
            self._threads.append(t)

    def _start_bus(self) -> None:
        if not self.cfg.telemetry.enabled:
            return
        from vsd.telemetry.bus import TelemetryBus

        handler = None
        try:
            from vsd.telemetry.setpoints import SetpointHandler
        except ImportError:
            SetpointHandler = None
        if SetpointHandler is not None:
            handler = SetpointHandler(self.controls)
        self.bus = TelemetryBus(self.cfg.zenoh, self.cfg.name, self.status, handler)
        self.bus.open()

    @property
    def controls(self):
        from vsd.runtime.controls import Controls

        return Controls(self)

    def request_stop(self) -> None:
        self.stop_event.set()

    def wait(self, duration_s: float | None = None, until_converged: bool = False,
             on_tick=None, tick_s: float = 0.5) -> None:
        """Block until stop is requested, ``duration_s`` passed, or convergence (if asked)."""
        t_end = None if duration_s is None else time.monotonic() + duration_s
        next_tick = time.monotonic() + tick_s
        while not self.stop_event.is_set():
            if t_end is not None and time.monotonic() >= t_end:
                break
            if until_converged and self.controller.converged:
                break
            if self._control_done.is_set():
                break
            self._check_vision()
            time.sleep(0.02)
            if on_tick is not None and time.monotonic() >= next_tick:
                next_tick += tick_s
                on_tick(self)

    def _check_vision(self) -> None:
        try:
            _detail, msg = self._errors.get_nowait()
        except (queue.Empty, OSError, ValueError):
            return
        self.fault = msg
        self._event({"event": "fault", "source": "vision", "reason": msg})
        log.error(msg)

    def shutdown(self, rest_timeout_s: float = 5.0) -> None:
        """Bring the robot to rest, then stop everything.  Idempotent."""
        if self.controller is not None:
            self.controller.resting = True
        self.stop_event.set()
        if self._control_started and not self._control_done.wait(timeout=rest_timeout_s + 2.0):
            log.error("control thread did not finish; halting the robot directly")
        self._close_robot()
        if getattr(self, "_mp_stop", None) is not None:
            self._mp_stop.set()
        if self._vision_proc is not None:
            self._vision_proc.join(timeout=5.0)
            if self._vision_proc.is_alive():
                self._vision_proc.kill()
                self._vision_proc.join(timeout=2.0)
            self._vision_proc = None
        for t in self._threads:
            t.join(timeout=3.0)
        self._threads = []
        if self.bus is not None:
            self.bus.close()
            self.bus = None
        for slot in (self._meas_slot, self._pose_slot):
            if slot is not None:
                slot.close()
        self._meas_slot = self._pose_slot = None
        self.realtime.close()
        if self.controller is not None and self._control_done.is_set():
            self.controller.limiter.release()
        if self.cfg.runtime.gc_mode == "freeze":
            gc.unfreeze()

    def _close_robot(self) -> None:
        if self.robot is not None:
            try:
                self.robot.close()
            except Exception:
                log.exception("closing the robot driver failed")

    # -- control thread -------------------------------------------------------------------------
    def _publish_pose(self, state) -> None:
        rec = self._pose_rec
        rec[0] = (state.stamp_ns - self.t0_ns) * 1e-9
        rec[1:17] = state.b_T_e.reshape(-1)
        rec[17] = self.control_start_s if self._control_running else -1.0
        self._pose_slot.write(rec)

    def _event(self, ev: dict) -> None:
        ev.setdefault("t_s", (self.clock.now_ns() - self.t0_ns) * 1e-9)
        self.events.push(ev)

    def _control_loop(self) -> None:
        cfg = self.cfg
        self.realtime = make_current_thread_realtime(cfg.runtime.fifo_priority, cfg.runtime.lock_memory,
                                                     cfg.runtime.cpu_dma_latency)
        for w in self.realtime.warnings:
            log.warning(w)
            self._event({"event": "warning", "reason": w})
        period_ns = int(round(1e9 / cfg.robot.rate_hz))
        sched = FixedPeriodScheduler(self.clock, period_ns, int(cfg.runtime.spin_us * 1000), self.stats)
        ctl = self.controller
        robot = self.robot
        kind = robot.info.command_space
        decim = max(1, int(round(cfg.robot.rate_hz / cfg.telemetry.state_rate_hz)))
        meas = None
        last_mode = None
        rest_deadline = None
        read_timeout_s = max(0.002, 2.0 / cfg.robot.rate_hz)
        fault_backoff_until = 0
        sched.start()
        self.control_start_s = (self.clock.now_ns() - self.t0_ns) * 1e-9
        self._control_running = True
        try:
            while True:
                sched.wait()
                if self.stall_s > 0:  # debug hook (tests): simulate a stuck cycle
                    s, self.stall_s = self.stall_s, 0.0
                    time.sleep(s)
                now_ns = self.clock.now_ns()
                now_s = (now_ns - self.t0_ns) * 1e-9
                if self.stop_event.is_set() and rest_deadline is None:
                    ctl.resting = True
                    rest_deadline = now_ns + 3_000_000_000
                try:
                    if now_ns < fault_backoff_until:
                        raise _Backoff()
                    state = robot.read_state(read_timeout_s)
                    self.last_state = state
                    self._publish_pose(state)
                    new, rec = self._meas_slot.read()
                    if new:
                        meas = decode(rec)
                        self.last_meas = meas
                        self.frames, self.frames_dropped = meas.frames, meas.frames_dropped
                    cmd = ctl.step(now_s, state, meas)
                    if not state.can_move:
                        if self.fault is None:
                            self.fault = f"robot mode {state.mode}"
                            self._event({"event": "fault", "source": "robot", "reason": self.fault,
                                         "faults": list(state.faults)})
                            ctl.enabled = False  # motion again only after an explicit enable
                            robot.halt()
                    else:
                        robot.write_command(RobotCommand(kind, cmd.copy()))
                        if self.command_log is not None:
                            row = self.command_log[self.commands_logged % self.command_log.shape[0]]
                            row[0] = now_s
                            row[1:] = cmd
                            self.commands_logged += 1
                except _Backoff:
                    pass
                except (HardwareError, SafetyStop) as exc:
                    if self.fault != str(exc):
                        self.fault = str(exc)
                        self._event({"event": "fault", "source": "robot", "reason": str(exc)})
                        log.error("robot fault: %s", exc)
                    ctl.enabled = False  # motion again only after an explicit enable
                    robot.halt()
                    ctl.limiter.reset()
                    fault_backoff_until = now_ns + 50_000_000
                mode = ctl.status.mode
                if mode != last_mode:
                    self._event({"event": "mode", "mode": mode, "previous": last_mode})
                    last_mode = mode
                compute_ns = sched.done()
                self.last_cycle_end_ns = self.clock.now_ns()
                if self.stats.cycles % decim == 0:
                    st = ctl.status
                    self.snapshots.push(Snapshot(
                        t_s=now_s, cycle=self.stats.cycles, mode=mode, law=ctl.law_name,
                        feature_error_px=st.feature_error_px, measurement_age_s=st.measurement_age_s,
                        command=ctl.limiter.velocity.tolist(), limits_hit=st.limits_hit, gain=st.gain,
                        gain_bound=st.gain_bound, gain_clamped=st.gain_clamped, rank=st.rank, lateness_us=sched.last_lateness_ns / 1000.0,
                        compute_us=compute_ns / 1000.0, missed=self.stats.missed,
                        b_T_e=self.last_state.b_T_e.reshape(-1).tolist() if self.last_state is not None else []))
                if rest_deadline is not None:
                    at_rest = ctl.limiter.at_rest and (self.last_state is None or
                                                       float(np.max(np.abs(self.last_state.v_b))) < 1e-4)
                    if at_rest or now_ns > rest_deadline:
                        break
        except Exception as exc:  # never leave the robot moving
            self.fault = f"control loop crashed: {type(exc).__name__}: {exc}"
            log.exception("control loop crashed")
            self._event({"event": "fault", "source": "control", "reason": self.fault})
        finally:
            try:
                robot.halt()
            finally:
                self._control_done.set()

    # -- telemetry thread -----------------------------------------------------------------------
    def _telemetry_loop(self) -> None:
        period = 1.0 / self.cfg.telemetry.state_rate_hz
        nxt = time.monotonic()
        while not self._control_done.is_set() or self.snapshots._dq:
            nxt += period
            snaps = self.snapshots.pop_all()
            events = self.events.pop_all() + self._driver_events()
            if self.bus is not None:
                try:
                    for ev in events:
                        self.bus.publish_event(ev)
                    if snaps:
                        self.bus.publish_state(state_message(snaps[-1], self))
                except Exception:
                    log.exception("telemetry publish failed")
            for ev in events:
                if ev.get("event") in ("fault", "warning", "setpoint_rejected"):
                    log.warning("event: %s", ev)
            delay = nxt - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                nxt = time.monotonic()
            if self._control_done.is_set() and not self.snapshots._dq:
                break

    def _driver_events(self) -> list[dict]:
        """Events the robot driver reported (``pop_events()``, optional in the interface)."""
        pop = getattr(self.robot, "pop_events", None)
        if pop is None:
            return []
        try:
            return [dict(ev, source=ev.get("source", "driver")) for ev in pop()]
        except Exception:
            log.exception("reading driver events failed")
            return []

    # -- status ---------------------------------------------------------------------------------------
    def summary(self) -> dict:
        ctl = self.controller
        timing = self.stats.summary(skip=min(50, self.stats.cycles))
        t_conv = None
        if ctl is not None and ctl.first_converged_s is not None:
            # From the first control cycle (not from process start: vision start-up is excluded).
            t_conv = round(ctl.first_converged_s - ctl.hold_s - self.control_start_s, 3)
        return {
            "converged": bool(ctl is not None and ctl.first_converged_s is not None),
            "time_to_converge_s": t_conv,
            "final_feature_error_px": None if ctl is None or not np.isfinite(ctl.status.feature_error_px)
            else round(float(ctl.status.feature_error_px), 4),
            "cycles": timing["cycles"],
            "missed_deadlines": timing["missed_deadlines"],
            "lateness_us": {k: timing["lateness_us"][k] for k in ("p50", "p99", "max")},
            "frames_dropped": int(self.frames_dropped),
            "frames": int(self.frames),
            "law": ctl.law_name if ctl else None,
            "realtime": {"fifo": self.realtime.fifo, "memory_locked": self.realtime.memory_locked,
                         "cpu_dma_latency": self.realtime.dma_latency_held},
        }

    def status(self) -> dict:
        ctl = self.controller
        st = ctl.status
        timing = self.stats.summary(skip=min(50, self.stats.cycles))
        return {
            "name": self.cfg.name,
            "mode": st.mode,
            "law": ctl.law_name,
            "gain": ctl.gain,
            "adaptive_gain": None if ctl.adaptive is None else vars(ctl.adaptive),
            "feature_error_px": st.feature_error_px,
            "measurement_age_s": st.measurement_age_s,
            "goal_px": ctl.goal_px.tolist(),
            "limits": {"velocity": ctl.limiter.max_velocity.tolist(),
                       "acceleration": ctl.limiter.max_acceleration.tolist(),
                       "jerk": ctl.limiter.max_jerk.tolist()},
            "hard_limits": {"velocity": ctl.hard_limits[0].tolist(), "acceleration": ctl.hard_limits[1].tolist(),
                            "jerk": ctl.hard_limits[2].tolist()},
            "target_lost_timeout_s": ctl.timeout_s,
            "fault": self.fault,
            "robot": {"driver": self.cfg.robot.driver, "mode": getattr(self.last_state, "mode", None),
                      "rate_hz": self.cfg.robot.rate_hz},
            "camera": {"driver": self.cfg.camera.driver, "frames": self.frames,
                       "frames_dropped": self.frames_dropped},
            "timing": timing,
            "summary": self.summary(),
            "config": self.cfg.source,
            "versions": _versions(),
            "uptime_s": (self.clock.now_ns() - self.t0_ns) * 1e-9,
        }

    def sched_lateness_us(self) -> float:
        """p99 lateness (us) over the last ~1000 cycles (cheap: read from the timing ring)."""
        n = min(self.stats.cycles, self.stats.capacity)
        if n == 0:
            return 0.0
        i = self.stats.cycles % self.stats.capacity
        window = self.stats.lateness_ns[max(0, i - 1000):i] if i >= 1 else self.stats.lateness_ns[:n]
        return float(np.percentile(window, 99)) / 1000.0 if window.size else 0.0

    def loop_healthy(self, max_gap_s: float = 0.1) -> bool:
        """True while the control thread is alive and on time: its last cycle ended less than
        ``max_gap_s`` ago (50 periods at 500 Hz).  Gates the systemd watchdog pings."""
        if self._control_done.is_set() or self.last_cycle_end_ns == 0:
            return False
        return (self.clock.now_ns() - self.last_cycle_end_ns) * 1e-9 < max_gap_s


class _Backoff(Exception):
    pass



def state_message(s: Snapshot, daemon: Daemon) -> dict:
    return {
        "t_s": s.t_s, "cycle": s.cycle, "mode": s.mode, "law": s.law,
        "feature_error_px": s.feature_error_px, "measurement_age_s": s.measurement_age_s,
        "command": s.command, "command_space": daemon.robot.info.command_space,
        "limits_hit": s.limits_hit, "gain": s.gain, "rank": s.rank,
        "gain_bound": s.gain_bound, "gain_clamped": s.gain_clamped,
        "timing": {"lateness_us": s.lateness_us, "compute_us": s.compute_us, "missed": s.missed},
        "b_T_e": s.b_T_e, "frames": daemon.frames, "frames_dropped": daemon.frames_dropped,
    }


def _versions() -> dict:
    import vsd

    out = {"vsd": vsd.__version__}
    for mod in ("numpy", "cv2", "zenoh", "ruckig"):
        try:
            m = __import__(mod)
            out[mod] = getattr(m, "__version__", "?")
        except Exception:
            pass
    return out
