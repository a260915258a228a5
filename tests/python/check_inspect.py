#!/usr/bin/env python3
"""Independent reader of an inspection MCAP (`inspect --mcap`): the Python
`mcap` package with `mcap-protobuf-support` (classes from the file's own
FileDescriptorSets) and `foxglove-schemas-protobuf` (the published classes).

Every protobuf message is decoded both ways and the two must agree; every
CompressedImage is decoded with Pillow. Prints JSON on stdout: the metadata
records, per topic its schema and count, every image (topic, log_time,
format, width, height, frame_id), every ImageAnnotations message (topic,
log_time, metadata, and per PointsAnnotation its type name, points and
number of colours) and every /inspect/info payload. Exits 1 on any problem.

usage: check_inspect.py FILE.mcap
"""
import io
import json
import sys

from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
from PIL import Image

CLASSES = {"foxglove.CompressedImage": CompressedImage, "foxglove.ImageAnnotations": ImageAnnotations}


class JsonDecoderFactory(McapDecoderFactory):
    def decoder_for(self, message_encoding, schema):
        if message_encoding == "json":
            return lambda data: json.loads(data)
        return None


def fail(msg):
    print(f"check_inspect: {msg}", file=sys.stderr)
    sys.exit(1)


def main():
    if len(sys.argv) != 2:
        fail("usage: check_inspect.py FILE.mcap")
    path = sys.argv[1]
    out = {"metadata": {}, "topics": {}, "images": [], "annotations": [], "info": []}
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory(), JsonDecoderFactory()])
        summary = reader.get_summary()
        if summary is None or summary.statistics is None or not summary.chunk_indexes:
            fail(f"{path}: no summary with statistics and chunk indexes")
        for m in reader.iter_metadata():
            out["metadata"][m.name] = dict(m.metadata)
        n = 0
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            n += 1
            t = out["topics"].setdefault(channel.topic, {"schema": schema.name if schema else None, "count": 0})
            t["count"] += 1
            if channel.message_encoding == "json":
                out["info"].append({"log_time": message.log_time, "step": decoded})
                continue
            cls = CLASSES.get(schema.name)
            if cls is None:
                fail(f"{channel.topic}: unexpected schema {schema.name}")
            ref = cls()
            ref.ParseFromString(message.data)
            if ref.SerializeToString(deterministic=True) != decoded.SerializeToString(deterministic=True):
                fail(f"{channel.topic}: file schema and foxglove-schemas-protobuf disagree")
            stamp = ref.timestamp.seconds * 1_000_000_000 + ref.timestamp.nanos
            if stamp != message.log_time or message.publish_time != message.log_time:
                fail(f"{channel.topic}: timestamp {stamp} / publish {message.publish_time} vs log {message.log_time}")
            if schema.name == "foxglove.CompressedImage":
                im = Image.open(io.BytesIO(ref.data))
                im.load()
                out["images"].append({"topic": channel.topic, "log_time": message.log_time, "format": ref.format,
                                      "width": im.width, "height": im.height, "frame_id": ref.frame_id,
                                      "pil_format": im.format})
            else:
                anns = []
                for p in ref.points:
                    kind = PointsAnnotation.Type.Name(p.type)
                    anns.append({"type": kind, "points": [[q.x, q.y] for q in p.points],
                                 "colors": len(p.outline_colors), "thickness": p.thickness})
                out["annotations"].append({"topic": channel.topic, "log_time": message.log_time,
                                           "metadata": {kv.key: kv.value for kv in ref.metadata}, "points": anns})
        if summary.statistics.message_count != n:
            fail(f"statistics say {summary.statistics.message_count} messages, read {n}")
        out["messages"] = n
    json.dump(out, sys.stdout, sort_keys=True)
    print()


if __name__ == "__main__":
    main()
