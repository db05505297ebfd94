"""Recording and live view in the bus process (issue 12; DESIGN.md "Where the processes are
going").

A thread of the bus process drains the per-cycle ring (control thread) and the frame ring
(vision process), turns the records into the messages of vsd.record.schema and logs them to
the MCAP recorder and/or the live view.  It may fall behind: then the producers' rings fill
and they drop and count (never wait).  The zenoh side hands it the state messages, events and
setpoint replies.  While neither the recorder nor a view subscriber wants anything, the
shared-memory switch is off and the producers write nothing.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import threading
import time

import numpy as np
import orjson

from vsd.record import schema as sc
from vsd.record.snapshot import is_chunk as snapshot_chunk

log = logging.getLogger("vsd.record")

STATS_PERIOD_S = 1.0
CLOSE_DRAIN_S = 1.5  # at close, record what is queued for at most this long (the daemon waits 5 s)
CALIBRATION_PERIOD_S = 1.0
MAX_CYCLES_PER_PASS = 256  # then frames get their turn
IDLE_SLEEP_S = 0.005
ROS2_NO_IMAGE_PERIOD_S = 1.0  # [ros2] without images still wants the cycle records: frames at most this often


def dumps(obj) -> bytes:
    """Compact JSON with exact floats (shortest repr that reads back the same float64);
    non-finite floats become null.  orjson: about 10x cheaper than the json module on a cycle
    record (22 us against 255 us), which at 500 Hz is most of the recorder thread's time."""
    try:
        return orjson.dumps(obj, option=orjson.OPT_SERIALIZE_NUMPY)
    except TypeError:  # what orjson does not take (a non-str key...): the json module, cleaned
        return json.dumps(sc.clean(obj), separators=(",", ":"), default=str).encode()


def metadata_records(cfg, ch, facts) -> dict[str, dict[str, str]]:
    """The ``vsd`` and ``config`` MCAP metadata records (strings only)."""
    lay = ch.cycle_layout or {}
    vsd_md = {"schema_version": str(sc.SCHEMA_VERSION), "epoch_t0_ns": str(ch.epoch_t0_ns),
              "command_space": facts.command_space, "rate_hz": repr(cfg.robot.rate_hz),
              "images": cfg.record.images, "name": cfg.name}
    vsd_md.update({k: str(v) for k, v in lay.items()})
    # what a replay needs to build the same controller: the driver's hard limits (after open),
    # the operating limits when this bus process started, the limiter's tick mode
    vsd_md["hard_limits"] = json.dumps(dict(zip(("velocity", "acceleration", "jerk"), facts.hard_limits)))
    vsd_md["limits"] = json.dumps(dict(zip(("velocity", "acceleration", "jerk"), facts.limits)))
    vsd_md["limiter_ticks"] = "true" if ch.limiter_ticks else "false"
    try:
        import vsd

        vsd_md["vsd_version"] = vsd.__version__
    except Exception:
        pass
    return {sc.METADATA_VSD: vsd_md,
            sc.METADATA_CONFIG: {"raw_json": json.dumps(cfg.raw, default=str), "source": str(cfg.source)}}


class RecordService:
    """``RecordService(cfg, channels, facts)``; ``start()``; ``close()`` (drains, closes the file)."""

    def __init__(self, cfg, ch, facts):
        from vsd.record.frames import decode_frame  # noqa: F401 (import early: not on first frame)
        from vsd.record.recorder import Recorder
        from vsd.record.switch import ShmSwitch
        from vsd.runtime.channels import ShmRing

        self.cfg = cfg
        self.facts = facts
        self.epoch = int(ch.epoch_t0_ns)
        self.layout = sc.CycleLayout(**ch.cycle_layout)
        self.cycles = ShmRing(ch.cycles_capacity, ch.cycles_record, name=ch.cycles)
        self.frames = ShmRing(ch.frames_capacity, ch.frames_record, name=ch.frames)
        self.wanted = ShmSwitch(name=ch.record_wanted)
        self.recorder = Recorder(cfg.record, metadata_records(cfg, ch, facts))
        self.view = None
        self.ros2 = None  # vsd.ros2.attach.Ros2Attach, set by the bus process when [ros2] is on
        if cfg.view.enabled:
            from vsd.record.view import LiveView

            self.view = LiveView(cfg.view, cfg.name)
        self.lock = threading.RLock()  # recorder start/stop/tick (zenoh threads and this one)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        # frames are encoded (JPEG: OpenCV, the GIL released) on their own thread while this
        # one turns cycle records into JSON; a full queue leaves them in the ring (it drops)
        self._images: queue.Queue = queue.Queue(maxsize=2)
        self._image_thread: threading.Thread | None = None
        self.goal_px: list | None = None
        self.c_T_o: np.ndarray | None = None
        self.n_cycles = self.n_frames = 0
        self.n_meas = 0
        self._last_stats = 0.0
        self._last_calib_t = -1e9
        from vsd.control.mount import Mount

        # the camera's link: tool->camera on the hand, base->camera when fixed
        self._camera_parent, self._p_T_c = Mount.from_config(cfg.robot).camera_parent()
        self._cd_T_o = cfg.goal.cd_T_o
        self._drops0 = (self.cycles.dropped, self.frames.dropped)
        self._meas_cache: dict = {}
        self._frame_interval_s = 0.0
        self._meas_json: tuple = (None, b"")
        from vsd.record.snapshot import Assembler

        self._snapshots = Assembler()
        self.n_snapshots = 0
        self._last_cycle_s: float | None = None

    # -- control (any thread) ---------------------------------------------------------------------
    def start(self) -> None:
        if self.cfg.record.enabled:
            self.start_recording(None)
        self._thread = threading.Thread(target=self._run, name="vsd-record", daemon=True)
        self._thread.start()
        self._image_thread = threading.Thread(target=self._image_loop, name="vsd-record-images", daemon=True)
        self._image_thread.start()

    def default_path(self, name: str | None) -> str:
        """Where a recording started now goes: ``name`` (a bare file name) in record.dir, else
        record.path (or the next free stem.N.mcap), else vsd-<name>-<UTC time>.mcap in record.dir."""
        from vsd.record.recorder import numbered

        r = self.cfg.record
        folder = r.dir or (os.path.dirname(r.path) if r.path else "") or "."
        if name is not None:
            return os.path.join(folder, name)
        if r.path:
            k, p = 0, r.path
            while os.path.exists(p):
                k += 1
                p = numbered(r.path, k)
            return p
        return os.path.join(folder, time.strftime(f"vsd-{self.cfg.name}-%Y%m%d-%H%M%S.mcap", time.gmtime()))

    def start_recording(self, name: str | None) -> str:
        with self.lock:
            path = self.recorder.start(self.default_path(name))
            self.wanted.set(True)
            self._ask_snapshot()
        log.info("recording to %s", path)
        return path

    def stop_recording(self) -> list[str]:
        with self.lock:
            if not self.recorder.active:
                raise RuntimeError("not recording")
            self._drain(final=True)
            files = self.recorder.stop()
        log.info("recording stopped (%s)", files[-1] if files else "")
        return files

    def _ask_snapshot(self) -> None:
        if self.recorder.snapshot_wanted:
            self.recorder.snapshot_wanted = False
            self.wanted.request_snapshot()

    def status(self) -> dict:
        st = self.recorder.status()
        st.update(cycles=self.n_cycles, frames=self.n_frames, snapshots=self.n_snapshots,
                  cycles_dropped=self.cycles.dropped - self._drops0[0],
                  frames_dropped=self.frames.dropped - self._drops0[1])
        if self.view is not None:
            st["view"] = {"port": self.view.port, "host": self.cfg.view.host,
                          "subscribed_topics": sorted(self.view.subs.topics),
                          "images_throttled": self.view.images_throttled}
        return st

    # -- inputs from the bus side -------------------------------------------------------------
    def now_s(self) -> float:
        return (time.time_ns() - self.epoch) * 1e-9

    def on_state(self, msg: dict) -> None:
        rec, view = self.recorder, self.view
        want_view = view is not None and (view.wants(sc.TOPIC_STATE) or view.wants(sc.TOPIC_TF))
        if not rec.active and not want_view:
            return
        t = float(msg.get("t_s", 0.0))
        ts = sc.wall_ns(t, self.epoch)
        text = dumps(msg)
        b_T_e = np.asarray(msg["b_T_e"], float).reshape(4, 4) if msg.get("b_T_e") else None
        tf = sc.frame_transforms(t, self.epoch, b_T_e, self._p_T_c, self.c_T_o, self._cd_T_o, self._camera_parent)
        for chs in self._sinks(sc.TOPIC_STATE):
            chs.log_json(sc.TOPIC_STATE, text, ts)
        for chs in self._sinks(sc.TOPIC_TF):
            chs.tf.log(tf, log_time=ts)

    def on_event(self, ev) -> None:
        if isinstance(ev, (bytes, str)):
            try:
                ev = json.loads(ev)
            except ValueError:
                return
        if not isinstance(ev, dict):
            return
        sinks, log_sinks = self._sinks(sc.TOPIC_EVENTS), self._sinks(sc.TOPIC_LOG)
        if not sinks and not log_sinks:
            return
        t = float(ev.get("t_s", self.now_s()) or 0.0)
        ts = sc.wall_ns(t, self.epoch)
        if sinks:
            text = dumps(ev)
            for chs in sinks:
                chs.log_json(sc.TOPIC_EVENTS, text, ts)
        if log_sinks:
            line = sc.log_message(ev, self.epoch, self.cfg.name)
            for chs in log_sinks:
                chs.log.log(line, log_time=ts)

    def on_setpoint(self, field: str, payload: bytes, via: str, reply: dict) -> None:
        sinks = self._sinks(sc.TOPIC_SETPOINTS)
        if not sinks:
            return
        t = self.now_s()
        text = payload.decode("utf-8", "replace")[:2048] if isinstance(payload, (bytes, bytearray)) else str(payload)
        msg = sc.setpoint_message(t, field, {"payload": text, "via": via}, reply)
        data, ts = dumps(msg), sc.wall_ns(t, self.epoch)
        for chs in sinks:
            chs.log_json(sc.TOPIC_SETPOINTS, data, ts)

    def _sinks(self, topic: str) -> list:
        out = []
        if self.recorder.active:
            out.append(self.recorder.channels)
        if self.view is not None and self.view.wants(topic):
            out.append(self.view.channels)
        return out

    # -- the thread -------------------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                with self.lock:  # one consumer of the rings at a time (a stop setpoint drains too)
                    busy = self._drain()
                self._housekeeping()
            except Exception:
                log.exception("recorder pass failed")
                busy = False
            if not busy:
                self._stop.wait(IDLE_SLEEP_S)

    def _housekeeping(self) -> None:
        viewed = self.view is not None and self.view.watched
        want = self.recorder.active or viewed or self.ros2 is not None
        periods = ([self.view.image_period_s] if viewed else []) + \
            ([(self.ros2.image_period_s or ROS2_NO_IMAGE_PERIOD_S)] if self.ros2 is not None else [])
        interval = 0.0 if self.recorder.active or not want else min(periods)
        if want != self.wanted.is_set() or interval != self._frame_interval_s:
            self.wanted.set(want, interval)
            self._frame_interval_s = interval
        with self.lock:
            try:
                self.recorder.tick()
                self._ask_snapshot()  # a rotated file starts with the controller's state too
            except Exception as exc:  # e.g. the disk is full: stop recording, keep the daemon
                log.error("recording stopped: %s: %s", type(exc).__name__, exc)
                try:
                    self.recorder.stop()
                except Exception:
                    pass
        now = time.monotonic()
        if now - self._last_stats >= STATS_PERIOD_S:
            self._last_stats = now
            sinks = self._sinks(sc.TOPIC_RECORDER)
            if sinks:
                t = self.now_s()
                st = self.status()
                st["t_s"] = t
                data = dumps(st)
                for chs in sinks:
                    chs.log_json(sc.TOPIC_RECORDER, data, sc.wall_ns(t, self.epoch))

    def _drain(self, final: bool = False) -> bool:
        """One pass over both rings (``final``: until both are empty or CLOSE_DRAIN_S passed:
        what is left then is not recorded); True when there was something to do."""
        busy = False
        t_end = time.monotonic() + CLOSE_DRAIN_S
        if final:  # the frames handed to the image thread first, then everything here
            while self._images.unfinished_tasks and time.monotonic() < t_end:
                time.sleep(0.005)
        while True:
            n = 0
            for _ in range(MAX_CYCLES_PER_PASS):
                data = self.cycles.pop()
                if data is None:
                    break
                n += 1
                rec = np.frombuffer(data, dtype=np.float64)
                if snapshot_chunk(rec):
                    self._snapshot_chunk(data)
                else:
                    self._cycle(rec)
            behind = len(self.cycles) > self.cycles.capacity // 4
            for _ in range(2):
                if not final and (self._images.full() or behind):
                    # the image thread is behind, or the cycle records are: they come first (a
                    # replay needs every one); the frames wait in the ring, which drops and counts
                    break
                data = self.frames.pop()
                if data is None:
                    break
                n += 1
                if final or self._image_thread is None:
                    self._frame(data)
                else:
                    self._images.put_nowait(data)
            busy = busy or n > 0
            if not final or n == 0 or time.monotonic() > t_end:
                return busy

    def _image_loop(self) -> None:
        while True:
            data = self._images.get()
            try:
                if data is None:
                    return
                self._frame(data)
            except Exception:
                log.exception("recording a frame failed")
            finally:
                self._images.task_done()

    def _cycle(self, rec: np.ndarray) -> None:
        self.n_cycles += 1
        d = self.layout.decode(rec, self._meas_cache)
        self._last_cycle_s = d["now_s"]
        self.goal_px = d["goal_px"]
        m = d["measurement"]
        if m is not None and d["new_measurement"]:
            self.c_T_o = None if m["c_T_o"] is None or not m["valid"] else np.asarray(m["c_T_o"])
        if self.ros2 is not None and m is not None and d["new_measurement"]:
            self.ros2.on_measurement(m)
        rec_on, view = self.recorder.active, self.view
        view_due = view is not None and view.watched and view.cycle_due(d["now_s"])
        if not rec_on and not view_due and not (view is not None and m is not None and d["new_measurement"]):
            return
        t = d["now_s"]
        ts = sc.wall_ns(t, self.epoch)
        out = []
        if rec_on:
            out.append((self.recorder.channels, True))
        if view is not None and view.watched:
            out.append((view.channels, view_due))
        cyc = cmd = timing = meas = None
        for chs, due in out:
            is_view = chs is not self.recorder.channels
            if due:
                if not is_view or view.wants(sc.TOPIC_CYCLE):
                    cyc = cyc or self._cycle_json(d)
                    chs.log_json(sc.TOPIC_CYCLE, cyc, ts)
                if not is_view or view.wants(sc.TOPIC_COMMAND):
                    cmd = cmd or dumps(sc.command_message(d, self.facts.command_space))
                    chs.log_json(sc.TOPIC_COMMAND, cmd, ts)
                if not is_view or view.wants(sc.TOPIC_TIMING):
                    timing = timing or dumps(sc.timing_message(d))
                    chs.log_json(sc.TOPIC_TIMING, timing, ts)
            if m is not None and d["new_measurement"] and (not is_view or view.wants(sc.TOPIC_MEASUREMENT)):
                meas = meas or dumps(dict(m, t_s=t, cycle=d["cycle"]))
                chs.log_json(sc.TOPIC_MEASUREMENT, meas, sc.wall_ns(m["capture_s"], self.epoch))

    def _snapshot_chunk(self, data: bytes) -> None:
        done = self._snapshots.add(data)
        if done is None or not self.recorder.active:
            return
        after_cycle, blob = done
        self.n_snapshots += 1
        # logged at the time of the cycle it follows: in log-time order just after that cycle
        t = self._last_cycle_s if self._last_cycle_s is not None else self.now_s()
        self.recorder.channels.snapshot.log(blob, log_time=sc.wall_ns(t, self.epoch))

    def _cycle_json(self, d: dict) -> bytes:
        """dumps(d), with the measurement's JSON made once per measurement (it is the same
        object for the ~16 cycles between two frames at 500 Hz / 30 fps)."""
        m = d["measurement"]
        if m is None:
            return dumps(d)
        if self._meas_json[0] is not m:
            self._meas_json = (m, dumps(m))
        rest = dumps({k: v for k, v in d.items() if k != "measurement"})
        return rest[:-1] + b',"measurement":' + self._meas_json[1] + b"}"

    def _frame(self, data: bytes) -> None:
        from vsd.record.frames import decode_frame
        from vsd.vision.measurement import decode

        f = decode_frame(data)
        self.n_frames += 1
        if self.ros2 is not None and self.ros2.image_due():
            self.ros2.on_frame(f.image, f.capture_s, self.cfg.record.jpeg_quality)
        rec_on, view = self.recorder.active, self.view
        view_on = (view is not None and (view.wants(sc.TOPIC_IMAGE) or view.wants(sc.TOPIC_ANNOTATIONS))
                   and view.image_due(f.capture_s))
        if not rec_on and not view_on:
            return
        m = decode(f.meas) if f.meas.size else None
        pts = m.points_px if m is not None and m.valid else None
        goal = np.asarray(self.goal_px, float) if self.goal_px is not None else None
        t = f.capture_s
        ts = sc.wall_ns(t, self.epoch)
        label = f"frame {f.seq}" + ("" if pts is not None else "  (target not found)")
        h, w = f.image.shape[:2]
        K = self.cfg.camera.K
        jpeg = None
        if rec_on:
            rc, r = self.recorder.channels, self.cfg.record
            if self.recorder.new_file or t - self._last_calib_t >= CALIBRATION_PERIOD_S:
                self.recorder.new_file = False
                self._last_calib_t = t
                rc.calibration.log(sc.camera_calibration(K, w, h, t, self.epoch), log_time=ts)
            if r.images == "jpeg":
                jpeg = _jpeg(f.image, r.jpeg_quality)
                rc.image.log(sc.compressed_image(jpeg, t, self.epoch), log_time=ts)
            elif r.images == "raw":
                rc.image_raw.log(sc.raw_image(f.image, t, self.epoch), log_time=ts)
            rc.annotations.log(sc.image_annotations(pts, goal, t, self.epoch, label=label), log_time=ts)
        if view_on:
            vc, scale = view.channels, self.cfg.view.image_scale
            img = f.image
            if scale < 1.0:
                import cv2

                img = cv2.resize(img, (max(1, int(round(w * scale))), max(1, int(round(h * scale)))),
                                 interpolation=cv2.INTER_AREA)
                jpeg = None
            if jpeg is None:
                jpeg = _jpeg(img, self.cfg.record.jpeg_quality)
            vh, vw = img.shape[:2]
            vc.calibration.log(sc.camera_calibration(K, vw, vh, t, self.epoch, scale=vw / w), log_time=ts)
            vc.image.log(sc.compressed_image(jpeg, t, self.epoch), log_time=ts)
            vc.annotations.log(sc.image_annotations(pts, goal, t, self.epoch, scale=vw / w, label=label),
                               log_time=ts)

    def close(self) -> None:
        """Stop the thread, record what is still queued, close the file and the server."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self.wanted.set(False)
        with self.lock:
            try:
                if self.recorder.active:
                    self._drain(final=True)
            except Exception:
                log.exception("draining the recorder at close failed")
            if self._image_thread is not None:
                try:
                    self._images.put(None, timeout=2.0)
                except queue.Full:
                    pass  # a daemon thread stuck in an encoder: the file is closed anyway
                self._image_thread.join(timeout=2.0)
            self.recorder.close()
        if self.view is not None:
            self.view.close()
        for c in (self.cycles, self.frames, self.wanted):
            c.close()


def _jpeg(image: np.ndarray, quality: int) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".jpg", image, [int(cv2.IMWRITE_JPEG_QUALITY), int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()
