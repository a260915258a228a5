"""An independent Foxglove WebSocket client (the `websockets` package) for
the recorder's live view: connect with the `foxglove.sdk.v1` subprotocol,
subscribe to every advertised channel, decode every message with the schema
the server advertised (protobuf FileDescriptorSet, ros2msg via
mcap-ros2-support, JSON), and report per topic what arrived and how late.

    python live_client.py HOST:PORT SECONDS
    python live_client.py wss://HOST:PORT/?token=TOKEN SECONDS CA.pem

Prints `ready` once subscribed to the first advertisement, then, after
SECONDS, one JSON line: {"topics": {...}, "schemas": {...}, "errors": [...]}.
"""

import base64
import json
import struct
import sys
import time

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from websockets.sync.client import connect


def protobuf_class(name, schema_b64):
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(schema_b64))
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name)), fds


def stamp_ns(msg):
    """The message's own timestamp (publication time), if it has one."""
    ts = None
    if hasattr(msg, "timestamp") and msg.HasField("timestamp"):
        ts = msg.timestamp
    elif hasattr(msg, "transforms") and len(msg.transforms) and msg.transforms[0].HasField("timestamp"):
        ts = msg.transforms[0].timestamp
    return None if ts is None else ts.seconds * 1_000_000_000 + ts.nanos


def note_message(t, m, kind, recv_ns):
    """Latency from the message's own stamp, image sizes, transform frames and
    calibration of a decoded protobuf or CDR message, into the topic's report."""
    if kind == "protobuf":
        s = stamp_ns(m)
        frame = lambda x: x.parent_frame_id  # noqa: E731
    else:
        hdr = getattr(m, "header", None)
        if hdr is None and getattr(m, "transforms", None):
            hdr = m.transforms[0].header
        s = None if hdr is None else hdr.stamp.sec * 1_000_000_000 + hdr.stamp.nanosec
        frame = lambda x: x.header.frame_id  # noqa: E731
    if s is not None:
        t["max_latency_ms"] = max(t["max_latency_ms"], (recv_ns - s) / 1e6)
    if hasattr(m, "step") and hasattr(m, "data"):
        size = [m.width, m.height, m.encoding, m.step, len(m.data)]
        if size not in t["sizes"]:
            t["sizes"].append(size)
    if hasattr(m, "transforms"):
        t["frames"] = sorted({f"{frame(x)}->{x.child_frame_id}" for x in m.transforms})
    k = getattr(m, "K", None) or getattr(m, "k", None)
    if k is not None and hasattr(m, "distortion_model"):
        t["k"] = list(k)
        t["calib_size"] = [m.width, m.height]


def main():
    addr, seconds = sys.argv[1], float(sys.argv[2])
    url = addr if "://" in addr else f"ws://{addr}"
    ssl_context = None
    if len(sys.argv) > 3:
        import ssl
        ssl_context = ssl.create_default_context(cafile=sys.argv[3])
    channels, decoders, topics, schemas, errors = {}, {}, {}, {}, []
    with connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None, open_timeout=5, ssl=ssl_context) as ws:
        if ws.subprotocol != "foxglove.sdk.v1":
            errors.append(f"negotiated subprotocol {ws.subprotocol!r}")
        ready = False
        deadline = None
        while True:
            now = time.monotonic()
            if deadline is not None and now >= deadline:
                break
            try:
                frame = ws.recv(timeout=0.2 if deadline is None else max(0.01, deadline - now))
            except TimeoutError:
                continue
            recv_ns = time.time_ns()
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg.get("op") == "advertise":
                    subs = []
                    for ch in msg["channels"]:
                        channels[ch["id"]] = ch
                        enc, name = ch["encoding"], ch.get("schemaName", "")
                        senc = ch.get("schemaEncoding", "")
                        try:
                            if enc == "protobuf":
                                cls, _ = protobuf_class(name, ch["schema"])
                                decoders[ch["id"]] = ("protobuf", cls.FromString)
                                schemas[ch["topic"]] = {"name": name, "encoding": senc,
                                                        "hex": base64.b64decode(ch["schema"]).hex()}
                            elif enc == "cdr":
                                from mcap_ros2._dynamic import generate_dynamic
                                dec = generate_dynamic(name, ch["schema"])[name]
                                decoders[ch["id"]] = ("cdr", dec)
                                schemas[ch["topic"]] = {"name": name, "encoding": senc,
                                                        "hex": ch["schema"].encode().hex()}
                            elif enc == "json":
                                decoders[ch["id"]] = ("json", lambda b: json.loads(b.decode()))
                                schemas[ch["topic"]] = {"name": name, "encoding": senc, "hex": ""}
                        except Exception as e:  # a bad advertisement is what this test is for
                            errors.append(f"{ch['topic']}: schema {name}: {e}")
                        subs.append({"id": ch["id"], "channelId": ch["id"]})
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                    if not ready:
                        ready = True
                        deadline = time.monotonic() + seconds
                        print("ready", flush=True)
                elif msg.get("op") == "status" and msg.get("level", 0) >= 2:
                    errors.append(f"server error status: {msg.get('message')}")
                continue
            if frame[0] != 0x01:
                continue
            sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
            payload = frame[13:]
            ch = channels.get(sub_id)
            if ch is None:
                errors.append(f"message on unknown subscription {sub_id}")
                continue
            t = topics.setdefault(ch["topic"], {"count": 0, "decoded": 0, "max_latency_ms": 0.0,
                                                "max_log_latency_ms": 0.0, "sizes": [], "encoding": ch["encoding"]})
            t["count"] += 1
            kind, dec = decoders.get(sub_id, (None, None))
            if dec is None:
                continue
            try:
                m = dec(bytes(payload))
            except Exception as e:
                errors.append(f"{ch['topic']}: undecodable: {e}")
                continue
            t["decoded"] += 1
            t["max_log_latency_ms"] = max(t["max_log_latency_ms"], (recv_ns - log_time) / 1e6)
            if kind in ("protobuf", "cdr"):
                note_message(t, m, kind, recv_ns)
            elif kind == "json":
                t["last"] = {k: m.get(k) for k in ("name", "state", "errors", "live")}
                t["scene"] = (m.get("scene") or {}).get("id")
    print(json.dumps({"topics": topics, "schemas": schemas, "errors": errors}), flush=True)


if __name__ == "__main__":
    main()
