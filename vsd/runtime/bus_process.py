"""The bus process: the zenoh session and everything that talks to it, out of the control
process (issue 11; DESIGN.md "Where the processes are going").

It exchanges with the control process only through shared memory (vsd/runtime/channels.py):

* in: the state record (seqlock slot, written by the control thread), event records (a ring the
  control process fills and this process may fall behind on), the status record (JSON the
  control process writes on request, at most a few times per second);
* out: validated setpoints -- stop/disable/enable as request counters, the others as command
  records in a bounded ring; a full ring rejects the setpoint with reason "busy".

Setpoint validation (vsd/telemetry/setpoints.py) runs here, against the mode in the latest state
record.  The process dies with the daemon: PR_SET_PDEATHSIG and a parent-pid watch.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import time
from dataclasses import dataclass

import numpy as np

from vsd.control.laws import LAWS
from vsd.runtime.channels import RequestCounters, ShmBytesSlot, ShmCounter, ShmRing
from vsd.runtime.records import (CMD_ADAPTIVE, CMD_GAIN, CMD_GOAL, CMD_LAW, CMD_LIMITS, CMD_TEACH,
                                 CMD_TIMEOUT, LAW_NAMES, StateLayout, encode_command, state_message)
from vsd.runtime.realtime import thread_nice
from vsd.runtime.slots import SharedArraySlot
from vsd.errors import HardwareError
from vsd.telemetry.setpoints import Busy

log = logging.getLogger("vsd.bus")

STATUS_WAIT_S = 0.25  # how long a status query waits for a fresh status record
# ... and for the first one (the control process's relay thread may be slow to answer on a loaded
# machine; without any record the reply would lack the law, gains, timing: wait longer once)
STATUS_FIRST_WAIT_S = 2.0
STATUS_FRESH_S = 0.1  # a record younger than this answers without asking for a new one


@dataclass(frozen=True)
class BusChannels:
    """Names and sizes of the shared-memory channels (picklable: spawn arguments)."""

    state: str
    state_n: int
    events: str
    events_capacity: int
    events_record: int
    commands: str
    commands_capacity: int
    commands_record: int
    requests: str
    status: str
    status_bytes: int
    status_wanted: str
    stop: str  # ShmCounter: bumped by the daemon to stop this process
    # recording / live view (issue 12, vsd/record/): "" when the daemon made none
    cycles: str = ""
    cycles_capacity: int = 0
    cycles_record: int = 0
    cycle_layout: dict | None = None  # vsd.record.schema.CycleLayout sizes
    frames: str = ""
    frames_capacity: int = 0
    frames_record: int = 0
    record_wanted: str = ""  # vsd.record.switch.ShmSwitch: on while a recorder or view wants data
    epoch_t0_ns: int = 0  # wall-clock ns of the daemon's t0
    limiter_ticks: bool = False  # the robot applies commands on its own tick (limiter.ticks)


@dataclass(frozen=True)
class DaemonFacts:
    """What the control process knows at start-up and the bus process needs for validation."""

    command_space: str
    hard_limits: tuple  # (velocity, acceleration, jerk) lists, after the driver narrowed them
    limits: tuple  # the operating limits in force when this bus process was spawned (same shape)
    n_points: int
    image_size: tuple
    joint_names: tuple = ()  # the robot's (ROS 2 JointState names for a PTU's command)


class BusSide:
    """This process's ends of the channels."""

    def __init__(self, ch: BusChannels):
        self.layout = StateLayout(ch.state_n)
        self.state = SharedArraySlot(self.layout.size, name=ch.state)
        self.events = ShmRing(ch.events_capacity, ch.events_record, name=ch.events)
        self.commands = ShmRing(ch.commands_capacity, ch.commands_record, name=ch.commands)
        self.requests = RequestCounters(name=ch.requests)
        self.status = ShmBytesSlot(ch.status_bytes, name=ch.status)
        self.status_wanted = ShmCounter(name=ch.status_wanted)
        self.stop = ShmCounter(name=ch.stop)

    def latest_state(self) -> dict:
        _, rec = self.state.read()
        return self.layout.decode(rec)

    def close(self) -> None:
        for c in (self.state, self.events, self.commands, self.requests, self.status, self.status_wanted, self.stop):
            c.close()


class BusControls:
    """:class:`vsd.telemetry.setpoints.DaemonControls` across the process boundary.

    Reads come from the latest state record; every change is either a request counter (stop,
    disable, enable: never lost, never delayed) or a command record (``Busy`` when the ring is
    full).  Calls are serialised by the setpoint handler's lock (one producer)."""

    def __init__(self, side: BusSide, facts: DaemonFacts):
        self._side = side
        self._facts = facts

    def mode(self) -> str:
        s = self._side.latest_state()
        if s["fault"] and s["mode"] not in ("stopped", "disabled"):
            return "fault"
        return s["mode"]

    def enable(self) -> None:
        self._side.requests.request("enable")

    def disable(self) -> None:
        self._side.requests.request("disable")

    def stop(self) -> None:
        self._side.requests.request("stop")

    def known_laws(self) -> list[str]:
        names = sorted(LAWS)
        if self._facts.command_space == "twist":
            names = [n for n in names if n != "ptu"]
        return names

    def _push(self, data: bytes) -> None:
        if not self._side.commands.push(data):
            raise Busy()

    def set_law(self, name: str) -> None:
        self._push(encode_command(CMD_LAW, LAW_NAMES.index(name)))

    def set_gain(self, gain, adaptive) -> None:
        if adaptive is not None:
            self._push(encode_command(CMD_ADAPTIVE, *map(float, adaptive)))
        else:
            self._push(encode_command(CMD_GAIN, float(gain)))

    def n_points(self) -> int:
        return self._facts.n_points

    def image_size(self) -> tuple[int, int]:
        return tuple(self._facts.image_size)

    def set_desired_features(self, points_px: np.ndarray) -> None:
        self._push(encode_command(CMD_GOAL, np.asarray(points_px, float)))

    def teach(self) -> bool:
        if not self._side.latest_state()["meas_valid"]:
            return False
        self._push(encode_command(CMD_TEACH))
        return True

    def hard_limits(self):
        return tuple(np.asarray(v, float) for v in self._facts.hard_limits)

    def set_limits(self, velocity, acceleration, jerk) -> None:
        self._push(encode_command(CMD_LIMITS, np.asarray(velocity, float), np.asarray(acceleration, float),
                                  np.asarray(jerk, float)))

    def set_target_lost_timeout(self, timeout_s: float) -> None:
        self._push(encode_command(CMD_TIMEOUT, float(timeout_s)))


class StatusSource:
    """Builds status replies: the control process's status record (asked for when older than
    STATUS_FRESH_S), refreshed with the latest state record, plus what this process knows."""

    def __init__(self, side: BusSide, static: dict):
        self._side = side
        self._static = static
        self._last_seq = 0
        self._last_t = -1e9
        self._last: dict = {}
        self.record = None  # vsd.record.service.RecordService, when this process records/views

    def __call__(self) -> dict:
        side = self._side
        now = time.monotonic()
        if now - self._last_t > STATUS_FRESH_S:
            side.status_wanted.bump()  # "a fresh status record, please"
            t_end = now + (STATUS_WAIT_S if self._last else STATUS_FIRST_WAIT_S)
            while side.status.seq == self._last_seq and time.monotonic() < t_end:
                time.sleep(0.005)
        seq, data = side.status.read()
        if data is not None and seq != self._last_seq:
            self._last, self._last_seq, self._last_t = json.loads(data), seq, time.monotonic()
        st = dict(self._last)
        if not self._last:  # say so rather than answer without the control process's part
            st["control_status"] = f"no status record from the control process within {STATUS_FIRST_WAIT_S:g} s"
        else:
            st["control_status_age_s"] = round(time.monotonic() - self._last_t, 3)
        s = side.latest_state()
        mode = s["mode"]
        if s["fault"] and mode not in ("stopped", "disabled"):
            mode = "fault"
        st.update(mode=mode, feature_error_px=s["feature_error_px"], measurement_age_s=s["measurement_age_s"])
        st.update(self._static)
        st["bus"] = dict(st.get("bus", {}), pid=os.getpid(), events_dropped=side.events.dropped)
        if self.record is not None:
            try:
                st["record"] = self.record.status()
            except Exception as exc:
                st["record"] = {"error": f"{type(exc).__name__}: {exc}"}
        return st


def _versions() -> dict:
    import vsd

    from importlib import metadata

    out = {"vsd": vsd.__version__}
    # installed distributions' versions (zenoh's module has no __version__; no import needed)
    for name, dist in (("numpy", "numpy"), ("cv2", "opencv-python-headless"), ("zenoh", "eclipse-zenoh"),
                       ("ruckig", "ruckig")):
        try:
            out[name] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            try:
                out[name] = getattr(__import__(name), "__version__", "?")
            except Exception:
                pass
    return out


#: the nice value of the bus process's zenoh threads; 0 where it may not be lowered
ZENOH_NICE = -5


def bus_process_main(raw_config: dict, source: str, channels: BusChannels, facts: DaemonFacts,
                     ready_event, error_queue) -> None:
    """Entry point of the spawned bus process.  It stops when the daemon bumps the ``stop``
    counter (shared memory: a multiprocessing.Event deadlocks the daemon's set() when this
    process dies while waiting on it) or when the daemon is gone."""
    from vsd.runtime.vision_worker import _die_with_parent

    _die_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C goes to the daemon, which stops us
    from vsd.ops.journal import setup_logging

    from vsd.ops.journal import LEVELS

    level = os.environ.get("VSD_LOG_LEVEL", "info")  # vsd --log-level (vsd/cli/main.py)
    logs = setup_logging(level if level in LEVELS else "info")
    side = bus = record = ros2 = None
    term = {}

    def on_term(signum, frame):  # close the recording cleanly: the publish loop decides when
        term.setdefault("t", time.monotonic())

    signal.signal(signal.SIGTERM, on_term)
    try:
        from vsd.config import parse_config
        from vsd.telemetry.bus import TelemetryBus
        from vsd.telemetry.setpoints import SetpointHandler

        cfg = parse_config(raw_config, source)
        side = BusSide(channels)
        static = {"name": cfg.name, "host": socket.gethostname(), "config": source, "versions": _versions()}
        status_fn = StatusSource(side, static)

        limits = dict(zip(("velocity", "acceleration", "jerk"), facts.limits))
        handler = SetpointHandler(BusControls(side, facts), limits)
        if channels.cycles:
            from vsd.record.service import RecordService
            from vsd.telemetry.record_setpoint import RecordingSetpoints

            try:
                record = RecordService(cfg, channels, facts)
            except OSError as exc:  # e.g. the live view's port is taken
                raise HardwareError(f"live view: cannot listen on {cfg.view.host}:{cfg.view.port}: {exc}") from None
            status_fn.record = record
            handler = RecordingSetpoints(handler, record)
        bus = TelemetryBus(cfg.zenoh, cfg.name, status_fn, handler)
        # zenoh's runtime threads (they run the setpoint callbacks) start inside open() and
        # inherit this thread's nice: the stop path keeps up with a setpoint flood on a loaded
        # machine.  The recorder's and the live view's threads start after, at nice 0: image
        # encoding never gets ahead of vision.
        with thread_nice(ZENOH_NICE):
            bus.open()
        if cfg.ros2.enabled:  # vsd as a ROS 2 node (rmw_zenoh format) on the same session
            from vsd.ros2.attach import Ros2Attach

            ros2 = Ros2Attach(cfg, facts, bus, channels.epoch_t0_ns)
            if record is not None:
                record.ros2 = ros2
        if record is not None:
            record.start()  # the [record] file opens here: a bad path fails the start
        ready_event.set()
        _publish_loop(bus, side, facts, cfg.telemetry.state_rate_hz, record, term, ros2)
    except BaseException as exc:  # report to the parent, which decides
        from vsd.errors import ConfigError, VsdError

        text = str(exc) if isinstance(exc, VsdError) else f"{type(exc).__name__}: {exc}"
        detail = (exc.key, exc.problem) if isinstance(exc, ConfigError) else None
        try:
            error_queue.put((detail, f"bus process: {text}"))
            error_queue.close()
            error_queue.join_thread()
        except Exception:
            pass
        ready_event.set()
    finally:
        if record is not None:
            try:
                record.close()  # the last cycles and frames, then the file's summary and footer
            except Exception:
                log.exception("closing the recorder failed")
        if ros2 is not None:
            ros2.close()
        if bus is not None:
            bus.close()
        if side is not None:
            side.close()
        logs.close()


TERM_GRACE_S = 10.0  # after a SIGTERM, how long the daemon has to stop this process itself


def _publish_loop(bus, side: BusSide, facts: DaemonFacts, rate_hz: float, record=None, term=None,
                  ros2=None) -> None:
    """State at ``rate_hz`` when the control thread wrote a new record; every event record;
    until the stop counter moves (then one last pass: events queued before the stop are
    published), the parent died, or TERM_GRACE_S after a SIGTERM (a SIGTERM to the whole
    service, as systemd sends, leaves the daemon to stop this process in order; one after the
    daemon's death, PR_SET_PDEATHSIG, ends it at once).  ``record``: the RecordService fed
    with the same state messages and events."""
    term = {} if term is None else term
    period = 1.0 / rate_hz
    parent = os.getppid()
    nxt = time.monotonic()
    while True:
        stopping = side.stop.changed()
        bus.poll_link()  # a lost/regained router: status and an event (vsd/plant/link.py)
        while (ev := side.events.pop()) is not None:
            bus.publish_event(ev)
            if record is not None:
                record.on_event(ev)
        new, rec = side.state.read()
        if new:
            try:
                msg = state_message(side.layout.decode(rec), facts.command_space)
                bus.publish_state(msg)
                if record is not None:
                    record.on_state(msg)
                if ros2 is not None:  # vsd.ros2.attach.Ros2Attach (throttles itself)
                    ros2.on_state(msg)
            except Exception:
                log.exception("state publish failed")
        if stopping or os.getppid() != parent:
            break
        if "t" in term and time.monotonic() - term["t"] > TERM_GRACE_S:
            break
        nxt += period
        delay = nxt - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        else:
            nxt = time.monotonic()
