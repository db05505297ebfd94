"""The control thread: one cycle per robot period, nothing else.

Per cycle: the stop/disable/enable request counters (compared, never waited on), the robot
state, the newest measurement, at most a few validated setpoint records, the control step, the
command; every ``decim`` cycles (and on a mode change) the numeric state record for the bus
process.  No JSON, no logging on the happy path: events go to an in-process ring that a helper
thread forwards.

A fault the driver calls terminal (it cannot come back in this run, e.g. a lost serial bus with
reconnect off: ``HardwareError.terminal`` or the driver's ``fault_is_terminal``, vsd/errors.py)
and a crash of this loop end the run: the robot is halted, the fault is reported and ``vsd
run`` exits 1.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from vsd.errors import HardwareError, SafetyStop
from vsd.interfaces import RobotCommand
from vsd.modes import SERVO_MODES
from vsd.runtime.loop import FixedPeriodScheduler
from vsd.runtime.realtime import make_current_thread_realtime, raise_helper_threads
from vsd.record.schema import F_BACKOFF, F_HW_ERROR, F_ROBOT_FAULT
from vsd.runtime.records import LAW_NAMES, S, apply_command
from vsd.vision.measurement import decode

MAX_COMMANDS_PER_CYCLE = 8  # a 2,000/s flood is 4 per cycle at 500 Hz
FAULT_BACKOFF_NS = 50_000_000
REST_TIMEOUT_NS = 3_000_000_000


def is_terminal(exc: BaseException | None, robot) -> bool:
    """A fault that ends the run: the error says so (``terminal``) or the driver does
    (``fault_is_terminal``, optional)."""
    if exc is not None and getattr(exc, "terminal", False):
        return True
    try:
        return bool(getattr(robot, "fault_is_terminal", False))
    except Exception:
        return False


class _Backoff(Exception):
    pass


class StateWriter:
    """Fills the preallocated state record and writes it to the shared slot (control thread)."""

    def __init__(self, slot, layout, law_names=LAW_NAMES):
        self.slot = slot
        self.lay = layout
        self.rec = np.zeros(layout.size)
        self.law_index = {n: i for i, n in enumerate(law_names)}
        self.mode_index = {m: i for i, m in enumerate(SERVO_MODES)}

    def write(self, d, now_s: float, mode: str, lateness_ns: int, compute_ns: int) -> None:
        r, ctl = self.rec, d.controller
        st = ctl.status
        r[S["t_s"]] = now_s
        r[S["cycle"]] = d.stats.cycles
        r[S["mode"]] = self.mode_index.get(mode, 0)
        r[S["law"]] = self.law_index.get(ctl.law_name, -1)
        r[S["feature_error_px"]] = st.feature_error_px
        r[S["measurement_age_s"]] = st.measurement_age_s
        r[S["limits_hit"]] = st.limits_hit
        r[S["limits_reason"]] = st.limits_reason
        r[S["gain"]] = st.gain
        r[S["gain_bound"]] = st.gain_bound
        r[S["gain_clamped"]] = st.gain_clamped
        r[S["rank"]] = st.rank
        r[S["lateness_us"]] = lateness_ns / 1000.0
        r[S["compute_us"]] = compute_ns / 1000.0
        r[S["missed"]] = d.stats.missed
        r[S["frames"]] = d.frames
        r[S["frames_dropped"]] = d.frames_dropped
        m = d.last_meas
        r[S["meas_valid"]] = m is not None and m.valid
        r[S["fault"]] = d.fault is not None
        lay = self.lay
        r[lay.cmd:lay.pose] = ctl.limiter.velocity
        s = d.last_state
        if s is not None:
            r[S["has_pose"]] = 1.0
            r[lay.pose:lay.size] = s.b_T_e.reshape(-1)
        obs = getattr(ctl, "observer", None)
        if obs is not None:  # the target observer's posterior and counters (copied when it changes)
            r[S["has_observer"]] = 1.0
            r[S["obs_accepted"]], r[S["obs_rejected"]], r[S["obs_restarts"]] = obs.accepted, obs.rejected, obs.restarts
            obs.export_into(r[lay.observer:lay.cmd])
        self.slot.write(r)


def control_loop(d) -> None:
    """The body of the ``vsd-control`` thread for daemon ``d`` (vsd.runtime.daemon.Daemon)."""
    cfg = d.cfg
    d.realtime = make_current_thread_realtime(cfg.runtime.fifo_priority, cfg.runtime.lock_memory,
                                              cfg.runtime.cpu_dma_latency)
    for w in d.realtime.warnings:
        d.event({"event": "warning", "source": "realtime", "reason": w})
    if d.realtime.fifo:  # the threads sharing this one's GIL must not sit preempted holding it
        raise_helper_threads(threading.enumerate())
    period_ns = int(round(1e9 / cfg.robot.rate_hz))
    sched = FixedPeriodScheduler(d.clock, period_ns, int(cfg.runtime.spin_us * 1000), d.stats)
    ctl, robot = d.controller, d.robot
    kind = robot.info.command_space
    n_points, n_axes = cfg.target.points.shape[0], ctl.n_axes
    requests, commands = d.ch_requests, d.ch_commands
    writer = StateWriter(d.ch_state, d.state_layout)
    decim = max(1, int(round(cfg.robot.rate_hz / cfg.telemetry.state_rate_hz)))
    meas = None
    last_mode = None
    rest_deadline = None
    read_timeout_s = max(0.002, 2.0 / cfg.robot.rate_hz)
    fault_backoff_until = 0
    effect_ns = getattr(robot, "command_effect_ns", None)  # see Daemon._command_time_source
    cyc = d.cycle_writer  # the per-cycle record for the recorder (vsd/record/cycle_writer.py), or None
    if cyc is not None:
        ctl.command_time_s = cyc.wrap_time_source(ctl.command_time_s)
        cyc.controller = ctl  # its state at the start of each recorded file (vsd/record/snapshot.py)
    ctl.limiter.ticks = effect_ns is not None
    sched.start()
    d.control_start_s = (d.clock.now_ns() - d.t0_ns) * 1e-9
    d._control_running = True
    try:
        while True:
            sched.wait()
            if d.stall_s > 0:  # debug hook (tests): simulate a stuck cycle
                s, d.stall_s = d.stall_s, 0.0
                time.sleep(s)
            now_ns = d.clock.now_ns()
            now_s = (now_ns - d.t0_ns) * 1e-9
            if d.stop_event.is_set() and rest_deadline is None:
                ctl.resting = True
                rest_deadline = now_ns + REST_TIMEOUT_NS
            if cyc is not None:
                cyc.begin(now_s, ctl.resting)
            for req in requests.new_requests():  # stop/disable/enable: never behind a flood
                if req == "enable" and d.needs_reenable():
                    d.reenable_wanted = True  # the driver's reenable() runs off this thread
                    if cyc is not None:
                        cyc.request("reenable")
                else:
                    if cyc is not None:
                        cyc.request(req)
                    if req == "enable" and not hasattr(robot, "reenable"):
                        d.fault = None  # nothing to re-arm: the explicit enable clears the fault
                    ctl.submit(req)
            try:
                if now_ns < fault_backoff_until:
                    if cyc is not None:
                        cyc.flag(F_BACKOFF)
                    raise _Backoff()
                state = robot.read_state(read_timeout_s)
                if cyc is not None:
                    cyc.state(state)
                d.last_state = state
                d._publish_pose(state)
                new, rec = d._meas_slot.read()
                if new:
                    meas = decode(rec)
                    d.last_meas = meas
                    d.frames, d.frames_dropped = meas.frames, meas.frames_dropped
                for _ in range(MAX_COMMANDS_PER_CYCLE):  # only when step() applies them now
                    data = commands.pop()
                    if data is None:
                        break
                    apply_command(ctl, data, n_points, n_axes)
                    if cyc is not None:
                        cyc.setpoint(data)
                if cyc is not None and meas is not None:
                    cyc.measurement(rec, new)
                cmd = ctl.step(now_s, state, meas)
                if cyc is not None:
                    cyc.stepped(cmd)
                if not state.can_move:
                    if d.fault is None:
                        d.fault = f"robot mode {state.mode}"
                        d.event({"event": "fault", "source": "robot", "reason": d.fault,
                                 "faults": list(state.faults)})
                        ctl.enabled = False  # motion again only after an explicit enable
                        if cyc is not None:
                            cyc.flag(F_ROBOT_FAULT)
                        robot.halt()
                        if is_terminal(None, robot):
                            d.end_run(f"robot {cfg.robot.driver}: {d.fault}")
                            break
                else:
                    robot.write_command(RobotCommand(kind, cmd.copy()))
                    done_ns = d.clock.now_ns()  # the latest the command can have reached the robot
                    if effect_ns is not None:  # a tick robot: the latest tick it can be applied on
                        done_ns = effect_ns(done_ns)
                    ctl.limiter.took_effect((done_ns - d.t0_ns) * 1e-9)
                    if cyc is not None:
                        cyc.took_effect((done_ns - d.t0_ns) * 1e-9)
                    if d.command_log is not None:
                        row = d.command_log[d.commands_logged % d.command_log.shape[0]]
                        row[0] = now_s
                        row[1:] = cmd
                        d.commands_logged += 1
            except _Backoff:
                pass
            except (HardwareError, SafetyStop) as exc:
                ctl.enabled = False  # motion again only after an explicit enable
                if cyc is not None:
                    cyc.flag(F_HW_ERROR)
                terminal = is_terminal(exc, robot)
                if d.fault != str(exc):
                    d.fault = str(exc)
                    d.event({"event": "fault", "source": "robot", "reason": str(exc), "terminal": terminal})
                if terminal:
                    d.end_run(str(exc))
                    break
                robot.halt()
                ctl.limiter.reset()
                fault_backoff_until = now_ns + FAULT_BACKOFF_NS
            mode = ctl.status.mode
            if d.fault is not None and not ctl.enabled and mode != "stopped":
                # A fault holds until an explicit enable clears it: published at once (not after
                # the backoff's next step) and not as "disabled" once the robot can move again.
                mode = ctl.status.mode = "fault"
            changed = mode != last_mode
            if changed:
                d.event({"event": "mode", "mode": mode, "previous": last_mode})
                last_mode = mode
            compute_ns = sched.done()
            d.last_cycle_end_ns = d.clock.now_ns()
            if cyc is not None:
                cyc.end(d.stats.cycles, mode, sched.last_lateness_ns, compute_ns, d.stats.missed,
                        ctl.limiter.velocity, ctl.goal_px)
            if changed or d.stats.cycles % decim == 0:
                writer.write(d, now_s, mode, sched.last_lateness_ns, compute_ns)
            if rest_deadline is not None:
                at_rest = ctl.limiter.at_rest and (d.last_state is None or
                                                   float(np.max(np.abs(d.last_state.v_b))) < 1e-4)
                if at_rest or now_ns > rest_deadline:
                    break
    except Exception as exc:  # never leave the robot moving
        d.end_run(f"control loop crashed: {type(exc).__name__}: {exc}", exc_info=exc)
    finally:
        try:
            robot.halt()
        except Exception as exc:
            d.event({"event": "warning", "source": "robot", "reason": f"halt failed: {type(exc).__name__}: {exc}"})
        finally:
            d._control_done.set()
