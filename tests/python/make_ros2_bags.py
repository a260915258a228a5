#!/usr/bin/env python3
"""Turn recordings in our conventions into rosbag2 MCAP bags as the ROS 2
drivers of a real cell would leave them, independently of the Rust code:
the Python `mcap` reader with `mcap-protobuf-support` decodes our Foxglove
messages, and `rosbags` serializes ROS 2 CDR and writes the bag
(`metadata.yaml` + `<name>_0.mcap`, storage `mcap`).

Topic names and encodings follow the drivers (shared/design/ros2.md):
- the wrist camera as realsense-ros: `/camera/camera/color/image_raw` (rgb8),
  `/camera/camera/aligned_depth_to_color/image_raw` (16UC1 mm),
  `/camera/camera/color/camera_info`;
- the bin camera as zivid-ros: `/color/image_color` (rgba8),
  `/depth/image` (32FC1 metres, NaN = no depth), `/color/camera_info`;
- `/tf` and `/tf_static` as tf2_msgs/msg/TFMessage from the robot driver.
The bin camera's trigger is dropped: zivid-ros has none.

usage: make_ros2_bags.py OUT_DIR IN.mcap [IN.mcap ...]
Prints JSON: per bag, the messages written per topic.
"""
import json
import sys
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types
IMAGE, INFO, TF = "sensor_msgs/msg/Image", "sensor_msgs/msg/CameraInfo", "tf2_msgs/msg/TFMessage"


def ros_topic(topic):
    """Our topic -> (driver topic, ROS type), or None to drop it."""
    if topic in ("/tf", "/tf_static"):
        return topic, TF
    parts = topic.strip("/").split("/")
    if len(parts) != 3:
        return None
    cam, stream, leaf = parts
    if cam == "wrist_camera":
        return {
            ("color", "image"): ("/camera/camera/color/image_raw", IMAGE),
            ("depth", "image"): ("/camera/camera/aligned_depth_to_color/image_raw", IMAGE),
            ("color", "camera_info"): ("/camera/camera/color/camera_info", INFO),
        }.get((stream, leaf))
    if cam == "bin_camera":
        return {
            ("color", "image"): ("/color/image_color", IMAGE),
            ("depth", "image"): ("/depth/image", IMAGE),
            ("color", "camera_info"): ("/color/camera_info", INFO),
        }.get((stream, leaf))
    return None


def header(ts, frame_id):
    return T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=ts.seconds, nanosec=ts.nanos), frame_id=frame_id
    )


def image(m, ros_name):
    data = np.frombuffer(m.data, dtype=np.uint8)
    enc, step = m.encoding, m.step
    if ros_name == "/color/image_color" and enc == "rgb8":
        # zivid-ros publishes rgba8.
        rgb = data.reshape(m.height, m.step)[:, : m.width * 3].reshape(m.height, m.width, 3)
        rgba = np.concatenate([rgb, np.full((m.height, m.width, 1), 255, np.uint8)], axis=2)
        data, enc, step = rgba.reshape(-1), "rgba8", m.width * 4
    elif ros_name == "/depth/image" and enc == "16UC1":
        mm = data.view("<u2").reshape(m.height, m.step // 2)[:, : m.width].astype(np.float32)
        metres = np.where(mm == 0, np.nan, mm / 1000.0).astype("<f4")
        data, enc, step = metres.reshape(-1).view(np.uint8), "32FC1", m.width * 4
    return T[IMAGE](
        header=header(m.timestamp, m.frame_id),
        height=m.height,
        width=m.width,
        encoding=enc,
        is_bigendian=0,
        step=step,
        data=np.ascontiguousarray(data),
    )


def info(m):
    return T[INFO](
        header=header(m.timestamp, m.frame_id),
        height=m.height,
        width=m.width,
        distortion_model=m.distortion_model,
        d=np.array(m.D, dtype=np.float64),
        k=np.array(m.K, dtype=np.float64),
        r=np.array(m.R, dtype=np.float64),
        p=np.array(m.P, dtype=np.float64),
        binning_x=0,
        binning_y=0,
        roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
    )


def tf(m):
    out = []
    for t in m.transforms:
        out.append(
            T["geometry_msgs/msg/TransformStamped"](
                header=header(t.timestamp, t.parent_frame_id),
                child_frame_id=t.child_frame_id,
                transform=T["geometry_msgs/msg/Transform"](
                    translation=T["geometry_msgs/msg/Vector3"](x=t.translation.x, y=t.translation.y, z=t.translation.z),
                    rotation=T["geometry_msgs/msg/Quaternion"](
                        x=t.rotation.x, y=t.rotation.y, z=t.rotation.z, w=t.rotation.w
                    ),
                ),
            )
        )
    return T[TF](transforms=out)


def convert(src, bag_dir):
    counts = {}
    with open(src, "rb") as f, Writer(bag_dir, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {}
        factory, decoders = DecoderFactory(), {}
        for schema, channel, message in make_reader(f).iter_messages():
            target = ros_topic(channel.topic)
            if target is None or schema is None or channel.message_encoding != "protobuf":
                continue
            if channel.id not in decoders:
                decoders[channel.id] = factory.decoder_for(channel.message_encoding, schema)
            decoded = decoders[channel.id](message.data)
            name, rtype = target
            if schema.name == "foxglove.RawImage":
                ros = image(decoded, name)
            elif schema.name == "foxglove.CameraCalibration":
                ros = info(decoded)
            elif schema.name == "foxglove.FrameTransforms":
                ros = tf(decoded)
            else:
                continue
            if name not in conns:
                conns[name] = w.add_connection(name, rtype, typestore=TS)
            w.write(conns[name], message.log_time, TS.serialize_cdr(ros, rtype))
            counts[name] = counts.get(name, 0) + 1
    return counts


def main():
    out = Path(sys.argv[1])
    out.mkdir(parents=True, exist_ok=True)
    report = {}
    for src in sys.argv[2:]:
        name = Path(src).stem
        report[name] = convert(src, out / name)
    print(json.dumps(report, sort_keys=True))


if __name__ == "__main__":
    main()
