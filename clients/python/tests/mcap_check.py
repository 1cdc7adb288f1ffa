#!/usr/bin/env python3
"""Test helper: read run.mcap with the independent ``mcap`` reader and describe every channel.

Prints one line per channel, ``topic schema_name schema_encoding message_encoding count``,
then ``metadata KEY=VALUE...``. Decodes every JSON message and JSON schema (the protobuf and
ROS 2 channels are decoded by ros2_check.py and the Rust tests), and fails (exit 1) if one does
not parse or if the summary's counts disagree with the messages.
"""

import json
import sys
from collections import Counter

from mcap.reader import make_reader


def main() -> int:
    """Read the file named by argv[1] and print its channels."""
    with open(sys.argv[1], "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        counts: Counter[int] = Counter()
        for schema, channel, message in reader.iter_messages():
            if channel.message_encoding == "json":
                json.loads(message.data)
            counts[channel.id] += 1
        for ch in sorted(summary.channels.values(), key=lambda c: c.id):
            schema = summary.schemas[ch.schema_id]
            if schema.encoding == "jsonschema":
                json.loads(schema.data)
            stats = summary.statistics.channel_message_counts.get(ch.id)
            if stats != counts[ch.id]:
                print(f"{ch.topic}: summary says {stats}, read {counts[ch.id]}", file=sys.stderr)
                return 1
            print(ch.topic, schema.name, schema.encoding, ch.message_encoding, counts[ch.id])
        for m in reader.iter_metadata():
            print("metadata", m.name, " ".join(f"{k}={v}" for k, v in sorted(m.metadata.items())))
    return 0


if __name__ == "__main__":
    sys.exit(main())
