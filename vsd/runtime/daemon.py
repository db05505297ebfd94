"""The daemon: wiring and lifecycle of the control process.

Processes (DESIGN.md "Where the processes are going"): this control process keeps the robot
driver, the controller and the control thread (vsd/runtime/control_loop.py); vision runs in
its own process (vision_worker.py), zenoh in the bus process (bus_process.py).  They exchange
only shared-memory structures the control thread never waits on (slots.py, channels.py).

Start order (matters for realtime, DESIGN.md): open the robot (a bad device fails here, exit
1), create the shared-memory slots and channels, spawn the bus process and the vision process
(import cv2 first; they start in parallel), wait for both, start the relay thread (events and status records out; it never touches
the robot), then start the control thread, which raises only itself to SCHED_FIFO.
``gc.freeze()`` after start-up keeps full collections from scanning the start-up heap (86 ms
pauses measured otherwise).

Supervision (``wait``, main thread): a vision process error becomes a fault; a dead bus process
disables the robot, is reported (event, log line, status) and is restarted up to
``telemetry.bus_max_restarts`` times (``telemetry.bus_restart``), else the run ends.  A run
ended by a fault (terminal driver fault, crashed control loop, unrecoverable bus process) sets
``terminal``: ``vsd run`` then exits 1.

Stop: the control thread keeps cycling with a zero target until ruckig and the robot are at
rest (bounded), then halts the driver; then vision stops, the relay forwards the last events,
and the bus process publishes them before it closes the session.
"""

from __future__ import annotations

import gc
import logging
import multiprocessing as mp
import queue
import threading
import time

import numpy as np

from vsd.config import check_against_robot
from vsd.errors import ConfigError, HardwareError, VsdError
from vsd.ops.journal import format_event
from vsd.registry import DriverContext, robot_driver_class
from vsd.runtime.bus_process import BusChannels, DaemonFacts, bus_process_main
from vsd.runtime.channels import RequestCounters, ShmBytesSlot, ShmCounter, ShmFlag, ShmRing
from vsd.runtime.clock import MonotonicClock
from vsd.runtime.control_loop import StateWriter, control_loop
from vsd.runtime.controller import ServoController
from vsd.runtime.loop import TimingStats
from vsd.runtime.realtime import HelperPriority, RealtimeReport, raise_helper_threads
from vsd.runtime.records import StateLayout, command_record_bytes
from vsd.runtime.slots import Ring, SharedArraySlot
from vsd.runtime.vision_worker import POSE_RECORD, VisionPipeline, vision_process_main
from vsd.telemetry.codec import dumps
from vsd.vision.measurement import record_size

log = logging.getLogger("vsd")

EVENTS_CAPACITY, EVENT_RECORD_BYTES = 512, 2048
COMMANDS_CAPACITY = 64  # validated setpoints waiting for the control thread ("busy" beyond)
STATUS_RECORD_BYTES = 1 << 16
CYCLES_CAPACITY = 4096  # per-cycle records (~8 s at 500 Hz) the recorder may fall behind by
RELAY_PERIOD_S = 0.02
STATUS_MIN_INTERVAL_S = 0.05  # status records at most 20 per second, whatever the query rate
_EVENT_LEVELS = {"fault": logging.ERROR, "warning": logging.WARNING, "reenable_failed": logging.WARNING,
                 "reenabled": logging.INFO, "bus_restarted": logging.WARNING, "run_ended": logging.ERROR}


class Daemon:
    """``Daemon(cfg).start()``, then ``wait(...)``, then ``shutdown()``.  In-process controls
    (``controls``: enable/disable/stop/law/gain/goal/limits/timeout) go through the
    controller's queue; remote ones arrive from the bus process through shared memory."""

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
        self.events: Ring[dict] = Ring(256)
        self.robot = None
        self.controller: ServoController | None = None
        self.realtime = RealtimeReport()
        self.fault: str | None = None
        self.terminal: str | None = None  # why a fault ended the run (vsd run exits 1)
        self.last_state = None
        self.last_meas = None
        self.last_cycle_end_ns = 0
        self.control_start_s = 0.0
        self._control_started = False
        self._control_running = False
        self.stall_s = 0.0  # debug hook: make the control thread stall once (tests of the watchdog)
        self.reenable_wanted = False  # set by the control thread, served by wait()
        self._threads: list[threading.Thread] = []
        self._vision_proc = None
        self._meas_slot = self._pose_slot = None
        self._errors: "mp.Queue | queue.Queue" = queue.Queue()
        self.frames_dropped = 0
        self.frames = 0
        # bus process
        self._channels_open: list = []
        self.ch_state = self.ch_events = self.ch_commands = self.ch_requests = None
        self.ch_status = self.ch_status_wanted = None
        self.state_layout: StateLayout | None = None
        self._bus_proc = None
        self._bus_errors = None
        self.bus_restarts = 0
        self.bus_last_failure: str | None = None
        self._relay_stop = threading.Event()
        self._last_status_t = 0.0
        # recording / live view (issue 12): per-cycle records and frames to the bus process
        self.cycle_writer = None
        self.ch_cycles = self.ch_frames = self.ch_record_wanted = None

    # -- lifecycle ------------------------------------------------------------------------------
    def start(self) -> None:
        """Open the robot, start the vision and bus processes and the control thread.  A
        failure part way releases everything started so far (no process or shared memory
        outlives a failed start, whether or not the caller calls :meth:`shutdown`)."""
        try:
            self._start()
        except BaseException:
            try:
                self.shutdown()
            except Exception:
                log.exception("cleaning up after a failed start failed")
            raise

    def _start(self) -> None:
        cfg = self.cfg
        n_points = cfg.target.points.shape[0]
        self._meas_slot = SharedArraySlot(record_size(n_points))
        self._pose_slot = SharedArraySlot(POSE_RECORD)
        self._pose_rec = np.zeros(POSE_RECORD)
        ctx = DriverContext(section="robot.options", clock_ns=self.clock.now_ns, config=cfg,
                            extras={"clock": self.clock, "t0_ns": self.t0_ns})
        robot_cls = robot_driver_class(cfg.robot.driver)
        self.robot = robot_cls.from_config(cfg.robot.options, ctx)  # ConfigError before any I/O
        check_against_robot(cfg, self.robot.info)  # law and axes vs the driver, before open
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
        # the compiled step loads while the vision and bus processes start (finish_loading below)
        self.controller = ServoController(cfg, self.robot.info, getattr(self.robot, "jacobian", None),
                                          load_in_background=True)
        self.controller.command_time_s = self._command_time_source()
        self.controller.state_t0_ns = self.t0_ns  # the drivers stamp readings on this clock
        self._publish_pose(state)
        self._open_channels()
        launched = self._launch_bus() if cfg.telemetry.enabled else None
        self._start_vision()
        if launched is not None:
            self._await_bus(launched)
        t = threading.Thread(target=self._relay_loop, name="vsd-relay", daemon=True)
        t.start()
        self._threads.append(t)
        self.controller.finish_loading()  # never on the control thread
        gc.collect()
        if cfg.runtime.gc_mode == "freeze":
            gc.freeze()
        t = threading.Thread(target=control_loop, args=(self,), name="vsd-control", daemon=True)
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
            self._mp_stop = ShmFlag()  # never an mp.Event: a dying child can leave its lock held
            ready = ctx.Event()
            self._errors = ctx.Queue()
            frames = None if self.ch_frames is None else (
                self.ch_frames.name, self.ch_frames.capacity, self.ch_frames.record_bytes, self.ch_record_wanted.name)
            self._vision_proc = ctx.Process(
                target=vision_process_main, name="vsd-vision", daemon=True,
                args=(cfg.raw, cfg.source, self.t0_ns, self._meas_slot.name, self._meas_slot.n,
                      self._pose_slot.name, self._mp_stop.name, ready, self._errors, frames))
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
            from vsd.record.frames import FrameOffer

            frames_out = None if self.ch_frames is None else FrameOffer(self.ch_frames, self.ch_record_wanted)
            pipeline = VisionPipeline(cfg, self.t0_ns, self._meas_slot, self._pose_slot, self._mp_stop,
                                      frames_out=frames_out)
            try:
                pipeline.open()
            except VsdError:
                raise
            except Exception as exc:
                raise HardwareError(f"camera {cfg.camera.driver}: {type(exc).__name__}: {exc}") from exc
            t = threading.Thread(target=pipeline.run, name="vsd-vision", daemon=True)
            t.start()
            self._threads.append(t)

    # -- bus process ----------------------------------------------------------------------------
    def _open_channels(self) -> None:
        cfg = self.cfg
        n_axes = self.controller.n_axes
        self.state_layout = StateLayout(n_axes)
        self.ch_state = SharedArraySlot(self.state_layout.size)
        self.ch_events = ShmRing(EVENTS_CAPACITY, EVENT_RECORD_BYTES)
        self.ch_commands = ShmRing(COMMANDS_CAPACITY, command_record_bytes(cfg.target.points.shape[0], n_axes))
        self.ch_requests = RequestCounters()
        self.ch_status = ShmBytesSlot(STATUS_RECORD_BYTES)
        self.ch_status_wanted = ShmCounter()
        self.ch_bus_stop = ShmCounter()
        self._channels_open = [self.ch_state, self.ch_events, self.ch_commands, self.ch_requests,
                               self.ch_status, self.ch_status_wanted, self.ch_bus_stop]
        record_channels = self._open_record_channels() if cfg.telemetry.enabled else {}
        # The first state record before the control thread runs (memory locking may delay its
        # first cycle by seconds): the bus process must not read a zeroed record as "servoing".
        StateWriter(self.ch_state, self.state_layout).write(self, 0.0, self.controller.status.mode, 0, 0)
        self._bus_channels = BusChannels(
            state=self.ch_state.name, state_n=n_axes, events=self.ch_events.name,
            events_capacity=EVENTS_CAPACITY, events_record=EVENT_RECORD_BYTES,
            commands=self.ch_commands.name, commands_capacity=COMMANDS_CAPACITY,
            commands_record=self.ch_commands.record_bytes, requests=self.ch_requests.name,
            status=self.ch_status.name, status_bytes=STATUS_RECORD_BYTES,
            status_wanted=self.ch_status_wanted.name, stop=self.ch_bus_stop.name, **record_channels)

    def _open_record_channels(self) -> dict:
        """The per-cycle ring, the frame ring and their on/off switch (vsd/record/): the bus
        process's recorder and live view drain them; nothing is written while it wants nothing."""
        from vsd.record.cycle_writer import CycleWriter
        from vsd.record.frames import frame_record_bytes, frames_capacity
        from vsd.record.schema import CycleLayout
        from vsd.record.switch import ShmSwitch

        cfg, n_axes = self.cfg, self.controller.n_axes
        n_points = cfg.target.points.shape[0]
        layout = CycleLayout(n_axes, len(self.robot.info.joint_names), n_points, record_size(n_points),
                             self.ch_commands.record_bytes // 8)
        self.ch_record_wanted = ShmSwitch()
        self.ch_cycles = ShmRing(CYCLES_CAPACITY, layout.nbytes)
        frame_bytes = frame_record_bytes(cfg.camera.width, cfg.camera.height, record_size(n_points))
        self.ch_frames = ShmRing(frames_capacity(frame_bytes), frame_bytes)
        self._channels_open += [self.ch_record_wanted, self.ch_cycles, self.ch_frames]
        self.cycle_writer = CycleWriter(layout, self.ch_cycles, self.ch_record_wanted, self.t0_ns)
        return {"cycles": self.ch_cycles.name, "cycles_capacity": CYCLES_CAPACITY,
                "cycles_record": layout.nbytes, "cycle_layout": layout.as_dict(),
                "frames": self.ch_frames.name, "frames_capacity": self.ch_frames.capacity,
                "frames_record": self.ch_frames.record_bytes, "record_wanted": self.ch_record_wanted.name,
                "epoch_t0_ns": time.time_ns() - (self.clock.now_ns() - self.t0_ns),
                "limiter_ticks": getattr(self.robot, "command_effect_ns", None) is not None}

    def _bus_facts(self) -> DaemonFacts:
        cfg, ctl = self.cfg, self.controller
        lim = ctl.limiter
        return DaemonFacts(
            command_space=self.robot.info.command_space,
            hard_limits=tuple(h.tolist() for h in ctl.hard_limits),
            limits=(lim.max_velocity.tolist(), lim.max_acceleration.tolist(), lim.max_jerk.tolist()),
            n_points=int(cfg.target.points.shape[0]), image_size=(cfg.camera.width, cfg.camera.height),
            joint_names=tuple(self.robot.info.joint_names))

    def _spawn_bus(self) -> None:
        """Start the bus process and wait until its zenoh session is open (raises
        ConfigError/HardwareError as the session would).  Call from a non-FIFO thread."""
        self._await_bus(self._launch_bus())

    def _launch_bus(self) -> tuple:
        """Start the bus process (returns at once: it starts while the vision process does)."""
        import cv2  # noqa: F401  (import before spawning: it briefly rewrites sys.path)

        cfg = self.cfg
        ctx = mp.get_context("spawn")
        ready, errors = ctx.Event(), ctx.Queue()
        proc = ctx.Process(target=bus_process_main, name="vsd-bus", daemon=True,
                           args=(cfg.raw, cfg.source, self._bus_channels, self._bus_facts(), ready, errors))
        proc.start()
        self._bus_proc, self._bus_errors = proc, errors  # stopped by shutdown() whatever happens
        return proc, ready, errors

    def _await_bus(self, launched: tuple) -> None:
        proc, ready, errors = launched
        t_end = time.monotonic() + 30.0
        while not ready.wait(timeout=0.05):
            if not proc.is_alive():
                self._bus_proc = None
                raise HardwareError(f"bus process exited during start-up (code {proc.exitcode})")
            if time.monotonic() > t_end:
                raise HardwareError("bus process did not start within 30 s")
        try:  # a start-up failure was put on the queue before ready was set
            detail, msg = errors.get(timeout=0.05)
        except queue.Empty:
            detail = msg = None
        if detail is not None or msg:
            proc.join(timeout=2.0)
            if detail is not None:
                raise ConfigError(*detail)
            raise HardwareError(msg.removeprefix("bus process: "))

    def _check_bus(self) -> None:
        """A dead bus process: disable the robot, report, restart (bounded) or end the run."""
        proc = self._bus_proc
        if proc is None or proc.is_alive() or self.stop_event.is_set():
            return
        self._bus_proc = None
        reason = f"bus process died (exit code {proc.exitcode})"
        try:
            _detail, msg = self._bus_errors.get_nowait()
            reason += f": {msg}"
        except (queue.Empty, OSError, ValueError):
            pass
        self.controller.submit("disable")  # to rest: nobody can see or command the robot now
        self.bus_last_failure = reason
        self.event({"event": "fault", "source": "bus", "reason": f"{reason}; robot disabled"})
        tl = self.cfg.telemetry
        if not tl.bus_restart or self.bus_restarts >= tl.bus_max_restarts:
            why = "telemetry.bus_restart is false" if not tl.bus_restart else \
                f"telemetry.bus_max_restarts ({tl.bus_max_restarts}) reached"
            self.end_run(f"{reason}; not restarted ({why})")
            return
        self.bus_restarts += 1
        try:
            self._spawn_bus()
        except VsdError as exc:
            self.end_run(f"{reason}; restart failed: {exc}")
            return
        self.event({"event": "bus_restarted", "source": "bus", "restarts": self.bus_restarts,
                    "reason": "robot disabled: enable to servo again"})

    def _stop_bus(self) -> None:
        proc, self._bus_proc = self._bus_proc, None
        if proc is None:
            return
        self.ch_bus_stop.bump()  # it publishes the events still queued, then closes the session
        proc.join(timeout=5.0)
        if proc.is_alive():
            proc.kill()
            proc.join(timeout=2.0)

    # -- relay thread: events and status records out (never touches the robot) --------------------
    def _relay_loop(self) -> None:
        while True:
            stopping = self._relay_stop.is_set()
            for ev in self.events.pop_all() + self._driver_events():
                self._log_event(ev)
                self._forward_event(ev)
            if self.ch_status_wanted.changed():
                now = time.monotonic()
                if now - self._last_status_t >= STATUS_MIN_INTERVAL_S or stopping:
                    self._last_status_t = now
                    try:
                        self.ch_status.write(dumps(self.status_record()).encode())
                    except Exception:
                        log.exception("status record failed")
            if stopping:
                break
            self._relay_stop.wait(RELAY_PERIOD_S)

    @staticmethod
    def _log_event(ev: dict) -> None:
        level = _EVENT_LEVELS.get(ev.get("event"))
        if level is None or ev.pop("_logged", False):
            return
        kind, source = ev.get("event"), ev.get("source")
        head = f"{kind} ({source})" if source else str(kind)
        line = format_event(ev)
        # The template names the kind: repeats of one kind are summarised, not of all events.
        log.log(level, head.replace("%", "%%") + "%s", line[len(head):])

    def _forward_event(self, ev: dict) -> None:
        data = dumps(ev).encode()
        if len(data) > EVENT_RECORD_BYTES:
            short = dict(ev, reason=str(ev.get("reason", ""))[:EVENT_RECORD_BYTES // 2] + "...")
            short.pop("faults", None)
            data = dumps(short).encode()[:EVENT_RECORD_BYTES]
        if not self.ch_events.push(data):
            self.ch_events.count_drop()  # the bus process fell behind: count, never wait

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

    # -- controls, events, supervision ------------------------------------------------------------
    @property
    def controls(self):
        from vsd.runtime.controls import Controls

        return Controls(self)

    def event(self, ev: dict) -> None:
        """Queue an event (any thread, never blocks): logged once and published by the relay."""
        ev.setdefault("t_s", (self.clock.now_ns() - self.t0_ns) * 1e-9)
        self.events.push(ev)

    _event = event

    def end_run(self, reason: str, exc_info: BaseException | None = None) -> None:
        """A fault ended the run: report it, stop, and make ``vsd run`` exit 1."""
        if self.terminal is None:
            self.terminal = reason
        self.fault = self.fault or reason
        if exc_info is not None:
            log.error("%s", reason, exc_info=exc_info)  # with the traceback: a bug to fix
        self.event({"event": "run_ended", "source": "daemon", "reason": reason,
                    "_logged": exc_info is not None})
        self.stop_event.set()

    def needs_reenable(self) -> bool:
        """An enable now must go through the driver's reenable() (after a robot fault)."""
        st = self.last_state
        return hasattr(self.robot, "reenable") and (self.fault is not None or (st is not None and not st.can_move))

    def request_stop(self) -> None:
        self.stop_event.set()

    def wait(self, duration_s: float | None = None, until_converged: bool = False,
             on_tick=None, tick_s: float = 0.5) -> None:
        """Block until stop is requested, ``duration_s`` passed, or convergence (if asked)."""
        rt = self.cfg.runtime.fifo_priority > 0
        if rt:  # helpers started since the control thread raised its own (the watchdog pinger)
            raise_helper_threads(threading.enumerate())
        with HelperPriority(rt):  # this loop takes the GIL every 20 ms (vsd.runtime.realtime)
            self._wait(duration_s, until_converged, on_tick, tick_s)

    def _wait(self, duration_s, until_converged, on_tick, tick_s) -> None:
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
            self._check_bus()
            if self.reenable_wanted:
                self.reenable_wanted = False
                self.controls.enable()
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
        self.event({"event": "fault", "source": "vision", "reason": msg})

    def shutdown(self, rest_timeout_s: float = 5.0) -> None:
        """Bring the robot to rest, then stop everything.  Idempotent."""
        # While the control thread runs it alone sets ``resting`` (from stop_event, at the top
        # of a cycle): set from here it could land between the cycle record and the step, and
        # the recorded inputs would not be what the step saw.
        if self.controller is not None and not self._control_running:
            self.controller.resting = True
        self.stop_event.set()
        phases, t_phase = [], time.monotonic()

        def phase(name: str) -> None:
            nonlocal t_phase
            now = time.monotonic()
            phases.append((name, now - t_phase))
            t_phase = now

        if self._control_started and not self._control_done.wait(timeout=rest_timeout_s + 2.0):
            log.error("control thread did not finish; halting the robot directly")
        self._close_robot()
        phase("rest")
        if getattr(self, "_mp_stop", None) is not None:
            self._mp_stop.set()
        if self._vision_proc is not None:
            self._vision_proc.join(timeout=5.0)
            if self._vision_proc.is_alive():
                self._vision_proc.kill()
                self._vision_proc.join(timeout=2.0)
            self._vision_proc = None
        if isinstance(getattr(self, "_mp_stop", None), ShmFlag):
            self._mp_stop.close()
            self._mp_stop = None
        phase("vision")
        self._relay_stop.set()  # last events forwarded before the bus process stops
        for t in self._threads:
            t.join(timeout=3.0)
        self._threads = []
        phase("threads")
        self._stop_bus()
        phase("bus")
        total = sum(dt for _, dt in phases)
        if total > 5.0:  # say where a slow stop spent its time (TimeoutStopSec budgets)
            log.warning("stopping took %.1f s (%s)", total, ", ".join(f"{n} {dt:.1f} s" for n, dt in phases))
        self._record_counts_at_close = self._record_counts()
        for ch in self._channels_open:
            ch.close()
        self._channels_open = []
        self.ch_cycles = self.ch_frames = self.ch_record_wanted = None
        for slot in (self._meas_slot, self._pose_slot):
            if slot is not None:
                slot.close()
        self._meas_slot = self._pose_slot = None
        self.realtime.close()
        if self.controller is not None and (self._control_done.is_set() or not self._control_started):
            self.controller.limiter.release()
        if self.cfg.runtime.gc_mode == "freeze":
            gc.unfreeze()

    def _close_robot(self) -> None:
        if self.robot is not None:
            try:
                self.robot.close()
            except Exception:
                log.exception("closing the robot driver failed")

    # -- control thread helpers -----------------------------------------------------------------
    def _command_time_source(self):
        """() -> s since t0: the earliest a command computed now can take effect on the robot,
        for the limiter's real-time steps; after the write control_loop reports the latest with
        ``limiter.took_effect``.  A command takes effect when written (earliest: now; latest: when
        the write returned), unless the driver applies commands on its own tick and says which
        tick a write at a given time lands on (optional ``command_effect_ns(write_ns)``)."""
        clock, t0_ns = self.clock, self.t0_ns
        effect_ns = getattr(self.robot, "command_effect_ns", None)
        if effect_ns is None:
            return lambda: (clock.now_ns() - t0_ns) * 1e-9
        return lambda: (effect_ns(clock.now_ns()) - t0_ns) * 1e-9

    def _publish_pose(self, state) -> None:
        rec = self._pose_rec
        rec[0] = (state.stamp_ns - self.t0_ns) * 1e-9
        rec[1:17] = state.b_T_e.reshape(-1)
        rec[17] = self.control_start_s if self._control_running else -1.0
        self._pose_slot.write(rec)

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
            "ended_by_fault": self.terminal,
            "bus_restarts": self.bus_restarts,
            "recording": self._record_counts(),
            "safety": ctl.safety.summary() if ctl is not None and ctl.safety is not None else None,
        }

    def _record_counts(self) -> dict | None:
        """Per-cycle records and frames handed to the recorder / live view, and those dropped
        because it was behind (None: no recording channels)."""
        if self.ch_cycles is None:
            return getattr(self, "_record_counts_at_close", None)
        # cycle records only: the ring also carries the controller snapshots (vsd/record/snapshot.py)
        cw = self.cycle_writer
        return {"cycles_sent": int(cw.written if cw is not None else self.ch_cycles.pushed),
                "cycles_dropped": int(self.ch_cycles.dropped),
                "frames_sent": int(self.ch_frames.pushed), "frames_dropped": int(self.ch_frames.dropped)}

    def status_record(self) -> dict:
        """The status the control process knows (the bus process adds config and versions)."""
        ctl = self.controller
        st = ctl.status
        timing = self.stats.summary(skip=min(50, self.stats.cycles))
        mode = st.mode
        if self.fault is not None and mode not in ("stopped", "disabled"):
            mode = "fault"
        return {
            "name": self.cfg.name,
            "mode": mode,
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
            "ended_by_fault": self.terminal,
            "robot": {"driver": self.cfg.robot.driver, "mode": getattr(self.last_state, "mode", None),
                      "rate_hz": self.cfg.robot.rate_hz},
            "camera": {"driver": self.cfg.camera.driver, "frames": self.frames,
                       "frames_dropped": self.frames_dropped},
            "bus": {"restarts": self.bus_restarts, "last_failure": self.bus_last_failure},
            "timing": timing,
            "summary": self.summary(),
            "uptime_s": (self.clock.now_ns() - self.t0_ns) * 1e-9,
        }

    def status(self) -> dict:
        """The full status (in-process callers; remote ones get it from the bus process)."""
        from vsd.runtime.bus_process import _versions

        return dict(self.status_record(), config=self.cfg.source, versions=_versions())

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
