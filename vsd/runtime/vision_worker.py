"""Acquisition + processing, in a spawned process (default) or in threads of the daemon.

Acquisition thread: ``camera.read()`` in a loop; each frame (already stamped and numbered by
the driver) goes into a latest-wins slot, overwritten frames are counted as dropped.
Processing loop: takes the newest frame, runs the Processor, writes the encoded Measurement
into the shared-memory measurement slot.  The simulated camera gets the robot pose from the
shared-memory pose slot the control thread writes.

Why a process: Python-heavy vision glue holds the GIL and delays the control thread's
wake-ups (DESIGN.md measurements: p99 94 -> 15 us, missed 0.14 % -> 0.01 %).
"""

from __future__ import annotations

import os
import threading
import time
import traceback

import numpy as np

from vsd.errors import Timeout, VsdError
from vsd.runtime.clock import MonotonicClock
from vsd.runtime.slots import LatestSlot, SharedArraySlot
from vsd.vision.measurement import encode, record_size

POSE_RECORD = 18  # [stamp_s since t0, b_T_e (16), control loop start s since t0 (-1: not yet)]


def make_pose_source(pose_slot: SharedArraySlot):
    """A pose source for simulated cameras: (stamp_s, b_T_e) from the control thread, or None."""

    def source():
        _, rec = pose_slot.read()
        if rec[0] == 0.0 and not rec[1:17].any():
            return None
        return rec[0], rec[1:17].reshape(4, 4).copy()

    return source


def make_servo_clock(pose_slot: SharedArraySlot):
    """Seconds since the control loop started (None before), for simulated-world events."""

    def source():
        _, rec = pose_slot.read()
        return None if rec[17] < 0 else rec[17]

    return source


class VisionPipeline:
    """Runs until ``stop_event`` is set.  ``status`` (dict) is updated for diagnostics."""

    def __init__(self, cfg, t0_ns: int, meas_slot: SharedArraySlot, pose_slot: SharedArraySlot,
                 stop_event, error_slot=None, frames_out=None):
        """``frames_out``: a vsd.record.frames.FrameOffer (recording/live view), or None."""
        from vsd.registry import DriverContext, camera_driver_class
        from vsd.vision.processing import Processor

        self.cfg = cfg
        self.stop_event = stop_event
        self.meas_slot = meas_slot
        self.error_slot = error_slot
        clock = MonotonicClock()
        ctx = DriverContext(section="camera.options", clock_ns=clock.now_ns, config=cfg,
                            pose_source=make_pose_source(pose_slot),
                            extras={"clock": clock, "t0_ns": t0_ns,
                                    "control_start_s": make_servo_clock(pose_slot)})
        self.camera = camera_driver_class(cfg.camera.driver).from_config(cfg.camera.options, ctx)
        self.processor = Processor(cfg, self.camera.info, t0_ns)
        self.frames = LatestSlot()
        self.n_points = cfg.target.points.shape[0]
        self.read_failures = 0
        self.watch_parent = False  # set in the vision process
        self._record = np.zeros(record_size(self.n_points))
        self.frames_out = frames_out

    def _acquire(self) -> None:
        period = 1.0 / self.cfg.camera.fps
        while not self.stop_event.is_set():
            try:
                frame = self.camera.read(timeout_s=max(0.5, 5 * period))
            except Timeout:
                self.read_failures += 1
                time.sleep(0.01)
                continue
            except Exception:
                self.read_failures += 1
                if self.read_failures % 100 == 1:
                    traceback.print_exc()
                time.sleep(0.05)
                continue
            self.frames.put(frame)

    def open(self) -> None:
        """Open the camera (raises: a missing device fails the daemon's start, exit 1)."""
        self.camera.open()
        self._opened = True

    def run(self) -> None:
        if not getattr(self, "_opened", False):
            self.open()
        acq = threading.Thread(target=self._acquire, name="vsd-acquisition", daemon=True)
        acq.start()
        first_seq = None
        processed = 0
        parent = os.getppid()
        try:
            while not self.stop_event.is_set():
                frame = self.frames.take(timeout_s=0.1)
                if self.watch_parent and os.getppid() != parent:
                    break  # the daemon died without stopping us
                if frame is None:
                    continue
                if first_seq is None:
                    first_seq = frame.seq
                processed += 1
                # Every frame the camera produced since the first one and that we did not process
                # was dropped: by the driver (sequence gaps) or overwritten in the latest slot.
                produced = frame.seq - first_seq + 1
                m = self.processor.process(frame, frames=produced, dropped=produced - processed)
                self.meas_slot.write(encode(m, self.n_points, self._record))
                if self.frames_out is not None:  # to the recorder: dropped when it is behind
                    self.frames_out.offer(frame.image, frame.seq, m.capture_s, self._record)
        finally:
            self.stop_event.set()
            acq.join(timeout=2.0)
            self.camera.close()


def _die_with_parent() -> None:
    """A SIGKILLed daemon must not leave its vision process running: ask the kernel for SIGTERM
    when the parent dies (Linux PR_SET_PDEATHSIG), and the processing loop also watches the
    parent pid (see VisionPipeline.run) where prctl is unavailable."""
    try:
        import ctypes
        import ctypes.util
        import signal

        libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
        libc.prctl(1, int(signal.SIGTERM), 0, 0, 0)  # PR_SET_PDEATHSIG = 1
    except Exception:
        pass


def vision_process_main(raw_config: dict, source: str, t0_ns: int, meas_name: str, meas_n: int,
                        pose_name: str, stop_name: str, ready_event, error_queue, frames=None) -> None:
    """Entry point of the spawned vision process.  ``stop_name``: the daemon's stop flag
    (:class:`vsd.runtime.channels.ShmFlag`, shared memory: setting it never waits on a lock).
    ``frames``: (ring name, capacity, record bytes, wanted-flag name) of the frame ring to the
    recorder (vsd/record/frames.py), or None."""
    _die_with_parent()
    import cv2

    cv2.setNumThreads(1)  # OpenCV's pool only slows small images next to a FIFO control loop
    from vsd.config import parse_config

    from vsd.runtime.channels import ShmFlag

    meas = pose = stop_event = frames_ring = frames_wanted = None
    try:
        stop_event = ShmFlag(name=stop_name)
        cfg = parse_config(raw_config, source)
        meas = SharedArraySlot(meas_n, name=meas_name)
        pose = SharedArraySlot(POSE_RECORD, name=pose_name)
        frames_out = None
        if frames is not None:
            from vsd.record.frames import FrameOffer
            from vsd.record.switch import ShmSwitch
            from vsd.runtime.channels import ShmRing

            frames_ring = ShmRing(frames[1], frames[2], name=frames[0])
            frames_wanted = ShmSwitch(name=frames[3])
            frames_out = FrameOffer(frames_ring, frames_wanted)
        pipeline = VisionPipeline(cfg, t0_ns, meas, pose, stop_event, frames_out=frames_out)
        pipeline.watch_parent = True
        pipeline.open()
        ready_event.set()
        pipeline.run()
    except BaseException as exc:  # report to the parent, which decides
        from vsd.errors import ConfigError as _ConfigError

        text = str(exc) if isinstance(exc, VsdError) else f"{type(exc).__name__}: {exc}"
        # A config error travels as (key, problem) so the parent re-raises the same ConfigError.
        detail = (exc.key, exc.problem) if isinstance(exc, _ConfigError) else None
        try:
            error_queue.put((detail, f"vision process: {text}"))
            error_queue.close()
            error_queue.join_thread()  # flushed into the pipe before the parent looks
        except Exception:
            pass
        ready_event.set()
    finally:
        for slot in (meas, pose, stop_event, frames_ring, frames_wanted):
            if slot is not None:
                slot.close()
