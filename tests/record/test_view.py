"""``vsd run --view``: the Foxglove WebSocket live view (issue 12).  A plain ``websockets``
client (vsd/record/watch.py, no foxglove-sdk) speaks the Foxglove WebSocket protocol:
serverInfo, advertise, subscribe, then binary message data frames."""

from __future__ import annotations

import asyncio
import json

import pytest

from tests.ops.daemon_proc import free_port, get_json
from tests.record.test_record_run import RecordingDaemon
from vsd.record.watch import watch

pytestmark = [pytest.mark.timeout(180), pytest.mark.slow]

WANTED = ("/vsd/command", "/camera/image", "/camera/annotations", "/vsd/cycle", "/tf")


def _watch(url: str, seconds: float) -> tuple[dict, dict]:
    # 4 s, then up to 20 s more until every topic had 3 messages (a starved loaded machine)
    info, channels, got = asyncio.run(watch(url, seconds, topics=WANTED, min_each=3, max_extra_s=20.0))
    assert info.get("op") == "serverInfo"
    return channels, got


def test_live_view_serves_the_channels_with_throttled_images(tmp_path):
    port, view_port = free_port(), free_port()
    dp = RecordingDaemon(tmp_path, [f"zenoh.listen=['tcp/127.0.0.1:{port}']", "view.image_rate_hz=5.0",
                                    "view.image_scale=0.5"],
                         record=None, view=f"127.0.0.1:{view_port}").start()
    s = None
    try:
        s = dp.connect(f"tcp/127.0.0.1:{port}")
        dp.wait_ready(s)  # the control loop cycles (vision and the view start seconds before it)
        channels, got = _watch(f"ws://127.0.0.1:{view_port}", seconds=4.0)
        st = get_json(s, "vsd/sim/status") or {}
    finally:
        if s is not None:
            s.close()
        rc = dp.terminate()
    assert rc == 0, dp.stderr()[-3000:]
    assert set(WANTED) <= set(channels)
    assert channels["/camera/image"]["schemaName"] == "foxglove.CompressedImage"
    assert channels["/vsd/command"]["encoding"] == "json"
    for topic in WANTED:
        assert got[topic], (f"nothing received on {topic}; received {({t: len(v) for t, v in got.items()})}; "
                            f"recorder status {st.get('record')}; timing {st.get('timing', {}).get('cycles')} cycles; "
                            f"daemon stderr: {dp.stderr()[-1500:]}")
    # downscaled by view.image_scale: the JPEG inside the CompressedImage is 320x240
    import cv2
    import numpy as np

    payload = got["/camera/image"][-1][1]
    jpeg = payload[payload.index(b"\xff\xd8\xff"):]
    img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_UNCHANGED)
    assert img is not None and img.shape[:2] == (240, 320)
    cmd = json.loads(got["/vsd/command"][-1][1])
    assert cmd["space"] == "twist" and len(cmd["values"]) == 6
    # images at most 5 per second of capture time (the view's throttle), the camera runs at 30 fps
    stamps = sorted(t for t, _ in got["/camera/image"])
    span_s = (stamps[-1] - stamps[0]) * 1e-9
    assert len(stamps) <= 5.0 * span_s + 2, (len(stamps), span_s)
    # per-cycle topics at most view.cycle_rate_hz (50) although the loop runs at 500 Hz
    cyc = sorted(t for t, _ in got["/vsd/cycle"])
    cyc_span = (cyc[-1] - cyc[0]) * 1e-9
    assert len(cyc) <= 50.0 * cyc_span + 5, (len(cyc), cyc_span)
