#!/usr/bin/env python3
"""Write ROS 1 bags as librealsense records them (shared/design/sensors.md),
independently of the Rust code: `rosbags` serializes the messages (its ROS 1
Noetic typestore) and writes the bag, uncompressed, lz4 or bz2.

The layout is the RealSense Viewer's: `/device_0/sensor_0/Depth_0/...`
(`mono16` depth, its own CameraInfo with the `Brown Conrady` model), and
`/device_0/sensor_1/Color_0/...` (`rgb8`), each with `info/camera_info`, the
colour stream's `tf/0` (a bare geometry_msgs/Transform, depth -> colour),
and the depth unit as std_msgs/Float32 on
`/device_0/sensor_0/option/Depth Units/value`; `frame_id` "0" and stamps on
a device clock (hundreds of seconds); colour and depth at different instants.
Several chunks per bag (small chunk threshold).

usage: make_ros1_bags.py OUT_DIR FRAMES
Prints JSON: per bag (by compression) the messages in write order, each
with topic, type, time_ns and what the Rust side must decode from it; and
`wrong_type`, a bag whose colour topic carries a std_msgs/String.
"""
import json
import sys
from pathlib import Path

import numpy as np
from rosbags.rosbag1 import Writer
from rosbags.typesys import Stores, get_typestore

TS = get_typestore(Stores.ROS1_NOETIC)
T = TS.types
IMAGE, INFO = "sensor_msgs/msg/Image", "sensor_msgs/msg/CameraInfo"
TRANSFORM, FLOAT32 = "geometry_msgs/msg/Transform", "std_msgs/msg/Float32"
DEPTH, COLOR = "/device_0/sensor_0/Depth_0", "/device_0/sensor_1/Color_0"
UNITS = "/device_0/sensor_0/option/Depth Units/value"


def ros1_name(t):
    return t.replace("/msg/", "/")


def header(seq, t_ns):
    stamp = T["builtin_interfaces/msg/Time"](sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)
    return T["std_msgs/msg/Header"](seq=seq, stamp=stamp, frame_id="0")


def info(seq, t_ns, w, h, fx, model):
    k = np.array([fx, 0, (w - 1) / 2, 0, fx, (h - 1) / 2, 0, 0, 1], dtype=np.float64)
    roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return T[INFO](
        header=header(seq, t_ns), height=h, width=w, distortion_model=model,
        D=np.array([0.0, 0.0, 0.0, 0.0, 0.0]), K=k, R=np.zeros(9), P=np.zeros(12),
        binning_x=0, binning_y=0, roi=roi,
    )


def image(seq, t_ns, w, h, encoding, data, step):
    return T[IMAGE](header=header(seq, t_ns), height=h, width=w, encoding=encoding, is_bigendian=0,
                    step=step, data=np.frombuffer(data, dtype=np.uint8))


def write(path, compression, frames):
    w = Writer(path)
    if compression == "lz4":
        w.set_compression(Writer.CompressionFormat.LZ4)
    elif compression == "bz2":
        w.set_compression(Writer.CompressionFormat.BZ2)
    w.chunk_threshold = 64 * 1024
    out = []
    w.open()
    conns = {}

    def put(topic, ty, t_ns, msg, expect):
        if topic not in conns:
            conns[topic] = w.add_connection(topic, ty, typestore=TS)
        w.write(conns[topic], t_ns, TS.serialize_ros1(msg, ty))
        out.append({"topic": topic, "type": ros1_name(ty), "time_ns": t_ns, **expect})

    t0 = 412_345_678_901  # device clock: seconds since power-on
    put(UNITS, FLOAT32, t0, T[FLOAT32](data=np.float32(0.001)), {"float32": float(np.float32(0.001))})
    rot = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0087265, w=0.9999619)
    tr = T["geometry_msgs/msg/Vector3"](x=0.0147, y=0.0001, z=0.0003)
    put(COLOR + "/tf/0", TRANSFORM, t0, T[TRANSFORM](translation=tr, rotation=rot),
        {"translation": [0.0147, 0.0001, 0.0003], "rotation_xyzw": [0.0, 0.0, 0.0087265, 0.9999619]})
    rng = np.random.default_rng(5)
    for i in range(frames):
        td = t0 + i * 166_666_667
        tc = td + 100_000_000  # colour 100 ms after depth
        dw, dh, cw, ch = 48, 32, 64, 48
        depth = rng.integers(300, 2000, size=(dh, dw), dtype=np.uint16).astype("<u2").tobytes()
        color = rng.integers(0, 256, size=(ch, cw, 3), dtype=np.uint8).tobytes()
        put(DEPTH + "/info/camera_info", INFO, td, info(i, td, dw, dh, 39.0, "Brown Conrady"),
            {"width": dw, "height": dh, "k0": 39.0, "model": "Brown Conrady"})
        put(DEPTH + "/image/data", IMAGE, td, image(i, td, dw, dh, "mono16", depth, dw * 2),
            {"width": dw, "height": dh, "encoding": "mono16", "stamp_ns": td, "data_hex_head": depth[:16].hex(),
             "data_len": len(depth)})
        put(COLOR + "/info/camera_info", INFO, tc, info(i, tc, cw, ch, 61.3, "Inverse Brown Conrady"),
            {"width": cw, "height": ch, "k0": 61.3, "model": "Inverse Brown Conrady"})
        put(COLOR + "/image/data", IMAGE, tc, image(i, tc, cw, ch, "rgb8", color, cw * 3),
            {"width": cw, "height": ch, "encoding": "rgb8", "stamp_ns": tc, "data_hex_head": color[:16].hex(),
             "data_len": len(color)})
    w.close()
    return out


def main():
    out_dir, frames = Path(sys.argv[1]), int(sys.argv[2])
    out_dir.mkdir(parents=True, exist_ok=True)
    result = {}
    for c in ("none", "lz4", "bz2"):
        p = out_dir / f"realsense_{c}.bag"
        if p.exists():
            p.unlink()
        result[c] = {"path": str(p), "messages": write(p, c, frames)}
    # A bag whose colour topic carries a type that is no image.
    p = out_dir / "wrong_type.bag"
    if p.exists():
        p.unlink()
    w = Writer(p)
    w.open()
    conn = w.add_connection(COLOR + "/image/data", "std_msgs/msg/String", typestore=TS)
    w.write(conn, 412_345_678_901, TS.serialize_ros1(T["std_msgs/msg/String"](data="not an image"), "std_msgs/msg/String"))
    w.close()
    result["wrong_type"] = {"path": str(p)}
    print(json.dumps(result))


if __name__ == "__main__":
    main()
