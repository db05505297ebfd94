"""``vsd run --view``: the Foxglove WebSocket live view (issue 12).  A plain ``websockets``
client speaks the Foxglove WebSocket protocol (subprotocol foxglove.sdk.v1, the SDK's name for it;
foxglove.websocket.v1 offered too): serverInfo,
advertise, subscribe, then binary message data frames."""

from __future__ import annotations

import asyncio
import json
import struct
import time

import pytest

from tests.ops.daemon_proc import free_port
from tests.record.test_record_run import RecordingDaemon

pytestmark = [pytest.mark.timeout(180), pytest.mark.slow]

WANTED = ("/vsd/command", "/camera/image", "/camera/annotations", "/vsd/cycle", "/tf")


async def _watch(url: str, seconds: float, connect_timeout_s: float = 60.0) -> tuple[dict, dict]:
    import websockets

    deadline = time.monotonic() + connect_timeout_s
    while True:
        try:
            ws = await websockets.connect(url, subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"], max_size=None,
                                          open_timeout=2.0)
            break
        except (OSError, asyncio.TimeoutError, websockets.exceptions.InvalidHandshake):
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.3)
    channels: dict[str, dict] = {}
    got: dict[str, list] = {t: [] for t in WANTED}
    sub_topic: dict[int, str] = {}
    server_info = None
    try:
        t_end = None
        while True:
            now = time.monotonic()
            if t_end is not None and now >= t_end:
                break
            try:
                raw = await asyncio.wait_for(ws.recv(), timeout=1.0)
            except asyncio.TimeoutError:
                if t_end is None and now > deadline + 60:
                    break
                continue
            if isinstance(raw, str):
                msg = json.loads(raw)
                if msg.get("op") == "serverInfo":
                    server_info = msg
                elif msg.get("op") == "advertise":
                    new = []
                    for ch in msg["channels"]:
                        channels[ch["topic"]] = ch
                        if ch["topic"] in WANTED and ch["id"] not in {c for c in sub_topic.values()}:
                            sid = len(sub_topic) + 1
                            sub_topic[sid] = ch["topic"]
                            new.append({"id": sid, "channelId": ch["id"]})
                    if new:
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                    if t_end is None and all(t in channels for t in WANTED):
                        t_end = time.monotonic() + seconds
            elif raw and raw[0] == 0x01:  # message data: opcode, subscription id, log time, payload
                sid, log_time = struct.unpack_from("<IQ", raw, 1)
                got[sub_topic[sid]].append((log_time, bytes(raw[13:])))
    finally:
        await ws.close()
    assert server_info is not None
    return channels, got


def test_live_view_serves_the_channels_with_throttled_images(tmp_path):
    port, view_port = free_port(), free_port()
    dp = RecordingDaemon(tmp_path, [f"zenoh.listen=['tcp/127.0.0.1:{port}']", "view.image_rate_hz=5.0"],
                         record=None, view=f"127.0.0.1:{view_port}").start()
    try:
        channels, got = asyncio.run(_watch(f"ws://127.0.0.1:{view_port}", seconds=4.0))
    finally:
        rc = dp.terminate()
    assert rc == 0, dp.stderr()[-3000:]
    assert set(WANTED) <= set(channels)
    assert channels["/camera/image"]["schemaName"] == "foxglove.CompressedImage"
    assert channels["/vsd/command"]["encoding"] == "json"
    for topic in WANTED:
        assert got[topic], f"nothing received on {topic}"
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
