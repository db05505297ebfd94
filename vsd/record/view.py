"""The live view: foxglove-sdk's WebSocket server (Foxglove WebSocket protocol) with the
recorder's channels, in the bus process.  Images at most ``image_rate_hz`` (optionally
downscaled by ``image_scale``), per-cycle topics at most ``cycle_rate_hz``; a topic nobody
subscribed to is not encoded at all."""

from __future__ import annotations

import threading

from vsd.record.channels import ChannelSet


class _Subscriptions:
    """foxglove ServerListener: the topics clients subscribed to (count per topic)."""

    def __init__(self):
        self.lock = threading.Lock()
        self.topics: dict[str, int] = {}
        self.subscribes = 0

    def on_subscribe(self, client, channel) -> None:
        with self.lock:
            self.topics[channel.topic] = self.topics.get(channel.topic, 0) + 1
            self.subscribes += 1

    def on_unsubscribe(self, client, channel) -> None:
        with self.lock:
            n = self.topics.get(channel.topic, 0) - 1
            if n > 0:
                self.topics[channel.topic] = n
            else:
                self.topics.pop(channel.topic, None)


class LiveView:
    def __init__(self, vcfg, name: str = "vsd"):
        import foxglove

        self.vcfg = vcfg
        self.ctx = foxglove.Context()
        self.channels = ChannelSet(self.ctx, "jpeg")
        self.subs = _Subscriptions()
        self.server = foxglove.start_server(name=f"vsd {name}", host=vcfg.host, port=vcfg.port, context=self.ctx,
                                            server_listener=self.subs)
        self.port = self.server.port
        self.image_period_s = 1.0 / vcfg.image_rate_hz
        self.cycle_period_s = 1.0 / vcfg.cycle_rate_hz
        self.last_image_s = -1e9
        self.last_cycle_s = -1e9
        self.images_throttled = 0

    def wants(self, topic: str) -> bool:
        return topic in self.subs.topics

    @property
    def watched(self) -> bool:
        return bool(self.subs.topics)

    def image_due(self, t_s: float) -> bool:
        """True when a frame captured at ``t_s`` should go out (rate limit); counts the others."""
        if t_s - self.last_image_s >= self.image_period_s * 0.999:
            self.last_image_s = t_s
            return True
        self.images_throttled += 1
        return False

    def cycle_due(self, t_s: float) -> bool:
        if t_s - self.last_cycle_s >= self.cycle_period_s * 0.999:
            self.last_cycle_s = t_s
            return True
        return False

    def close(self) -> None:
        try:
            self.server.stop()
        finally:
            self.channels.close()
