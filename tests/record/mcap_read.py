"""Reading recordings back with the independent ``mcap`` reader (not foxglove-sdk): the foxglove
messages decoded from the protobuf schemas stored in the file, the vsd topics as JSON."""

from __future__ import annotations

import json
from collections import defaultdict

from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader
from mcap_protobuf.decoder import DecoderFactory


def read_all(path) -> tuple[dict, dict, object]:
    """``(messages, metadata, summary)``: messages[topic] = [(log_time_ns, decoded)], JSON
    topics as dicts, protobuf topics as protobuf objects; metadata[name] = dict."""
    out = defaultdict(list)
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        for schema, channel, message in reader.iter_messages():
            if channel.message_encoding == "json":
                out[channel.topic].append((message.log_time, json.loads(message.data)))
            else:
                out[channel.topic].append((message.log_time, None))
    with open(path, "rb") as f:  # protobuf decoding, through the schemas stored in the file
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        decoded = defaultdict(list)
        for schema, channel, message, obj in reader.iter_decoded_messages(
                topics=[t for t in out if not t.startswith("/vsd/") or t == "/vsd/log"]):
            decoded[channel.topic].append((message.log_time, obj))
    out.update(decoded)
    return dict(out), metadata, summary


def read_truncated(path) -> list[tuple[str, int]]:
    """(topic, log_time_ns) of every message a streaming read gets through before the file ends
    (a file whose writer was killed has no summary and may end inside a record)."""
    channels, out = {}, []
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, skip_magic=False).records:
                if type(rec).__name__ == "Channel":
                    channels[rec.id] = rec.topic
                elif isinstance(rec, Message):
                    out.append((channels.get(rec.channel_id, "?"), rec.log_time))
        except Exception:  # the truncated tail
            pass
    return out
