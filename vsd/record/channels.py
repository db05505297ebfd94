"""The foxglove channels of one sink (the MCAP recorder or the live view): one
``foxglove.Context`` each, every topic of vsd.record.schema declared on it."""

from __future__ import annotations

from vsd.record import schema as sc


class ChannelSet:
    """Typed channels for the foxglove topics, JSON channels for the vsd topics, on ``ctx``."""

    def __init__(self, ctx, images: str = "jpeg", snapshots: bool = False):
        import foxglove
        from foxglove.channels import (CameraCalibrationChannel, CompressedImageChannel, FrameTransformsChannel,
                                       ImageAnnotationsChannel, LogChannel, RawImageChannel)

        self.ctx = ctx
        self.image = CompressedImageChannel(sc.TOPIC_IMAGE, context=ctx) if images == "jpeg" else None
        self.image_raw = RawImageChannel(sc.TOPIC_IMAGE_RAW, context=ctx) if images == "raw" else None
        self.calibration = CameraCalibrationChannel(sc.TOPIC_CALIBRATION, context=ctx)
        self.annotations = ImageAnnotationsChannel(sc.TOPIC_ANNOTATIONS, context=ctx)
        self.tf = FrameTransformsChannel(sc.TOPIC_TF, context=ctx)
        self.log = LogChannel(sc.TOPIC_LOG, context=ctx)
        self.json = {t: foxglove.Channel(t, schema=sc.json_schema(t), context=ctx) for t in sc.JSON_TOPICS}
        # the recorder only: the controller's state a replay starts from (vsd/record/snapshot.py)
        self.snapshot = None
        if snapshots:
            from vsd.record import snapshot

            self.snapshot = foxglove.Channel(snapshot.TOPIC, message_encoding=snapshot.ENCODING, context=ctx,
                                             schema=foxglove.Schema(name=snapshot.SCHEMA, encoding=snapshot.ENCODING,
                                                                    data=b""))

    def log_json(self, topic: str, text: bytes, log_time_ns: int) -> None:
        self.json[topic].log(text, log_time=log_time_ns)

    def close(self) -> None:
        for ch in (self.image, self.image_raw, self.calibration, self.annotations, self.tf, self.log,
                   self.snapshot, *self.json.values()):
            if ch is not None:
                try:
                    ch.close()
                except Exception:
                    pass
