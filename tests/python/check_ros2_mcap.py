#!/usr/bin/env python3
"""Independent readers of the recorder's ROS 2 files: the Python `mcap`
reader with `mcap-ros2-support` (Foxglove's ros2msg/CDR decoder, which parses
the schema text we wrote) and `rosbags`' reader (which opens a raw .mcap as
rosbag2 storage and deserializes with its own type store). Every message is
decoded by both. Prints JSON: the header profile, and per topic the schema,
encodings, channel metadata keys, message count, payload sha256s, and the
counts each reader decoded; exits 1 on any decode failure.

usage: check_ros2_mcap.py FILE.mcap
"""
import hashlib
import json
import sys
from pathlib import Path

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore


def main():
    path = Path(sys.argv[1])
    out = {"topics": {}}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        out["profile"] = reader.get_header().profile
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            t = out["topics"].setdefault(
                channel.topic,
                {
                    "schema": schema.name,
                    "schema_encoding": schema.encoding,
                    "encoding": channel.message_encoding,
                    "metadata": sorted(channel.metadata),
                    "type_hash": channel.metadata.get("topic_type_hash"),
                    "count": 0,
                    "sha256": [],
                    "mcap_ros2_decoded": 0,
                    "rosbags_decoded": 0,
                },
            )
            t["count"] += 1
            t["sha256"].append(hashlib.sha256(message.data).hexdigest())
            if decoded is not None and hasattr(decoded, "__slots__") or decoded is not None:
                t["mcap_ros2_decoded"] += 1
            if schema.name == "sensor_msgs/msg/Image":
                assert len(decoded.data) == decoded.step * decoded.height, channel.topic
    ts = get_typestore(Stores.ROS2_JAZZY)
    with Reader(path) as r:
        for conn in r.connections:
            if conn.msgtype not in ts.types:
                # A type of the cell's own (its definition came from the recorder's msg_path).
                ts.register(get_types_from_msg(conn.msgdef.data, conn.msgtype))
        for conn, _t, raw in r.messages():
            msg = ts.deserialize_cdr(raw, conn.msgtype)
            assert msg is not None
            out["topics"][conn.topic]["rosbags_decoded"] += 1
            out["topics"][conn.topic]["rosbags_type"] = conn.msgtype
    print(json.dumps(out, sort_keys=True))


if __name__ == "__main__":
    main()
