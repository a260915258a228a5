#!/usr/bin/env python3
"""Independent reader of our MCAP files: the Python `mcap` package with
`mcap-protobuf-support` (which builds message classes from the file's own
FileDescriptorSets) and `foxglove-schemas-protobuf` (the published classes).

Every message is decoded both ways and the two must agree. Images are
checked against their declared sizes. Prints a JSON summary on stdout that
the Rust tests compare with what was written; exits 1 on any problem.

usage: check_mcap.py FILE.mcap [FILE.mcap ...]
"""
import hashlib
import io
import json
import sys

from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations

CLASSES = {
    "foxglove.RawImage": RawImage,
    "foxglove.CompressedImage": CompressedImage,
    "foxglove.CameraCalibration": CameraCalibration,
    "foxglove.FrameTransforms": FrameTransforms,
    "foxglove.FrameTransform": FrameTransform,
    "foxglove.ImageAnnotations": ImageAnnotations,
}
BPP = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1, "16UC1": 2, "32FC1": 4}


class JsonDecoderFactory(McapDecoderFactory):
    """Schemaless `json` channels (recording.md: JSON is recorded without a schema)."""

    def decoder_for(self, message_encoding, schema):
        if message_encoding == "json":
            return lambda data: json.loads(data)
        return None


def fail(msg):
    print(f"check_mcap: {msg}", file=sys.stderr)
    sys.exit(1)


def check_file(path):
    out = {"topics": {}, "metadata": {}, "messages": 0}
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory(), JsonDecoderFactory()])
        summary = reader.get_summary()
        if summary is None or summary.statistics is None:
            fail(f"{path}: no summary section with statistics")
        if not summary.chunk_indexes:
            fail(f"{path}: not chunked (no chunk indexes)")
        out["chunks"] = len(summary.chunk_indexes)
        out["compression"] = sorted({ci.compression for ci in summary.chunk_indexes})
        for m in reader.iter_metadata():
            out["metadata"][m.name] = dict(m.metadata)
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            t = out["topics"].setdefault(
                channel.topic,
                {"count": 0, "schema": schema.name if schema else None,
                 "encoding": channel.message_encoding, "sizes": [], "sha256": []},
            )
            t["count"] += 1
            out["messages"] += 1
            if channel.message_encoding == "json":
                if not isinstance(decoded, dict):
                    fail(f"{path}: {channel.topic}: JSON payload is not an object")
                continue
            if channel.message_encoding != "protobuf":
                continue
            cls = CLASSES.get(schema.name)
            if cls is None:
                fail(f"{path}: {channel.topic}: unexpected schema {schema.name}")
            ref = cls()
            ref.ParseFromString(message.data)
            if ref.SerializeToString(deterministic=True) != decoded.SerializeToString(deterministic=True):
                fail(f"{path}: {channel.topic}: file schema and foxglove-schemas-protobuf disagree")
            if schema.name == "foxglove.RawImage":
                bpp = BPP.get(ref.encoding)
                if bpp is None:
                    fail(f"{path}: {channel.topic}: unknown encoding {ref.encoding}")
                if ref.step < ref.width * bpp or len(ref.data) != ref.step * ref.height:
                    fail(f"{path}: {channel.topic}: {ref.width}x{ref.height} {ref.encoding} step {ref.step} "
                         f"with {len(ref.data)} bytes")
                size = [ref.width, ref.height, ref.encoding]
                t["sha256"].append(hashlib.sha256(bytes(ref.data)).hexdigest())
            elif schema.name == "foxglove.CompressedImage":
                from PIL import Image
                im = Image.open(io.BytesIO(ref.data))
                im.load()
                size = [im.width, im.height, ref.format]
                t["sha256"].append(hashlib.sha256(bytes(ref.data)).hexdigest())
            elif schema.name == "foxglove.CameraCalibration":
                if len(ref.K) != 9:
                    fail(f"{path}: {channel.topic}: K has {len(ref.K)} values")
                size = [ref.width, ref.height, ref.frame_id]
            elif schema.name == "foxglove.FrameTransforms":
                size = sorted({(x.parent_frame_id, x.child_frame_id) for x in ref.transforms})
                size = [list(p) for p in size]
            else:
                size = None
            if size is not None and size not in t["sizes"]:
                t["sizes"].append(size)
        stats = summary.statistics
        if stats.message_count != out["messages"]:
            fail(f"{path}: statistics say {stats.message_count} messages, read {out['messages']}")
    return out


def main():
    if len(sys.argv) < 2:
        fail("usage: check_mcap.py FILE.mcap [...]")
    result = {p: check_file(p) for p in sys.argv[1:]}
    json.dump(result, sys.stdout, sort_keys=True)
    print()


if __name__ == "__main__":
    main()
