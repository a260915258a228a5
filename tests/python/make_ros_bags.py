#!/usr/bin/env python3
"""Turn recordings in our conventions into the bags the drivers of a real
cell would leave, independently of the Rust code: the Python `mcap` reader
with `mcap-protobuf-support` decodes our Foxglove messages, and `rosbags`
serializes them and writes the bag: by default rosbag2 MCAP bags of ROS 2
CDR (`metadata.yaml` + `<name>_0.mcap`, storage `mcap`); with `--ros1`,
ROS 1 bags (`<name>.bag`, lz4 chunks, the ROS 1 Noetic message types: a
`seq` in each header, CameraInfo's `D`, `K`, `R`, `P`), as `rosbag record`
or the ROS 1 drivers leave them.

Topic names and encodings follow the drivers (shared/design/ros2.md):
- the wrist camera as realsense-ros: `/camera/camera/color/image_raw` (rgb8),
  `/camera/camera/aligned_depth_to_color/image_raw` (16UC1 mm),
  `/camera/camera/color/camera_info`;
- the bin camera as zivid-ros: `/color/image_color` (rgba8),
  `/depth/image` (32FC1 metres, NaN = no depth), `/color/camera_info`;
- `/tf` and `/tf_static` as tf2_msgs/msg/TFMessage from the robot driver.
The bin camera's trigger is dropped: zivid-ros has none.
A wrist camera whose depth sensor is a camera of its own (the simulated
cell's `depth_sensor`) publishes `/wrist_camera/depth/image_rect_raw`; it
becomes realsense-ros' unaligned `/camera/camera/depth/image_rect_raw` with
`/camera/camera/depth/camera_info`.

With `--librealsense` (a ROS 1 bag), a wrist recording becomes what the
RealSense Viewer and `rs-record` save (shared/design/sensors.md):
`/device_0/sensor_1/Color_0/{image/data, info/camera_info, tf/0}`,
`/device_0/sensor_0/Depth_0/{image/data, info/camera_info}` (`mono16` in
depth units), `/device_0/sensor_0/option/Depth Units/value`, `frame_id`
"0", stamps on a device clock (100 s at the first message), lens model
`Brown Conrady`, P and R all zero, no `/tf`. The extrinsic `Color_0/tf/0`
is the colour-from-depth transform of `/tf_static`. The depth images are
stamped `--depth-offset-ms` (default -3) from their colour, as the
device's streams are not simultaneous; `--depth-units` (metres per unit,
default 0.001) scales the samples.

usage: make_ros_bags.py [--ros1 | --librealsense [--depth-units=U] [--depth-offset-ms=MS]] OUT_DIR IN.mcap [IN.mcap ...]
Prints JSON: per bag, the messages written per topic.
"""
import json
import sys
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from rosbags import rosbag1
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

FLAGS = [a for a in sys.argv[1:] if a.startswith("--")]
LIBREALSENSE = "--librealsense" in FLAGS
ROS1 = "--ros1" in FLAGS or LIBREALSENSE


def flag(name, default):
    for a in FLAGS:
        if a.startswith(name + "="):
            return float(a.split("=", 1)[1])
    return default


DEPTH_UNITS = flag("--depth-units", 0.001)
DEPTH_OFFSET_NS = int(round(flag("--depth-offset-ms", -3.0) * 1e6))
TS = get_typestore(Stores.ROS1_NOETIC if ROS1 else Stores.ROS2_JAZZY)
if ROS1:
    # rosbags' Noetic store has no tf2_msgs; its definition is one line.
    TS.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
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
    if cam == "wrist_camera" and LIBREALSENSE:
        return {
            ("color", "image"): (RS_COLOR + "/image/data", IMAGE),
            ("color", "camera_info"): (RS_COLOR + "/info/camera_info", INFO),
            ("depth", "image_rect_raw"): (RS_DEPTH + "/image/data", IMAGE),
            ("depth", "camera_info"): (RS_DEPTH + "/info/camera_info", INFO),
        }.get((stream, leaf))
    if cam == "wrist_camera":
        return {
            ("color", "image"): ("/camera/camera/color/image_raw", IMAGE),
            ("depth", "image"): ("/camera/camera/aligned_depth_to_color/image_raw", IMAGE),
            ("color", "camera_info"): ("/camera/camera/color/camera_info", INFO),
            ("depth", "image_rect_raw"): ("/camera/camera/depth/image_rect_raw", IMAGE),
            ("depth", "camera_info"): ("/camera/camera/depth/camera_info", INFO),
        }.get((stream, leaf))
    if cam == "bin_camera":
        return {
            ("color", "image"): ("/color/image_color", IMAGE),
            ("depth", "image"): ("/depth/image", IMAGE),
            ("color", "camera_info"): ("/color/camera_info", INFO),
        }.get((stream, leaf))
    return None


SEQ = {}
RS_COLOR, RS_DEPTH = "/device_0/sensor_1/Color_0", "/device_0/sensor_0/Depth_0"
RS_UNITS = "/device_0/sensor_0/option/Depth Units/value"
TRANSFORM, FLOAT32 = "geometry_msgs/msg/Transform", "std_msgs/msg/Float32"


class DeviceClock:
    """librealsense's stamps: seconds since the device powered on."""

    def __init__(self):
        self.first = None

    def __call__(self, t_ns):
        if self.first is None:
            self.first = t_ns
        return t_ns - self.first + 100_000_000_000


def ros_time(t_ns):
    return T["builtin_interfaces/msg/Time"](sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)


def header(ts, frame_id):
    stamp = T["builtin_interfaces/msg/Time"](sec=ts.seconds, nanosec=ts.nanos)
    if ROS1:
        # ROS 1 headers count their messages per frame id.
        SEQ[frame_id] = SEQ.get(frame_id, -1) + 1
        return T["std_msgs/msg/Header"](seq=SEQ[frame_id], stamp=stamp, frame_id=frame_id)
    return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)


def image(m, ros_name):
    data = np.frombuffer(m.data, dtype=np.uint8)
    enc, step = m.encoding, m.step
    if ros_name == RS_DEPTH + "/image/data":
        # librealsense's Z16: u16 in depth units.
        mm = data.view("<u2").reshape(m.height, m.step // 2)[:, : m.width].astype(np.float64)
        if DEPTH_UNITS > 0:
            units = np.clip(np.round(mm * 0.001 / DEPTH_UNITS), 1, 65535)
            data = np.where(mm == 0, 0, units).astype("<u2").reshape(-1).view(np.uint8)
        else:
            # A unit of 0 (a broken recording): the samples stay as they were.
            data = mm.astype("<u2").reshape(-1).view(np.uint8)
        enc, step = "mono16", m.width * 2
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


def info(m, ros_name=""):
    # ROS 1's CameraInfo names its arrays in upper case.
    arrays = {
        ("D" if ROS1 else "d"): np.array(m.D, dtype=np.float64),
        ("K" if ROS1 else "k"): np.array(m.K, dtype=np.float64),
        ("R" if ROS1 else "r"): np.array(m.R, dtype=np.float64),
        ("P" if ROS1 else "p"): np.array(m.P, dtype=np.float64),
    }
    model = m.distortion_model
    if ros_name.startswith("/device_"):
        # librealsense names rs2_distortion, and leaves R and P zero.
        model = {"plumb_bob": "Brown Conrady", "": "None"}.get(model, model)
        arrays["R"], arrays["P"] = np.zeros(9), np.zeros(12)
    return T[INFO](
        header=header(m.timestamp, m.frame_id),
        height=m.height,
        width=m.width,
        distortion_model=model,
        **arrays,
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


def writer(out):
    if ROS1:
        w = rosbag1.Writer(out)
        w.set_compression(rosbag1.Writer.CompressionFormat.LZ4)
        return w
    return Writer(out, version=9, storage_plugin=StoragePlugin.MCAP)


def librealsense(m):
    """Our message's stamp and frame on librealsense's terms: frame "0", the device clock."""
    m.frame_id = "0"
    return m


def convert(src, out):
    counts = {}
    serialize = TS.serialize_ros1 if ROS1 else TS.serialize_cdr
    clock = DeviceClock()
    with open(src, "rb") as f, writer(out) as w:
        conns = {}
        factory, decoders = DecoderFactory(), {}

        def put(name, rtype, t_ns, ros):
            if name not in conns:
                conns[name] = w.add_connection(name, rtype, typestore=TS)
            w.write(conns[name], t_ns, serialize(ros, rtype))
            counts[name] = counts.get(name, 0) + 1

        for schema, channel, message in make_reader(f).iter_messages():
            if schema is None or channel.message_encoding != "protobuf":
                continue
            if channel.id not in decoders:
                decoders[channel.id] = factory.decoder_for(channel.message_encoding, schema)
            decoded = decoders[channel.id](message.data)
            if LIBREALSENSE and channel.topic == "/tf_static":
                # The depth sensor's place: colour optical frame <- depth optical frame.
                for t in decoded.transforms:
                    if t.child_frame_id.endswith("_depth_optical_frame"):
                        t0 = clock(message.log_time)
                        put(RS_UNITS, FLOAT32, t0, T[FLOAT32](data=np.float32(DEPTH_UNITS)))
                        tr, q = t.translation, t.rotation
                        put(RS_COLOR + "/tf/0", TRANSFORM, t0, T[TRANSFORM](
                            translation=T["geometry_msgs/msg/Vector3"](x=tr.x, y=tr.y, z=tr.z),
                            rotation=T["geometry_msgs/msg/Quaternion"](x=q.x, y=q.y, z=q.z, w=q.w)))
                continue
            target = ros_topic(channel.topic)
            if target is None or (LIBREALSENSE and channel.topic.startswith("/tf")):
                continue
            name, rtype = target
            log_time = message.log_time
            if LIBREALSENSE:
                shift = DEPTH_OFFSET_NS if name.startswith(RS_DEPTH) else 0
                t_ns = clock(message.log_time) + shift
                decoded.timestamp.FromNanoseconds(t_ns)
                decoded = librealsense(decoded)
                log_time = t_ns
            if schema.name == "foxglove.RawImage":
                ros = image(decoded, name)
            elif schema.name == "foxglove.CameraCalibration":
                ros = info(decoded, name)
            elif schema.name == "foxglove.FrameTransforms":
                ros = tf(decoded)
            else:
                continue
            put(name, rtype, log_time, ros)
    return counts


def main():
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    out = Path(args[0])
    out.mkdir(parents=True, exist_ok=True)
    report = {}
    for src in args[1:]:
        name = Path(src).stem
        report[name] = convert(src, out / (f"{name}.bag" if ROS1 else name))
    print(json.dumps(report, sort_keys=True))


if __name__ == "__main__":
    main()
