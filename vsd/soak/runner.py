"""One soak: start the hardware and the real daemon, inject the scheduled faults, observe,
recover, check, and leave nothing running.

Every wait is bounded; the soak stops starting faults at ``duration_s`` and then stops the
daemon (SIGTERM) and the emulators by PID.  Only 127.0.0.1 (and 127.0.0.N for the UR emulator)
is used.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from vsd.soak import checks
from vsd.soak.injectors import HARNESSES, camera_command, flood, freeze, vision_pid
from vsd.soak.observers import ProcWatch, ZenohObserver, alive, children, comm
from vsd.soak.scenario import catalogue, schedule

CONFIGS = {"ur": "configs/ur-emulated.toml", "dynamixel": "configs/ptu-emulated.toml", "sim": None}
LIGHT_OVERRIDES = ["runtime.fifo_priority=0", "runtime.spin_us=0.0"]
ENGAGED = ("servoing", "converged")
V_TOL, A_TOL = 1.02, 1.10  # limit ratios accepted (velocity quantisation, finite differences)
ACCEL_WINDOW_S = 0.010  # acceleration: velocity change over 10 ms of the robot's clock
RECOVER_TIMEOUT_S = 15.0
RECOVER_STABLE_S = 1.0  # servoing this long after a recovery, to count as recovered
START_TIMEOUT_S = 60.0
MAX_DAEMON_STARTS = 8


def _free_port(kind=socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def find_config(robot: str) -> str | None:
    """The example config of ``robot``: the shipped one (vsd.shipped), from any directory."""
    from vsd.shipped import resolve_config

    rel = CONFIGS[robot]
    return None if rel is None else resolve_config(rel)


class DaemonRun:
    """One ``vsd run`` subprocess with its stdout/stderr files."""

    def __init__(self, argv: list[str], workdir: Path, index: int):
        env = dict(os.environ)
        for k in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID"):
            env.pop(k, None)
        self.index = index
        self.err_path = workdir / f"daemon-{index}.err"
        self.out_path = workdir / f"daemon-{index}.out"
        self._out = open(self.out_path, "wb")
        self._err = open(self.err_path, "wb")
        self.t_start = time.monotonic()
        self.proc = subprocess.Popen(argv, stdout=self._out, stderr=self._err, stdin=subprocess.DEVNULL,
                                     env=env, cwd=str(workdir))
        self.pid = self.proc.pid
        self.watch = ProcWatch(self.pid).start()
        self.exit_code: int | None = None
        self.ended_by: str | None = None  # the fault it ended on, or "sigterm"
        self.children_seen: dict[int, str] = {}

    def poll(self) -> int | None:
        if self.exit_code is None:
            for c in children(self.pid):
                self.children_seen.setdefault(c, comm(c))
            rc = self.proc.poll()
            if rc is not None:
                self.exit_code = rc
                self._close_files()
        return self.exit_code

    def terminate(self, timeout_s: float = 15.0) -> int:
        if self.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5.0)
                self.ended_by = "sigkill (did not exit on SIGTERM)"
            self.poll()
        self.watch.stop()
        return self.exit_code

    def _close_files(self) -> None:
        for f in (self._out, self._err):
            if not f.closed:
                f.close()

    def stderr(self) -> str:
        try:
            return self.err_path.read_text(errors="replace")
        except OSError:
            return ""


class Soak:
    def __init__(self, robot: str, duration_s: float, seed: int = 0, light: bool = False,
                 workdir: Path | None = None, config: str | None = None, log=None, only=None):
        from vsd.config import load_config

        if robot not in HARNESSES:
            raise ValueError(f"unknown robot {robot!r} (ur, dynamixel, sim)")
        self.robot = robot
        self.duration_s = float(duration_s)
        self.seed = seed
        self.light = light
        self.workdir = Path(workdir)
        if config is not None:
            from vsd.shipped import resolve_config

            config = resolve_config(config)
        self.config_path = config if config is not None else find_config(robot)
        self.cfg = load_config(self.config_path)
        self.faults = catalogue(robot, self.cfg)
        if only:
            known = {f.name for f in self.faults}
            unknown = [n for n in only if n not in known]
            if unknown:
                raise ValueError(f"--faults: unknown for {robot}: {', '.join(unknown)} (known: {', '.join(sorted(known))})")
            self.faults = [f for f in self.faults if f.name in only]
        self.log = log or (lambda line: print(line, file=sys.stderr, flush=True))
        self.zenoh_port = _free_port()
        self.camera_port = _free_port(socket.SOCK_DGRAM)
        self.harness = HARNESSES[robot](self.cfg, self.config_path, self.workdir, light)
        self.runs: list[DaemonRun] = []
        self.observer: ZenohObserver | None = None
        self.records: list[dict] = []
        self.problems: list[str] = []  # failures not tied to one fault
        self.notes: list[str] = []  # what was seen and is not a failure
        self.t0 = time.monotonic()

    # -- daemon lifecycle ---------------------------------------------------------------------
    def _argv(self) -> list[str]:
        argv = [sys.executable, "-P", "-m", "vsd.cli.main", "run", "--duration", str(self.duration_s + 600.0)]
        if self.config_path:
            argv += ["--config", self.config_path]
        sets = [f'zenoh.listen=["tcp/127.0.0.1:{self.zenoh_port}"]',
                f"camera.options.control_port={self.camera_port}", "runtime.progress='never'"]
        sets += self.harness.overrides() + (LIGHT_OVERRIDES if self.light else [])
        for s in sets:
            argv += ["--set", s]
        return argv

    @property
    def run(self) -> DaemonRun:
        return self.runs[-1]

    def _start_daemon(self) -> bool:
        """Start ``vsd run`` and wait until it servos; False (with a problem noted) if not."""
        if len(self.runs) >= MAX_DAEMON_STARTS:
            self.problems.append(f"daemon started {MAX_DAEMON_STARTS} times: giving up")
            return False
        if self.observer is not None:
            self.observer.close()
        self.runs.append(DaemonRun(self._argv(), self.workdir, len(self.runs) + 1))
        self.observer = ZenohObserver(f"tcp/127.0.0.1:{self.zenoh_port}", self.cfg.name)
        if isinstance(self.harness, HARNESSES["sim"]):
            self.harness.states = lambda: self.observer.snapshot()[1]
        try:
            self.observer.open(START_TIMEOUT_S, alive=lambda: self.run.poll() is None)
        except ConnectionError as exc:
            self.problems.append(f"daemon run {self.run.index}: {exc}; exit {self.run.poll()}: "
                                 f"{self._tail(self.run)}")
            return False
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline:
            if self.run.poll() is not None:
                self.problems.append(f"daemon run {self.run.index} exited {self.run.exit_code} while starting: "
                                     f"{self._tail(self.run)}")
                return False
            if self.observer.last_mode() in ENGAGED:
                return True
            time.sleep(0.1)
        self.problems.append(f"daemon run {self.run.index} never servoed within {START_TIMEOUT_S:g} s "
                             f"(last mode {self.observer.last_mode()})")
        return False

    @staticmethod
    def _tail(run: DaemonRun, n: int = 3) -> str:
        lines = [x for x in run.stderr().strip().splitlines() if x.strip()]
        return " | ".join(lines[-n:])[:500] or "(no stderr)"

    def _sleep_watching(self, seconds: float, watch: bool = True) -> None:
        """Sleep, returning early if the daemon exits (``watch``)."""
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end and (self.run.poll() is None or not watch):
            time.sleep(min(0.05, max(0.0, t_end - time.monotonic())))

    def _wait_mode(self, modes, t_from: float, timeout_s: float, stable_s: float = 0.0) -> float | None:
        """CLOCK_MONOTONIC receive time of the first state in ``modes`` after ``t_from`` from
        which every state stays in ``modes`` for ``stable_s`` (None on timeout)."""
        deadline = time.monotonic() + timeout_s + stable_s
        while time.monotonic() < deadline and self.run.poll() is None:
            _, states = self.observer.snapshot()
            start = None
            for t, m in states:
                if t < t_from:
                    continue
                if m.get("mode") not in modes:
                    start = None
                elif start is None:
                    start = t
                if start is not None and t - start >= stable_s:
                    return start
            time.sleep(0.05)
        return None

    # -- one fault -------------------------------------------------------------------------------
    def _rest_time_s(self) -> float:
        """Time to stop from full speed within the limits (plus a margin for the last cycles)."""
        v, a = self.harness.v_max, self.harness.a_max
        j = np.asarray(self.cfg.robot.limits.jerk, float)
        return float(np.max(v / a + a / j)) + 0.3

    def _hold_s(self, spec) -> float:
        """How long the fault lasts: a fault that clears by itself (camera) must last until the
        robot has had time to come to rest, plus time to see it resting."""
        if spec.recovery == "auto":
            return max(spec.hold_s, spec.deadline_s + self._rest_time_s() + 0.5)
        return spec.hold_s

    def _inject(self, spec, rec: dict) -> float:
        """Do the fault; returns its CLOCK_MONOTONIC injection time.  Blocks for the faults that
        are held by this thread (vision frozen, floods)."""
        hold_s = self._hold_s(spec)
        if spec.target == "robot":
            t = time.monotonic()
            self.harness.inject(spec)
            return t
        if spec.target == "daemon":
            self.run.poll()  # note its children first: none may outlive it
            t = time.monotonic()
            os.kill(self.run.pid, signal.SIGKILL)
            return t
        if spec.name == "camera_stall":
            return camera_command(self.camera_port, "stall", hold_s)
        if spec.name == "target_hidden":
            return camera_command(self.camera_port, "hide", hold_s)
        if spec.name == "vision_frozen":
            pid = vision_pid(self.run.pid, self.camera_port)
            if pid is None:
                raise RuntimeError("no vision process found among the daemon's children")
            t = time.monotonic()
            freeze(pid, hold_s)
            return t
        if spec.name == "flood_valid_with_stop":
            stop = threading.Event()
            count = [0]
            value = repr(float(self.cfg.control.target_lost_timeout_s))
            th = threading.Thread(target=lambda: count.__setitem__(0, flood(
                self.observer, spec.args["rate_hz"], spec.hold_s, True, value, stop)), daemon=True)
            th.start()
            time.sleep(spec.hold_s / 2)
            t = time.monotonic()
            reply = self.observer.setpoint("stop", "true", timeout_s=2.0)
            rec["stop_reply"] = None if reply is None else {"applied": reply.get("applied"),
                                                            "reply_ms": round((time.monotonic() - t) * 1e3, 1)}
            th.join(spec.hold_s + 5.0)
            stop.set()
            rec["setpoints_sent"] = count[0]
            return t
        if spec.name == "flood_invalid":
            t_first = []
            rec["setpoints_sent"] = flood(self.observer, spec.args["rate_hz"], spec.hold_s, False, "",
                                          threading.Event(), started=t_first.append)
            return t_first[0]
        raise ValueError(f"unknown fault {spec.name!r}")

    def _fault(self, spec) -> dict:
        rec: dict = {"fault": spec.name, "t_s": round(time.monotonic() - self.t0, 2),
                     "run": self.run.index, "mode_before": self.observer.last_mode(), "failures": []}
        fail = rec["failures"].append
        t_pre = time.monotonic()
        try:
            t_inj = self._inject(spec, rec)
        except Exception as exc:
            fail(f"injection failed: {type(exc).__name__}: {exc}")
            rec["ok"] = False
            return rec
        rest_deadline = t_inj + spec.deadline_s + self._rest_time_s()
        if spec.recovery == "auto":  # it clears itself: the robot rests until then
            hold_end = t_inj + self._hold_s(spec)
            self._sleep_watching(hold_end - time.monotonic())
            t_window_end = hold_end - 0.05
        else:  # hold it at least until the robot must be at rest, plus time to see it resting
            hold_end = max(t_inj + spec.hold_s, rest_deadline + 0.3 if spec.rest else 0.0,
                           t_inj + spec.deadline_s + 0.3)
            self._sleep_watching(hold_end - time.monotonic(), watch=spec.target != "daemon")
            t_window_end = time.monotonic()
        if spec.target == "robot":
            try:
                self.harness.clear(spec)
            except Exception as exc:
                fail(f"clearing the fault failed: {type(exc).__name__}: {exc}")
        events, states = self.observer.snapshot()
        r = checks.reaction(events, states, t_inj, spec.expect_event, spec.expect_mode, spec.deadline_s)
        rec["reaction"] = r
        if r.get("already_in_mode"):
            fail(f"already in mode {spec.expect_mode} when the fault took effect (something else did it first)")
        elif not r["ok"]:
            want = " and ".join(x for x in (f"event {spec.expect_event}" if spec.expect_event else "",
                                            f"mode {spec.expect_mode}" if spec.expect_mode else "") if x)
            fail(f"expected {want} within {r['deadline_ms']:g} ms; saw event after {r.get('event_ms')} ms, "
                 f"mode after {r.get('mode_ms')} ms (modes seen: "
                 f"{checks.modes_between(events, states, t_inj, t_window_end)})")
        # "stamp_ms": the driver's own detection stamp (CLOCK_MONOTONIC, as t_inj), where the event
        # has one: detection vs publication (a late "ms" with an early "stamp_ms" is the relay)
        rec["events"] = [{"ms": round((t - t_inj) * 1e3, 1),
                          **({"stamp_ms": round(m["stamp_ns"] / 1e6 - t_inj * 1e3, 1)}
                             if isinstance(m.get("stamp_ns"), int) else {}),
                          **{k: m[k] for k in ("event", "source", "reason", "mode") if k in m}}
                         for t, m in events if t_pre <= t <= t_window_end + 0.5
                         and m.get("event") != "setpoint_rejected"][:40]
        rec["rejected_events"] = sum(1 for t, m in events if t >= t_pre and m.get("event") == "setpoint_rejected")
        if spec.expect_mode is None:  # must not fault at all
            seen = checks.modes_between(events, states, t_inj, t_window_end)
            rec["modes_seen"] = seen
            if "fault" in seen:
                fail(f"mode fault during {spec.name} (modes seen: {seen})")
        if spec.name == "flood_valid_with_stop":
            sr = rec.get("stop_reply")
            if not sr or not sr.get("applied"):
                fail(f"stop during the flood not answered applied: {sr}")
        # the end of the run, if the fault ended it
        if self.run.poll() is None and spec.may_end_run:
            self._sleep_watching(1.0)
        ended = self.run.poll() is not None
        if spec.target == "daemon":  # no child may outlive the daemon
            t_gone = time.monotonic() + 2.0
            while time.monotonic() < t_gone and any(alive(p) for p in self.run.children_seen):
                time.sleep(0.05)
            orphans = [(p, n) for p, n in self.run.children_seen.items() if alive(p)]
            rec["orphans"] = [f"{p} {n[:60]}" for p, n in orphans]
            if orphans:
                fail(f"{len(orphans)} child process(es) outlived the SIGKILLed daemon by 2 s: {rec['orphans']}")
                for p, _ in orphans:
                    try:
                        os.kill(p, signal.SIGKILL)
                    except ProcessLookupError:
                        pass
        if ended:
            rec["exit_code"] = self.run.exit_code
            self.run.ended_by = spec.name
            if not spec.may_end_run:
                fail(f"daemon exited ({self.run.exit_code}) after {spec.name}, which must not end the run: "
                     f"{self._tail(self.run)}")
            elif self.run.exit_code == 0:
                fail(f"daemon exited 0 after {spec.name} ended the run (must be non-zero)")
        # motion on the robot's own clock: rest and limits
        samples = self.harness.motion(t_pre - 0.5)
        if spec.rest:
            if spec.name == "emulator_killed":  # its record died with it; the new one starts at rest
                rec["rest"] = {"ok": None, "why": "the emulated robot is gone (killed)"}
            else:
                rest = checks.at_rest([s for s in samples if s.mono_s >= t_inj], rest_deadline, t_window_end,
                                      self.harness.rest_eps)
                rec["rest"] = rest
                if not rest["ok"]:
                    fail(f"robot not at rest {self._rest_time_s() + spec.deadline_s:.2f} s after the fault: "
                         f"{rest}")
        # recovery
        if ended:
            t = time.monotonic()
            if self._start_daemon():
                rec["recovery"] = {"ok": True, "how": "daemon restarted", "ms": round((time.monotonic() - t) * 1e3)}
            else:
                rec["recovery"] = {"ok": False, "how": "daemon restart failed"}
                fail(f"daemon did not come back after a restart: {self.problems[-1] if self.problems else ''}")
        elif spec.recovery in ("enable", "auto"):
            t = time.monotonic()
            if spec.recovery == "enable":
                reply = self.observer.setpoint("enable", "true", timeout_s=3.0)
                rec["enable_reply"] = None if reply is None else reply.get("applied")
            # servoing again, for long enough to be believed (a daemon that never left servoing
            # while its bus was gone would otherwise pass at once)
            t_ok = self._wait_mode(ENGAGED, t, RECOVER_TIMEOUT_S, stable_s=RECOVER_STABLE_S)
            rec["recovery"] = {"ok": t_ok is not None, "how": spec.recovery,
                               "ms": None if t_ok is None else round((t_ok - t) * 1e3)}
            if t_ok is None:
                events, _ = self.observer.snapshot()
                tail = [m for tt, m in events if tt >= t][-3:]
                _, states = self.observer.snapshot()
                age = time.monotonic() - states[-1][0] if states else float("nan")
                fail(f"no servoing within {RECOVER_TIMEOUT_S:g} s after {spec.recovery} "
                     f"(last mode {self.observer.last_mode()}, last state {age:.1f} s ago, events {tail})")
                if self.run.poll() is not None:
                    rec["exit_code"] = self.run.exit_code
                    fail(f"daemon exited ({self.run.exit_code}) during recovery: {self._tail(self.run)}")
                    self._start_daemon()
        # limits over the whole fault, injection to recovery
        samples = self.harness.motion(t_pre - 0.5) if not ended else samples
        lim = checks.limit_ratios(samples, self.harness.v_max, self.harness.a_max, self.harness.a_halt,
                                  ACCEL_WINDOW_S)
        rec["limits"] = lim
        if lim.get("velocity", 0.0) > V_TOL:
            fail(f"velocity {lim['velocity']:.2f}x its limit (emulator's record)")
        for k in ("acceleration_daemon", "acceleration_halt"):
            if lim.get(k, 0.0) > A_TOL:
                fail(f"{k.replace('_', ' ')} {lim[k]:.2f}x its limit (over {ACCEL_WINDOW_S * 1e3:g} ms of the "
                     "robot's clock)")
        rec["ok"] = not rec["failures"]
        return rec

    # -- the whole soak ----------------------------------------------------------------------------
    def execute(self) -> dict:
        from vsd.soak.report import build_report

        try:
            self.harness.start()
            started = self._start_daemon()
            t_end = time.monotonic() + self.duration_s  # faults for duration_s once it servos
            if started:
                for spec, gap in schedule(self.faults, self.seed):
                    self._sleep_watching(gap)
                    if time.monotonic() >= t_end:
                        break
                    if self.run.poll() is not None:
                        self.problems.append(f"daemon run {self.run.index} exited {self.run.exit_code} "
                                             f"between faults: {self._tail(self.run)}")
                        if not self._start_daemon():
                            break
                        continue
                    if spec.target == "daemon" and self.duration_s >= 60.0 and \
                            time.monotonic() < t_end - 0.25 * self.duration_s:
                        continue  # a restart would cut the run RSS growth is measured on
                    if not self._engaged_before_fault():
                        continue
                    rec = self._fault(spec)
                    self.records.append(rec)
                    self.log(f"soak {self.robot}: {rec['t_s']:7.1f} s {spec.name:22s} "
                             f"{'ok' if rec['ok'] else 'FAIL: ' + '; '.join(rec['failures'])}")
                    if self.run.poll() is not None and not rec.get("recovery", {}).get("ok"):
                        break
        finally:
            self._finish()
        return build_report(self)

    def _engaged_before_fault(self) -> bool:
        """The daemon must be servoing before a fault is injected.  If it is not, something
        nobody injected happened: record it (with the events since the last fault) as a failure,
        then try ``enable``."""
        mode = self.observer.last_mode()
        if mode in ENGAGED:
            return True
        if mode == "target_lost":  # an expected outcome (e.g. frames late under load): note it, wait
            t = time.monotonic()
            t_ok = self._wait_mode(ENGAGED, t, RECOVER_TIMEOUT_S, stable_s=RECOVER_STABLE_S)
            self.notes.append(f"{t - self.t0:.1f} s: target_lost between faults (nothing injected), "
                              + (f"servoing again after {(t_ok - t) * 1e3:.0f} ms" if t_ok else "not back"))
            if t_ok is not None:
                return True
        t_last = self.t0
        if self.records:
            t_last = self.t0 + self.records[-1]["t_s"] + 1.0
        events, _ = self.observer.snapshot()
        seen = [{k: m[k] for k in ("event", "source", "reason", "mode") if k in m}
                for t, m in events if t >= t_last and m.get("event") in ("fault", "mode", "warning")][-6:]
        rec = {"fault": "(not injected)", "t_s": round(time.monotonic() - self.t0, 2), "run": self.run.index,
               "mode_before": mode, "failures": [f"daemon in mode {mode} between faults, nothing injected; "
                                                  f"events: {seen}"], "ok": False}
        t = time.monotonic()
        reply = self.observer.setpoint("enable", "true", timeout_s=3.0)
        t_ok = self._wait_mode(ENGAGED, t, RECOVER_TIMEOUT_S, stable_s=RECOVER_STABLE_S)
        rec["recovery"] = {"ok": t_ok is not None, "how": "enable",
                           "ms": None if t_ok is None else round((t_ok - t) * 1e3)}
        rec["enable_reply"] = None if reply is None else reply.get("applied")
        if t_ok is None:
            rec["failures"].append(f"no servoing within {RECOVER_TIMEOUT_S:g} s after enable")
        self.records.append(rec)
        self.log(f"soak {self.robot}: {rec['t_s']:7.1f} s (not injected)         FAIL: {rec['failures']}")
        return False

    def _finish(self) -> None:
        if self.runs and self.run.poll() is None:
            self.run.ended_by = "sigterm"
            rc = self.run.terminate()
            if rc != 0:
                self.problems.append(f"daemon run {self.run.index}: exit {rc} on SIGTERM (expected 0): "
                                     f"{self._tail(self.run)}")
        for r in self.runs:
            r.terminate()
        if self.observer is not None:
            self.observer.close()
        self.harness.close()
        time.sleep(0.3)
        left = []
        for r in self.runs:
            for pid, name in r.children_seen.items():
                if alive(pid) and pid not in self.harness.pids():
                    left.append((pid, name))
        for pid in self.harness.pids():
            left.append((pid, "emulator"))
        self.leftovers = left
        for pid, _ in left:  # never leave anything running, but say so
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
