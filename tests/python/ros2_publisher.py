#!/usr/bin/env python3
"""A ROS 2 cell on Zenoh, written independently of the recorder: `rosbags`
serializes the CDR, `eclipse-zenoh` publishes it the way rmw_zenoh or
zenoh-bridge-ros2dds does (shared/design/ros2.md):

- rmw_zenoh: data keys `<domain>/<topic>/<pkg>::msg::dds_::<Type>_/RIHS01_<hash>`,
  the 33-byte attachment (sequence number, source timestamp, GID), an `MP`
  liveliness token per publisher; `/tf_static` from an advanced publisher
  with a cache and publisher detection (transient local), published before
  any recorder exists; the camera topics are published only once a
  subscriber token (`MS`) for them is seen, as zivid-ros does.
- bridge: keys = the ROS name without its leading '/', no attachment, the
  bridge's `@/<zid>/@ros2_lv/MP/<key>/<type>/<qos>` tokens ('/' as '§').

After the good messages it publishes bad ones: a wrong encapsulation
header, a truncated buffer, an image whose step × height disagrees with its
data, a type without a definition; and a big-endian CDR image (which must be
decoded, not refused).

Protocol on stdout: `ready` once `/tf_static` is out, then one JSON line with
what was sent; it then waits until stdin closes.

usage: ros2_publisher.py --style rmw|bridge --listen ENDPOINT [--frames N]
"""
import argparse
import hashlib
import json
import sys
import time

import numpy as np
import zenoh
import zenoh.ext as zext
from rosbags.typesys import Stores, get_typestore

TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types
IMAGE, INFO, TF, CIMG = (
    "sensor_msgs/msg/Image",
    "sensor_msgs/msg/CameraInfo",
    "tf2_msgs/msg/TFMessage",
    "sensor_msgs/msg/CompressedImage",
)
COLOR = "/camera/camera/color/image_raw"
DEPTH = "/camera/camera/aligned_depth_to_color/image_raw"
CINFO = "/camera/camera/color/camera_info"
QOS_VOLATILE = "1:2:1,10:,:,:,,"
QOS_LATCHED = "1:1:1,1:,:,:,,"


def mangle_type(t):
    pkg, _, name = t.split("/")
    return f"{pkg}::msg::dds_::{name}_"


def header(ns, frame):
    return T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9), frame_id=frame
    )


def image(ns, enc, w, h, data, step=None, le=True):
    bpp = {"rgb8": 3, "16UC1": 2}[enc]
    m = T[IMAGE](
        header=header(ns, "camera_color_optical_frame"),
        height=h,
        width=w,
        encoding=enc,
        is_bigendian=0 if le else 1,
        step=step if step is not None else w * bpp,
        data=np.frombuffer(data, dtype=np.uint8).copy(),
    )
    return bytes(TS.serialize_cdr(m, IMAGE, little_endian=le))


def camera_info(ns):
    m = T[INFO](
        header=header(ns, "camera_color_optical_frame"),
        height=48,
        width=64,
        distortion_model="plumb_bob",
        d=np.array([0.01, -0.02, 0.0, 0.0, 0.0]),
        k=np.array([60.0, 0, 31.5, 0, 60.0, 23.5, 0, 0, 1]),
        r=np.eye(3).flatten(),
        p=np.array([60.0, 0, 31.5, 0, 0, 60.0, 23.5, 0, 0, 0, 1, 0]),
        binning_x=0,
        binning_y=0,
        roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
    )
    return bytes(TS.serialize_cdr(m, INFO))


def tf(ns, parent, child, z):
    t = T["geometry_msgs/msg/TransformStamped"](
        header=header(ns, parent),
        child_frame_id=child,
        transform=T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=0.1, y=0.0, z=z),
            rotation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        ),
    )
    return bytes(TS.serialize_cdr(T[TF](transforms=[t]), TF))


class Cell:
    def __init__(self, session, style):
        self.s, self.style = session, style
        self.zid = str(session.zid())
        self.pubs, self.tokens, self.seq, self.sent = {}, [], {}, {}
        self.eid = 10

    @staticmethod
    def hash(ty):
        return TS.hash_rihs01(ty) if ty in TS.types else "RIHS01_" + "0" * 64

    def key(self, topic, ty):
        if self.style == "rmw":
            return f"0/{topic.strip('/')}/{mangle_type(ty)}/{self.hash(ty)}"
        return topic.strip("/")

    def token(self, topic, ty, qos):
        if self.style == "rmw":
            self.eid += 1
            return (
                f"@ros2_lv/0/{self.zid}/0/{self.eid}/MP/%/%/camera/{topic.replace('/', '%')}/"
                f"{mangle_type(ty)}/{self.hash(ty)}/{qos}"
            )
        key = topic.strip("/").replace("/", "§")
        return f"@/{self.zid}/@ros2_lv/MP/{key}/{ty.replace('/', '§')}/{qos}"

    def advertise(self, topic, ty, latched=False):
        key = self.key(topic, ty)
        if latched:
            pub = zext.declare_advanced_publisher(
                self.s, key, cache=zext.CacheConfig(max_samples=1), publisher_detection=True
            )
        else:
            pub = self.s.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
        self.pubs[topic] = pub
        self.tokens.append(self.s.liveliness().declare_token(self.token(topic, ty, QOS_LATCHED if latched else QOS_VOLATILE)))

    def publish(self, topic, payload, good=True):
        n = self.seq.get(topic, 0) + 1
        self.seq[topic] = n
        att = None
        if self.style == "rmw":
            gid = hashlib.md5(topic.encode()).digest()
            att = n.to_bytes(8, "little", signed=True) + time.time_ns().to_bytes(8, "little", signed=True) + b"\x10" + gid
        self.pubs[topic].put(payload, attachment=att)
        if good:
            self.sent.setdefault(topic, []).append(hashlib.sha256(payload).hexdigest())


def matching(pub):
    m = pub.matching_status
    m = m() if callable(m) else m
    return m.matching if hasattr(m, "matching") else bool(m)


def wait_for_subscriber_tokens(session, topics, timeout=30):
    """Wait until a subscriber token (MS) exists for every topic (rmw_zenoh)."""
    want = {t.replace("/", "%") for t in topics}
    t0 = time.time()
    while time.time() - t0 < timeout:
        seen = set()
        for r in session.liveliness().get("@ros2_lv/0/**", timeout=1.0):
            if r.ok is not None:
                parts = str(r.ok.key_expr).split("/")
                if len(parts) == 13 and parts[5] == "MS":
                    seen.add(parts[9])
        if want <= seen:
            return True
        time.sleep(0.05)
    return False


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--style", choices=["rmw", "bridge"], required=True)
    ap.add_argument("--listen", required=True)
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--custom-known", action="store_true", help="the recorder has my_msgs/msg/Custom.msg")
    a = ap.parse_args()
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps([a.listen]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("timestamping/enabled", "true")  # as rmw_zenoh configures it (advanced publishers need it)
    s = zenoh.open(conf)
    cell = Cell(s, a.style)
    t0 = time.time_ns()
    cell.advertise("/tf_static", TF, latched=True)
    cell.publish("/tf_static", tf(t0, "base_link", "camera_link", 0.5))
    for topic, ty in [(COLOR, IMAGE), (DEPTH, IMAGE), (CINFO, INFO), ("/tf", TF)]:
        cell.advertise(topic, ty)
    cell.advertise("/camera/camera/extrinsics", "my_msgs/msg/Custom")
    print("ready", flush=True)
    if a.style == "rmw":
        ok = wait_for_subscriber_tokens(s, [COLOR, DEPTH, CINFO, "/tf"])
    else:
        # The bridge only creates its DDS reader while a Zenoh subscriber exists.
        t1 = time.time()
        ok = False
        while time.time() - t1 < 30 and not ok:
            ok = all(matching(cell.pubs[t]) for t in [COLOR, DEPTH, CINFO, "/tf"])
            time.sleep(0.05)
    if not ok:
        print(json.dumps({"error": "no subscriber appeared"}), flush=True)
        sys.stdin.read()
        return
    time.sleep(0.3)
    rng = np.random.default_rng(5)
    for i in range(a.frames):
        ns = time.time_ns()
        cell.publish(CINFO, camera_info(ns))
        cell.publish(COLOR, image(ns, "rgb8", 64, 48, rng.integers(0, 255, 64 * 48 * 3, dtype=np.uint8).tobytes()))
        cell.publish(DEPTH, image(ns, "16UC1", 64, 48, rng.integers(300, 900, 64 * 48, dtype="<u2").tobytes()))
        cell.publish("/tf", tf(ns, "base_link", "flange", 0.1 * i))
        time.sleep(0.01)
    bad = {}
    ns = time.time_ns()
    good = image(ns, "rgb8", 64, 48, bytes(64 * 48 * 3))
    cell.publish(COLOR, b"\x00\x02\x00\x00" + good[4:], good=False)  # parameter-list CDR: refused
    bad["encapsulation"] = 1
    cell.publish(COLOR, good[: len(good) // 2], good=False)  # truncated
    bad["truncated"] = 1
    cell.publish(COLOR, image(ns, "rgb8", 64, 48, bytes(64 * 47 * 3)), good=False)  # step × height > data
    bad["step"] = 1
    # my_msgs/msg/Custom is `uint32 value`: recorded only when the recorder has its .msg.
    cell.publish("/camera/camera/extrinsics", b"\x00\x01\x00\x00\x07\x00\x00\x00", good=a.custom_known)
    if not a.custom_known:
        bad["no_definition"] = 1
    be = image(ns + 1, "rgb8", 64, 48, rng.integers(0, 255, 64 * 48 * 3, dtype=np.uint8).tobytes(), le=False)
    cell.publish(COLOR, be)  # big-endian CDR: decoded and recorded
    time.sleep(0.5)
    print(json.dumps({"sent": cell.sent, "bad": bad, "zid": cell.zid}), flush=True)
    sys.stdin.read()
    s.close()


if __name__ == "__main__":
    main()
