#!/usr/bin/env python3
"""Reads a `swarm record` file with the independent Python `mcap` and `mcap-ros2-support`
packages and prints what it found as JSON (for tests/record.rs).

It reads record by record (`StreamReader`), so a file cut by a killed recorder is read up to
where it ends, and decodes every message with the channel's ros2msg schema.
"""
import json
import sys

from mcap.exceptions import McapError
from mcap.stream_reader import StreamReader
from mcap.records import Channel, Message, Schema, Footer
from mcap_ros2.decoder import DecoderFactory

path = sys.argv[1]
schemas, channels, counts, scans, status = {}, {}, {}, {}, []
decoders = {}
factory = DecoderFactory()
cut = None
footer = False
with open(path, "rb") as f:
    try:
        for record in StreamReader(f).records:
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                s = schemas[record.schema_id]
                channels[record.topic] = {
                    "schema": s.name,
                    "schema_encoding": s.encoding,
                    "message_encoding": record.message_encoding,
                }
                # Foxglove exports (protobuf, json) are counted; this project's own CDR is decoded.
                decoder = factory.decoder_for(record.message_encoding, s) if record.message_encoding == "cdr" else None
                decoders[record.id] = (record.topic, decoder)
            elif isinstance(record, Message):
                topic, decode = decoders[record.channel_id]
                counts[topic] = counts.get(topic, 0) + 1
                if decode is None:
                    continue
                msg = decode(record.data)
                if topic.endswith("/scan"):
                    entry = scans.setdefault(topic, {"vehicles": [], "beams": [], "sequences": [], "log_times": []})
                    entry["vehicles"].append(msg.header.vehicle_id)
                    entry["beams"].append(len(msg.ranges))
                    entry["sequences"].append(msg.header.sequence)
                    entry["log_times"].append(record.log_time)
                    if record.log_time != msg.header.stamp.ns:
                        raise SystemExit(f"{topic}: log time {record.log_time} is not the stamp {msg.header.stamp.ns}")
                if topic == "status/scanner-v0":
                    status.append((record.log_time, msg.messages_out, msg.dropped))
            elif isinstance(record, Footer):
                footer = True
    except (EOFError, McapError) as e:  # a cut file ends inside a record
        cut = f"{type(e).__name__}: {e}"

json.dump({"channels": channels, "counts": counts, "scans": scans, "scanner_status": status, "cut": cut, "footer": footer}, sys.stdout)
