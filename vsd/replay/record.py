"""``vsd replay --record OUT.mcap``: the replayed commands as an MCAP file (foxglove-sdk's
writer), to open beside the recording in Foxglove.

Contents: the ``vsd`` metadata of the recording plus ``replay_of`` (its path) and
``overrides`` (JSON), the ``config`` metadata of the replayed config; ``/vsd/command`` with
the replayed commands (same message as a recording's), and ``/vsd/replay`` with, per cycle,
the recorded and replayed command and their largest difference; with measurements re-made
from raw frames, ``/vsd/replay/measurement`` (JSON: seq, capture_s, valid, points_px) and
``/vsd/replay/annotations`` (foxglove ImageAnnotations stamped at the frame's capture, so
opened together with the recording in Foxglove the replayed tracker's points lie on the recorded
frames).  Log times are the recorded ones (wall clock of the original run).
"""

from __future__ import annotations

import json
import os

import numpy as np

from vsd.record import schema as sc

TOPIC_REPLAY = "/vsd/replay"  # JSON: {t_s, cycle, recorded, replayed, max_abs_difference}
TOPIC_REPLAY_MEASUREMENT = "/vsd/replay/measurement"  # JSON: the re-made measurements
TOPIC_REPLAY_ANNOTATIONS = "/vsd/replay/annotations"  # foxglove.ImageAnnotations: their points


def _replay_schema() -> dict:
    num = {"type": ["number", "null"]}
    arr = {"type": "array", "items": num}
    return {"type": "object", "title": "vsd.replay",
            "properties": {"t_s": num, "cycle": {"type": "integer"}, "recorded": arr, "replayed": arr,
                           "max_abs_difference": num}}


def write_replay(rec, res, path: str) -> None:
    """Write ``res`` (vsd.replay.engine.ReplayResult of recording ``rec``) to ``path`` (must not
    exist: OSError)."""
    import foxglove

    if os.path.exists(path):
        raise FileExistsError(f"{path} exists")
    ctx = foxglove.Context()
    cmd_ch = foxglove.Channel(sc.TOPIC_COMMAND, schema=sc.json_schema(sc.TOPIC_COMMAND), context=ctx)
    rep_ch = foxglove.Channel(TOPIC_REPLAY, schema=_replay_schema(), context=ctx)
    meas_ch = ann_ch = None
    if res.remade:
        from foxglove.channels import ImageAnnotationsChannel

        meas_ch = foxglove.Channel(TOPIC_REPLAY_MEASUREMENT, schema={"type": "object", "title": "vsd.replay.measurement"},
                                   context=ctx)
        ann_ch = ImageAnnotationsChannel(TOPIC_REPLAY_ANNOTATIONS, context=ctx)
    w = foxglove.open_mcap(path, context=ctx)
    try:
        md = dict(rec.vsd, replay_of=os.path.abspath(rec.path), overrides=json.dumps(res.overrides))
        w.write_metadata(sc.METADATA_VSD, {k: str(v) for k, v in md.items()})
        w.write_metadata(sc.METADATA_CONFIG, {"raw_json": json.dumps(res.config_raw, default=str),
                                              "source": rec.config_source})
        for k, (cycle, t_s) in enumerate(zip(res.cycles, res.t_s)):
            log_ns = sc.wall_ns(t_s, rec.epoch_t0_ns)
            rep, recd = res.replayed[k], res.recorded[k]
            cmd_ch.log(json.dumps(sc.clean({"t_s": t_s, "cycle": cycle, "space": res.command_space,
                                            "values": rep, "mode": res.replayed_mode[k]})).encode(),
                       log_time=log_ns)
            diff = float(np.max(np.abs(np.asarray(rep) - np.asarray(recd)))) if rep else 0.0
            rep_ch.log(json.dumps(sc.clean({"t_s": t_s, "cycle": cycle, "recorded": recd, "replayed": rep,
                                            "max_abs_difference": diff})).encode(), log_time=log_ns)
        for seq, capture_s, valid, pts in res.remade:
            log_ns = sc.wall_ns(capture_s, rec.epoch_t0_ns)
            meas_ch.log(json.dumps(sc.clean({"seq": seq, "capture_s": capture_s, "valid": valid,
                                             "points_px": pts, "tracker": res.tracker})).encode(), log_time=log_ns)
            ann_ch.log(sc.image_annotations(None if pts is None else np.asarray(pts), None, capture_s,
                                            rec.epoch_t0_ns, label=f"replayed {res.tracker}"), log_time=log_ns)
    finally:
        w.close()
        for ch in (cmd_ch, rep_ch, meas_ch, ann_ch):
            if ch is not None:
                ch.close()
