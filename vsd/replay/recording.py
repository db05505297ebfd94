"""Reading a ``vsd run --record`` MCAP file for replay, with the independent ``mcap`` reader.

What a replay needs (topics and fields: :mod:`vsd.record.schema`):

* the ``vsd`` metadata (layout sizes, ``epoch_t0_ns``, the robot's info, the kernels the step
  ran on) and the ``config`` metadata (the effective config, ``raw_json``);
* the per-cycle records (``/vsd/cycle``, JSON with exact floats), in cycle order;
* the raw frames (``/camera/image_raw``, foxglove.RawImage, when recorded), matched to a
  measurement by their timestamp: the capture stamp.

Cycles and frames are streamed (a long recording is not held in memory): :func:`open_recording`
reads the metadata and checks the file, :meth:`Recording.cycles` yields the cycle records and
:class:`FrameSource` finds frames by capture stamp, reading ahead in log-time order.

A file that is not MCAP, is damaged, or lacks what a replay needs raises
:class:`RecordingError` with one line saying what is wrong.  A file whose summary is missing
(the recorder was killed: the file was not closed) is refused unless ``allow_truncated``: then
the readable part is replayed.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import numpy as np

from vsd.record import schema as sc


class RecordingError(Exception):
    """The file cannot be replayed: the message is one line naming the file and the problem."""


@dataclass
class Recording:
    """An opened recording.  ``vsd``: the ``vsd`` metadata (strings); ``config_raw``: the
    effective config as a dict (``parse_config`` input); ``config_source``; ``epoch_t0_ns``;
    ``images``: "raw", "jpeg" or "none"; ``truncated``: the file has no summary (killed)."""

    path: str
    vsd: dict
    config_raw: dict
    config_source: str
    epoch_t0_ns: int
    images: str
    truncated: bool
    topics: set = field(default_factory=set)
    allow_truncated: bool = False
    continued: list = field(default_factory=list)  # the next files of a rotated recording (--follow)

    def meta_json(self, key: str, default=None):
        """A JSON-valued entry of the ``vsd`` metadata (None/default when absent)."""
        text = self.vsd.get(key)
        if text is None:
            return default
        try:
            return json.loads(text)
        except ValueError as exc:
            raise RecordingError(f"{self.path}: metadata vsd.{key} is not JSON: {exc}") from None

    @property
    def has_raw_frames(self) -> bool:
        return sc.TOPIC_IMAGE_RAW in self.topics

    def messages(self, topics, with_schema: bool = False):
        """(topic, log_time_ns, data bytes[, schema]) in log-time order, this file then the
        files it continues into (``continued``); a damaged tail raises RecordingError, or ends
        the iteration in a truncated file read with allow_truncated."""
        yield from self._file_messages(topics, with_schema)
        for part in self.continued:
            yield from part._file_messages(topics, with_schema)

    @property
    def any_truncated(self) -> bool:
        return self.truncated or any(p.truncated for p in self.continued)

    @property
    def paths(self) -> list[str]:
        return [self.path] + [p.path for p in self.continued]

    def _file_messages(self, topics, with_schema: bool):
        try:
            f = open(self.path, "rb")
        except OSError as exc:
            raise RecordingError(f"{self.path}: {exc.strerror or exc}") from None
        with f:
            from mcap.reader import NonSeekingReader, make_reader

            try:
                reader = NonSeekingReader(f) if self.truncated else make_reader(f)
                # a file without summary is read linearly: in write order (sorting by log time
                # would read to the damaged end before yielding anything)
                for schema, channel, msg in reader.iter_messages(topics=list(topics),
                                                                 log_time_order=not self.truncated):
                    if with_schema:
                        yield channel.topic, msg.log_time, msg.data, schema
                    else:
                        yield channel.topic, msg.log_time, msg.data
            except RecordingError:
                raise
            except Exception as exc:  # noqa: BLE001 (the mcap reader's errors are many kinds)
                if self.truncated and self.allow_truncated:
                    return  # the readable part ends here
                raise RecordingError(f"{self.path}: damaged MCAP data ({_describe(exc)})") from None

    def cycles(self):
        """The per-cycle records (dicts as :meth:`vsd.record.schema.CycleLayout.decode` makes
        them), in log-time order."""
        for _topic, _t, data in self.messages([sc.TOPIC_CYCLE]):
            yield _json(self.path, sc.TOPIC_CYCLE, data)


def _describe(exc: BaseException) -> str:
    text = str(exc).splitlines()[0] if str(exc) else ""
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _json(path: str, topic: str, data: bytes) -> dict:
    try:
        out = json.loads(data)
    except ValueError as exc:
        raise RecordingError(f"{path}: a {topic} message is not JSON: {exc}") from None
    if not isinstance(out, dict):
        raise RecordingError(f"{path}: a {topic} message is not a JSON object")
    return out


def open_recording(path: str, allow_truncated: bool = False, follow: bool = False) -> Recording:
    """Read the metadata and the summary of ``path`` (RecordingError when it cannot be replayed).
    ``follow``: continue into the files the recorder rotated to (``stem.1.mcap``, ``stem.2.mcap``
    ... after ``stem.mcap``, or the next numbers after ``stem.N.mcap``) while they exist and
    belong to the same run (same time origin and config); only the last may be truncated."""
    rec = _open_one(path, allow_truncated)
    if follow:
        base, index = _rotation_base(path)
        from vsd.record.recorder import numbered

        while True:
            index += 1
            nxt = numbered(base, index)
            if not os.path.isfile(nxt):
                break
            last = rec.continued[-1] if rec.continued else rec
            if last.truncated:
                raise RecordingError(f"{last.path}: truncated, yet the recording continues in {nxt}")
            part = _open_one(nxt, allow_truncated)
            if part.epoch_t0_ns != rec.epoch_t0_ns or part.config_raw != rec.config_raw:
                break  # another run's files under the same name
            rec.continued.append(part)
    if not any(sc.TOPIC_CYCLE in r.topics for r in [rec, *rec.continued]):
        more = "" if follow else " (a rotated recording: --follow continues into FILE.1.mcap ...)"
        raise RecordingError(f"{path}: no {sc.TOPIC_CYCLE} channel: nothing to replay{more}")
    return rec


def _rotation_base(path: str) -> tuple[str, int]:
    """(the first file's path, this file's index): run.mcap -> (run.mcap, 0), run.2.mcap -> (run.mcap, 2)."""
    stem = path[:-len(".mcap")] if path.endswith(".mcap") else path
    head, dot, tail = stem.rpartition(".")
    if dot and tail.isdigit() and head:
        return head + ".mcap", int(tail)
    return path, 0


def _open_one(path: str, allow_truncated: bool) -> Recording:
    from mcap.reader import make_reader

    if not os.path.isfile(path):
        raise RecordingError(f"{path}: no such file")
    try:
        with open(path, "rb") as f:
            head = f.read(8)
            if head[:5] != b"\x89MCAP":
                raise RecordingError(f"{path}: not an MCAP file (bad magic)")
            f.seek(0)
            reader = make_reader(f)
            summary = _summary(reader)
            truncated = summary is None
            if truncated and not allow_truncated:
                raise RecordingError(f"{path}: truncated (no MCAP summary: the recording was not closed, "
                                     f"e.g. the recorder was killed); --allow-truncated replays the readable part")
            f.seek(0)
            metadata = _metadata(make_reader(f), truncated)
            topics = ({c.topic for c in summary.channels.values()} if summary is not None
                      else _topics_linear(path))
    except RecordingError:
        raise
    except OSError as exc:
        raise RecordingError(f"{path}: {exc.strerror or exc}") from None
    except Exception as exc:  # noqa: BLE001
        raise RecordingError(f"{path}: damaged MCAP file ({_describe(exc)})") from None
    if sc.METADATA_VSD not in metadata:
        raise RecordingError(f"{path}: no 'vsd' metadata record: not a vsd recording")
    if sc.METADATA_CONFIG not in metadata:
        raise RecordingError(f"{path}: no 'config' metadata record: the config cannot be rebuilt")
    vsd_md, cfg_md = metadata[sc.METADATA_VSD], metadata[sc.METADATA_CONFIG]
    version = vsd_md.get("schema_version")
    if version != str(sc.SCHEMA_VERSION):
        raise RecordingError(f"{path}: schema_version {version!r}, this vsd reads {sc.SCHEMA_VERSION}")
    try:
        config_raw = json.loads(cfg_md["raw_json"])
        epoch_t0_ns = int(vsd_md["epoch_t0_ns"])
    except (KeyError, ValueError) as exc:
        raise RecordingError(f"{path}: metadata incomplete or malformed ({_describe(exc)})") from None
    if not isinstance(config_raw, dict):
        raise RecordingError(f"{path}: metadata config.raw_json is not a JSON object")
    if vsd_md.get("recorder") == "vsd sim":
        raise RecordingError(f"{path}: recorded by vsd sim (an offline run, no control cycles): vsd replay "
                             f"replays vsd run recordings")
    return Recording(path=path, vsd=vsd_md, config_raw=config_raw,
                     config_source=cfg_md.get("source", path), epoch_t0_ns=epoch_t0_ns,
                     images=vsd_md.get("images", "none"), truncated=truncated, topics=topics,
                     allow_truncated=allow_truncated)


def _summary(reader):
    try:
        return reader.get_summary()
    except Exception:  # noqa: BLE001 - a damaged footer or summary section reads as missing
        return None


def _metadata(reader, truncated: bool) -> dict:
    out = {}
    try:
        for m in reader.iter_metadata():
            out[m.name] = dict(m.metadata)
    except Exception:  # noqa: BLE001
        if not truncated:
            raise
    if not out and truncated:
        out = _metadata_linear(reader)
    return out


def _metadata_linear(reader) -> dict:
    """Metadata records of a file without a summary (read linearly until the damage)."""
    from mcap.records import Metadata
    from mcap.stream_reader import StreamReader

    out = {}
    try:
        reader._stream.seek(0)
        for rec in StreamReader(reader._stream, skip_magic=False).records:
            if isinstance(rec, Metadata):
                out[rec.name] = dict(rec.metadata)
    except Exception:  # noqa: BLE001 - the truncation point
        pass
    return out


def _topics_linear(path: str) -> set:
    from mcap.records import Channel
    from mcap.stream_reader import StreamReader

    topics = set()
    try:
        with open(path, "rb") as f:
            for rec in StreamReader(f, skip_magic=False, emit_chunks=False).records:
                if isinstance(rec, Channel):
                    topics.add(rec.topic)
    except Exception:  # noqa: BLE001 - the truncation point
        pass
    return topics


class FrameSource:
    """Raw frames of a recording looked up by capture stamp (ns since the epoch), read ahead in
    log-time order and forgotten once older than the stamp asked for (stamps asked for never
    decrease: measurements are used in capture order).  A frame may be logged after newer ones
    (the log order is the order frames reached the recorder): the search reads up to
    ``lookahead_s`` past the stamp before it calls the frame missing."""

    def __init__(self, rec: Recording, lookahead_s: float = 2.0):
        self.rec = rec
        self._it = rec.messages([sc.TOPIC_IMAGE_RAW], with_schema=True)
        self._buf: list = []  # (stamp_ns, decoded RawImage), newer than the last stamp asked for
        self._decode = None
        self.lookahead_ns = int(lookahead_s * 1e9)

    def _next(self):
        try:
            _topic, _t, data, schema = next(self._it)
        except StopIteration:
            return None
        if self._decode is None:
            self._decode = _raw_decoder(self.rec.path, schema)
        try:
            msg = self._decode(data)
        except Exception as exc:  # noqa: BLE001
            raise RecordingError(f"{self.rec.path}: a raw frame does not decode ({_describe(exc)})") from None
        return _stamp_ns(msg), msg

    def get(self, stamp_ns: int) -> np.ndarray | None:
        """The image whose timestamp is ``stamp_ns`` ((H,W) or (H,W,3) uint8), or None when the
        recording has no such frame (the recorder dropped it)."""
        self._buf = [(ts, m) for ts, m in self._buf if ts >= stamp_ns]
        for ts, m in self._buf:
            if ts == stamp_ns:
                return _image(self.rec.path, m)
        while True:
            item = self._next()
            if item is None:
                return None
            ts, m = item
            if ts == stamp_ns:
                return _image(self.rec.path, m)
            if ts > stamp_ns:
                self._buf.append(item)
                if ts - stamp_ns > self.lookahead_ns:
                    return None


def _raw_decoder(path: str, schema):
    """bytes -> foxglove.RawImage message, from the protobuf schema stored in the file."""
    if schema is None or schema.encoding != "protobuf":
        raise RecordingError(f"{path}: {sc.TOPIC_IMAGE_RAW} is not protobuf foxglove.RawImage")
    from mcap_protobuf.decoder import DecoderFactory

    dec = DecoderFactory().decoder_for("protobuf", schema)
    if dec is None:
        raise RecordingError(f"{path}: no decoder for the {sc.TOPIC_IMAGE_RAW} schema {schema.name!r}")
    return dec


def _stamp_ns(msg) -> int:
    return int(msg.timestamp.seconds) * 1_000_000_000 + int(msg.timestamp.nanos)


def _image(path: str, msg) -> np.ndarray:
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    ch = {"mono8": 1, "bgr8": 3, "rgb8": 3}.get(msg.encoding)
    if ch is None:
        raise RecordingError(f"{path}: raw frame encoding {msg.encoding!r} (replay reads mono8, bgr8, rgb8)")
    data = np.frombuffer(msg.data, np.uint8)
    if step < w * ch or data.size < step * h:
        raise RecordingError(f"{path}: a raw frame is shorter than {w}x{h}x{ch}")
    img = data[:step * h].reshape(h, step)[:, :w * ch]
    img = img.reshape(h, w) if ch == 1 else img.reshape(h, w, ch)
    if msg.encoding == "rgb8":
        img = img[:, :, ::-1]
    return np.ascontiguousarray(img)
