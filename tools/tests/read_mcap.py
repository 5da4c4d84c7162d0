#!/usr/bin/env python3
"""Reads an eatr recording with the MCAP project's own Python reader (not eatr's code) and
prints, as JSON: the messages per topic, each topic's schema name and encodings, and a
summary of the first message of each topic decoded from its JSON (for images: the decoded
PNG's signature and size from its IHDR chunk).

    PYTHONPATH=<dir of tools/fetch-python-tools.sh> read_mcap.py F.mcap
"""
import base64
import json
import struct
import sys

from mcap.reader import make_reader


def summary(topic, message):
    if message.get("format") == "png":
        png = base64.b64decode(message["data"])
        width, height = struct.unpack(">II", png[16:24])
        return {"png_signature": png[:8] == b"\x89PNG\r\n\x1a\n", "width": width,
                "height": height, "frame_id": message["frame_id"],
                "timestamp_sec": message["timestamp"]["sec"]}
    out = {}
    for key, value in message.items():
        if isinstance(value, list):
            out[key + "_len"] = len(value)
            if value and isinstance(value[0], list):
                out[key + "_row_len"] = len(value[0])
        else:
            out[key] = value
    return out


def main(path):
    counts, channels, first = {}, {}, {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        for schema, channel, message in reader.iter_messages():
            topic = channel.topic
            counts[topic] = counts.get(topic, 0) + 1
            channels[topic] = {"schema": schema.name, "schema_encoding": schema.encoding,
                               "message_encoding": channel.message_encoding}
            if topic not in first:
                first[topic] = summary(topic, json.loads(message.data))
                first[topic]["log_time"] = message.log_time
    print(json.dumps({"counts": counts, "channels": channels, "first": first,
                      "metadata": metadata}))


if __name__ == "__main__":
    main(sys.argv[1])
