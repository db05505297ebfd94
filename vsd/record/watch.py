"""A minimal Foxglove WebSocket client (plain ``websockets``, independent of foxglove-sdk):
connect, subscribe to advertised topics, count what arrives.  Used by the live-view test and
by ``vsd bench record`` (a connected viewer as load)."""

from __future__ import annotations

import asyncio
import json
import struct
import time

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]  # the SDK's name, the protocol's original name


async def watch(url: str, seconds: float, topics=None, connect_timeout_s: float = 60.0,
                keep_payloads: bool = True, min_each: int = 0, max_extra_s: float = 0.0) -> tuple[dict, dict, dict]:
    """``(server_info, channels by topic, received)``: received[topic] = [(log_time_ns, payload)]
    (payload b"" when not kept) for ``seconds`` after every wanted topic was advertised (or
    after the first advertisement when ``topics`` is None: every topic).  ``min_each``: past
    those seconds, go on (at most ``max_extra_s`` more) until every wanted topic has received
    that many messages (a starved daemon is waited for, a healthy one watched no longer)."""
    import websockets

    deadline = time.monotonic() + connect_timeout_s
    while True:
        try:
            ws = await websockets.connect(url, subprotocols=SUBPROTOCOLS, max_size=None, open_timeout=2.0)
            break
        except (OSError, asyncio.TimeoutError, websockets.exceptions.InvalidHandshake):
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.3)
    channels: dict[str, dict] = {}
    got: dict[str, list] = {}
    sub_topic: dict[int, str] = {}
    subscribed: set[int] = set()
    server_info: dict = {}
    t_end = None

    def short() -> bool:  # a wanted topic with fewer than min_each messages, within the extra time
        return (min_each > 0 and time.monotonic() < t_end + max_extra_s
                and any(len(got.get(t, ())) < min_each for t in (topics or got)))

    try:
        while t_end is None or time.monotonic() < t_end or short():
            try:
                raw = await asyncio.wait_for(ws.recv(), timeout=1.0)
            except websockets.exceptions.ConnectionClosed:
                break  # the server stopped (the daemon's run ended first): what arrived so far
            except asyncio.TimeoutError:
                if t_end is None and time.monotonic() > deadline + connect_timeout_s:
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
                        if (topics is None or ch["topic"] in topics) and ch["id"] not in subscribed:
                            subscribed.add(ch["id"])
                            sid = len(sub_topic) + 1
                            sub_topic[sid] = ch["topic"]
                            got.setdefault(ch["topic"], [])
                            new.append({"id": sid, "channelId": ch["id"]})
                    if new:
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                    if t_end is None and (topics is None or all(t in channels for t in topics)):
                        t_end = time.monotonic() + seconds
            elif raw and raw[0] == 0x01:  # message data: opcode u8, subscription id u32, log time u64, payload
                sid, log_time = struct.unpack_from("<IQ", raw, 1)
                got[sub_topic[sid]].append((log_time, bytes(raw[13:]) if keep_payloads else b""))
    finally:
        await ws.close()
    return server_info, channels, got


def main(argv: list[str]) -> int:
    """``python -m vsd.record.watch URL SECONDS``: watch every topic, print counts as JSON."""
    url, seconds = argv[0], float(argv[1])
    info, channels, got = asyncio.run(watch(url, seconds, keep_payloads=False))
    print(json.dumps({"server": info.get("name"), "channels": len(channels),
                      "received": {t: len(v) for t, v in got.items()}}), flush=True)
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main(sys.argv[1:]))
