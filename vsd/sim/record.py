"""``vsd sim --record FILE.mcap``: an offline run written on the channels of a ``vsd run``
recording (vsd.record.schema, foxglove-sdk's MCAP writer), so it opens in Foxglove the same way.

Time: iteration k is at ``t = k dt`` seconds (the simulated time), stamped from the wall clock
of the start (``epoch_t0_ns`` in the ``vsd`` metadata).  Frames: the world ``w`` is ``base``,
the camera is both ``tool`` and ``camera`` (identity hand-eye: the offline loop moves the
camera itself), the target frame o is the world (``target``), ``goal_camera`` the desired pose.

Per iteration: ``/camera/image`` (JPEG) or ``/camera/image_raw`` with ``--render`` (the
rendered frame the tracker saw; ``images="raw"`` keeps it lossless), for the ideal camera a
plain grey canvas labelled "ideal camera" carrying the annotations; ``/camera/annotations``
(measured and goal points), ``/camera/calibration`` (first frame, then once a simulated
second), ``/vsd/measurement``, ``/tf``, ``/vsd/command`` (the camera twist, camera frame),
``/vsd/state``; a start and a stop event on ``/vsd/events`` and ``/vsd/log``.  Not written:
``/vsd/cycle`` and ``/vsd/timing`` (an offline iteration is not a control cycle of the daemon:
``vsd replay`` replays ``vsd run`` recordings and refuses these files, see ``recorder`` in the
metadata).
"""

from __future__ import annotations

import json
import os
import time

import numpy as np

from vsd.record import schema as sc
from vsd.telemetry import codec

RECORDER = "vsd sim"  # the ``recorder`` entry of the vsd metadata
CANVAS_GREY = 96


def _dumps(obj) -> bytes:
    return codec.dumps(obj).encode()


def _jpeg(image: np.ndarray, quality: int = 85) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".jpg", image, [int(cv2.IMWRITE_JPEG_QUALITY), int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


class RecordingMeasurer:
    """Wraps a Measurer (IdealCamera, RenderedCamera, TrackedCamera): each measurement, with
    the rendered frame when there is one, is kept for :func:`write_sim_recording`.  Frames are
    encoded as they come (JPEG, or kept raw) so a long run does not hold raw images twice."""

    def __init__(self, inner, images: str = "jpeg"):
        self.inner = inner
        self.images = images
        self.samples: list[dict] = []  # per measured iteration: iteration, uv, Z, c_T_o, image

    def __getattr__(self, name):  # frames, last_image, max_point_error_px... of the wrapped one
        return getattr(self.inner, name)

    def measure(self, w_T_c, iteration: int):
        m = self.inner.measure(w_T_c, iteration)
        kept = getattr(getattr(self.inner, "frames", None), "newest", None)
        image = None
        if kept is not None and kept.iteration == iteration:
            image = kept.image if self.images == "raw" else (_jpeg(kept.image) if self.images == "jpeg" else None)
        self.samples.append({"iteration": iteration, "valid": m is not None,
                             "uv": None if m is None else np.asarray(m.uv, float).copy(),
                             "Z": None if m is None else np.asarray(m.Z, float).copy(),
                             "c_T_o": None if m is None or m.c_T_o is None else np.asarray(m.c_T_o, float).copy(),
                             "image": image})
        return m


def sim_metadata(case, result, images: str, epoch_t0_ns: int, rendered: bool) -> dict:
    """The ``vsd`` and ``config`` metadata records (strings) of an offline run."""
    import vsd

    vsd_md = {"schema_version": str(sc.SCHEMA_VERSION), "epoch_t0_ns": str(epoch_t0_ns),
              "recorder": RECORDER, "command_space": "camera_twist", "n_axes": "6",
              "n_points": str(case.points_w.shape[0]), "images": images, "name": f"sim:{case.name}",
              "law": result.law, "rate_hz": repr(1.0 / result.dt), "rendered": "1" if rendered else "0",
              "vsd_version": getattr(vsd, "__version__", "?")}
    case_doc = {"name": case.name, "width": case.width, "height": case.height, "K": case.K,
                "points_w": case.points_w, "w_T_c0": case.w_T_c0, "w_T_cd": case.w_T_cd,
                "desired_uv": case.desired_uv, "gain": result.gain, "dt_s": result.dt,
                "max_iterations": result.max_iterations, "delay_iterations": result.delay_iterations}
    return {sc.METADATA_VSD: vsd_md,
            sc.METADATA_CONFIG: {"raw_json": json.dumps(sc.clean(case_doc)), "source": f"vsd sim case {case.name}"}}


def write_sim_recording(path: str, case, result, measurer: RecordingMeasurer, images: str = "jpeg",
                        epoch_t0_ns: int | None = None) -> None:
    """Write the run ``result`` (vsd.sim.closed_loop.SimResult of ``case``) measured through
    ``measurer`` to ``path`` (must not exist: FileExistsError)."""
    import foxglove
    from foxglove.mcap import MCAPWriteOptions

    from vsd.geometry.se3 import inv
    from vsd.record.channels import ChannelSet

    if os.path.exists(path):
        raise FileExistsError(f"{path} exists")
    epoch = time.time_ns() if epoch_t0_ns is None else int(epoch_t0_ns)
    rendered = any(s["image"] is not None for s in measurer.samples)
    canvas = images != "none" and not rendered
    ctx = foxglove.Context()
    ch = ChannelSet(ctx, "raw" if (images == "raw" and rendered) else ("jpeg" if images != "none" else "none"))
    w = foxglove.open_mcap(path, context=ctx, writer_options=MCAPWriteOptions(compression_threads=0))
    try:
        for name, md in sim_metadata(case, result, images, epoch, rendered).items():
            w.write_metadata(name, md)
        dt, K = result.dt, case.K
        goal_px = np.asarray(case.desired_uv, float)
        cd_T_o = inv(np.asarray(case.w_T_cd, float))  # the goal camera's view of the target (o = w)
        grey = _jpeg(np.full((case.height, case.width), CANVAS_GREY, np.uint8)) if canvas else None

        def event(t_s: float, ev: dict) -> None:
            ev = dict(ev, t_s=t_s, source="sim")
            ch.log_json(sc.TOPIC_EVENTS, _dumps(ev), sc.wall_ns(t_s, epoch))
            ch.log.log(sc.log_message(ev, epoch, name="vsd-sim"), log_time=sc.wall_ns(t_s, epoch))

        event(0.0, {"event": "mode", "mode": "servoing", "previous": None, "law": result.law, "case": case.name})
        last_calib = -np.inf
        for s in measurer.samples:
            k = s["iteration"]
            t = k * dt
            ts = sc.wall_ns(t, epoch)
            if t - last_calib >= 1.0:
                last_calib = t
                ch.calibration.log(sc.camera_calibration(K, case.width, case.height, t, epoch), log_time=ts)
            img = s["image"]
            if img is not None and ch.image_raw is not None:
                ch.image_raw.log(sc.raw_image(img, t, epoch), log_time=ts)
            elif img is not None and ch.image is not None:
                ch.image.log(sc.compressed_image(img, t, epoch), log_time=ts)
            elif grey is not None and ch.image is not None:
                ch.image.log(sc.compressed_image(grey, t, epoch), log_time=ts)
            label = f"iteration {k}, t = {t:.2f} s" + ("" if s["valid"] else "  (target lost)")
            if canvas:
                label += "  (ideal camera: no image)"
            ch.annotations.log(sc.image_annotations(s["uv"], goal_px, t, epoch, label=label), log_time=ts)
            if s["valid"]:
                meas = {"seq": k, "valid": True, "capture_s": t, "done_s": t, "points_px": s["uv"], "Z": s["Z"],
                        "c_T_o": s["c_T_o"], "t_s": t}
                ch.log_json(sc.TOPIC_MEASUREMENT, _dumps(meas), ts)
        n = len(result.camera_positions)
        for k in range(n):
            t = k * dt
            ts = sc.wall_ns(t, epoch)
            w_T_c = np.eye(4)
            w_T_c[:3, :3] = np.asarray(result.camera_axes[k], float)
            w_T_c[:3, 3] = result.camera_positions[k]
            ch.tf.log(sc.frame_transforms(t, epoch, w_T_c, np.eye(4), inv(w_T_c), cd_T_o), log_time=ts)
            err = result.feature_error_px[k]
            if k < result.iterations:
                mode = "servoing"
                cmd = result.command[k]
                ch.log_json(sc.TOPIC_COMMAND, _dumps({"t_s": t, "cycle": k, "space": "camera_twist",
                                                      "values": cmd, "wrote": True, "mode": mode}), ts)
                state = {"t_s": t, "cycle": k, "mode": mode, "law": result.law, "feature_error_px": err,
                         "command": cmd, "gain": result.gain_used[k], "rank": result.rank[k],
                         "b_T_e": w_T_c.reshape(-1).tolist()}
            else:
                mode = "converged" if result.converged else result.stop_reason
                state = {"t_s": t, "cycle": k, "mode": mode, "law": result.law, "feature_error_px": err,
                         "command": [0.0] * 6, "b_T_e": w_T_c.reshape(-1).tolist()}
            ch.log_json(sc.TOPIC_STATE, _dumps(state), ts)
        t_end = (n - 1) * dt
        event(t_end, {"event": "run_ended" if not result.converged else "mode",
                      "mode": "converged" if result.converged else result.stop_reason,
                      "reason": result.message or result.stop_reason, "iterations": result.iterations})
    finally:
        w.close()
        ch.close()
