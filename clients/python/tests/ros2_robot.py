#!/usr/bin/env python3
"""A stand-in ROS 2 robot for tests/tests/ros2.rs: speaks rmw_zenoh's wire format with no ROS 2.

Like a ROS 2 unicycle driver (TurtleBot, e-puck) with RMW_IMPLEMENTATION=rmw_zenoh_cpp it
subscribes to geometry_msgs/msg/Twist on /<ns>/cmd_vel and publishes nav_msgs/msg/Odometry
(or geometry_msgs/msg/Pose2D) on /<ns>/odom at its own rate, on its own clock, integrating a
unicycle exactly between ticks. The key expressions, attachment and liveliness tokens are built
here from rmw_zenoh's docs/design.md, independently of the Rust code, and every message is
(de)serialized by rosbags from its own Jazzy type definitions.

Every received cmd_vel is checked: the payload must deserialize as geometry_msgs/msg/Twist and
serialize back to the same bytes, the attachment must be 33 bytes (sequence i64 LE, source
timestamp i64 LE, GID length 16, GID) with increasing sequence numbers. What it saw goes to
--out (JSON) when it ends: --until seconds after the first cmd_vel, --idle seconds without one,
or SIGTERM.
"""

import argparse
import json
import math
import os
import signal
import threading
import time

import zenoh
from rosbags.typesys import Stores, get_typestore

TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types
TWIST = "geometry_msgs/msg/Twist"
ODOM = "nav_msgs/msg/Odometry"
POSE2D = "geometry_msgs/msg/Pose2D"


def dds_name(ros_name: str) -> str:
    """geometry_msgs/msg/Twist -> geometry_msgs::msg::dds_::Twist_ (design.md)."""
    pkg, kind, name = ros_name.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def topic_key(domain: int, fqn: str, ros_name: str) -> str:
    """<domain_id>/<fully qualified name>/<type name>/<type hash> (design.md)."""
    return f"{domain}/{fqn.lstrip('/')}/{dds_name(ros_name)}/{TS.hash_rihs01(ros_name)}"


def mangle(name: str) -> str:
    """Each '/' replaced by '%' (design.md)."""
    return name.replace("/", "%") if name not in ("", "/") else "%"


def token(domain, zid, node_id, entity_id, kind, ns, node, fqn=None, ros_name=None):
    """A liveliness token (design.md, Graph Cache); QoS reliable, volatile, keep last 10."""
    t = f"@ros2_lv/{domain}/{zid}/{node_id}/{entity_id}/{kind}/%/{mangle(ns)}/{node}"
    if fqn is not None:
        t += f"/{mangle(fqn)}/{dds_name(ros_name)}/{TS.hash_rihs01(ros_name)}/::,10:,:,:,,"
    return t


def attachment(seq: int, gid: bytes) -> bytes:
    """8 B sequence (i64 LE), 8 B source timestamp ns (i64 LE), 1 B GID length, 16 B GID."""
    return (seq.to_bytes(8, "little", signed=True)
            + time.time_ns().to_bytes(8, "little", signed=True) + bytes([16]) + gid)


def step_exact(x, y, th, v, w, dt):
    """Exact unicycle arc over dt with (v, w) held."""
    if abs(w) < 1e-9:
        return x + v * dt * math.cos(th), y + v * dt * math.sin(th), th
    th2 = th + w * dt
    return (x + v / w * (math.sin(th2) - math.sin(th)),
            y - v / w * (math.cos(th2) - math.cos(th)), th2)


def open_session(connect):
    """A peer session to the given endpoints: no multicast, listening on loopback only
    (gossip makes peers connect to each other, never through another interface)."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    conf.insert_json5("listen/endpoints", json.dumps(["tcp/127.0.0.1:0"]))
    # The wheel's shared-memory transport makes a /dev/shm/<id>.zenoh segment that only a
    # clean close removes; the tests stop these helpers with SIGTERM, which left one behind
    # after CI runs. The Rust side has no shared memory, so nothing here uses it.
    conf.insert_json5("transport/shared_memory/enabled", "false")
    return zenoh.open(conf)


def percentiles(values):
    """count, p50, p99, max of a list."""
    if not values:
        return {"count": 0}
    s = sorted(values)
    pick = lambda q: s[min(len(s) - 1, int(q * len(s)))]  # noqa: E731
    return {"count": len(s), "p50": pick(0.5), "p99": pick(0.99), "max": s[-1]}


class Robot:
    """The robot's state, shared by the Zenoh callback and the integration loop."""

    def __init__(self, args):
        self.args = args
        self.lock = threading.Lock()
        self.x, self.y, self.th = args.x, args.y, args.theta
        self.cmd = (0.0, 0.0)
        self.cmd_at = None
        self.first_cmd_at = None
        self.stats = {"namespace": args.namespace, "cmd_vel_received": 0, "decode_errors": 0,
                      "reserialize_mismatches": 0, "bad_attachments": 0,
                      "sequence_not_increasing": 0, "zero_last": None, "odom_published": 0}
        self.transit_ns = []
        self.last_seq = 0

    def on_cmd(self, sample):
        """A cmd_vel: check it against rosbags and the attachment layout, then hold it."""
        now_ns = time.time_ns()
        data = bytes(sample.payload.to_bytes())
        att = sample.attachment.to_bytes() if sample.attachment is not None else None
        with self.lock:
            st = self.stats
            try:
                msg = TS.deserialize_cdr(data, TWIST)
            except Exception:  # noqa: BLE001 - any failure is a decode error to count
                st["decode_errors"] += 1
                return
            if bytes(TS.serialize_cdr(msg, TWIST)) != data:
                st["reserialize_mismatches"] += 1
            if att is None or len(att) != 33 or att[16] != 16:
                st["bad_attachments"] += 1
            else:
                seq = int.from_bytes(att[0:8], "little", signed=True)
                if seq <= self.last_seq:
                    st["sequence_not_increasing"] += 1
                self.last_seq = seq
                self.transit_ns.append(now_ns - int.from_bytes(att[8:16], "little", signed=True))
            st["cmd_vel_received"] += 1
            self.cmd = (msg.linear.x, msg.angular.z)
            st["zero_last"] = self.cmd == (0.0, 0.0)
            self.cmd_at = time.monotonic()
            if self.first_cmd_at is None:
                self.first_cmd_at = self.cmd_at


def odom_message(x, y, th, v, w, frame):
    """nav_msgs/msg/Odometry of a planar pose, yaw in a quaternion (wrapped, as robots send)."""
    stamp_ns = time.time_ns()
    import numpy as np
    return T[ODOM](
        header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9,
                                                   nanosec=stamp_ns % 10**9),
            frame_id=frame),
        child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](
            pose=T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
                orientation=T["geometry_msgs/msg/Quaternion"](
                    x=0.0, y=0.0, z=math.sin(th / 2), w=math.cos(th / 2))),
            covariance=np.zeros(36)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T[TWIST](linear=T["geometry_msgs/msg/Vector3"](x=v, y=0.0, z=0.0),
                           angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=w)),
            covariance=np.zeros(36)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--connect", action="append", default=[])
    ap.add_argument("--namespace", required=True)
    ap.add_argument("--domain", type=int, default=0)
    ap.add_argument("--pose", choices=["odom", "pose2d"], default="odom")
    ap.add_argument("--x", type=float, default=0.0)
    ap.add_argument("--y", type=float, default=0.0)
    ap.add_argument("--theta", type=float, default=0.0)
    ap.add_argument("--rate", type=float, default=100.0, help="odometry rate, Hz")
    ap.add_argument("--cmd-timeout", type=float, default=0.5)
    ap.add_argument("--until", type=float, default=600.0)
    ap.add_argument("--idle", type=float, default=3.0)
    ap.add_argument("--out", required=True)
    args = ap.parse_args()

    session = open_session(args.connect)
    zid = str(session.info.zid())
    ns = "/" + args.namespace.strip("/")
    node = "robot_driver"
    cmd_fqn, pose_fqn = f"{ns}/cmd_vel", f"{ns}/{'odom' if args.pose == 'odom' else 'pose2d'}"
    pose_type = ODOM if args.pose == "odom" else POSE2D
    robot = Robot(args)

    tokens = [session.liveliness().declare_token(token(args.domain, zid, 0, 0, "NN", ns, node))]
    sub = session.declare_subscriber(topic_key(args.domain, cmd_fqn, TWIST), robot.on_cmd)
    tokens.append(session.liveliness().declare_token(
        token(args.domain, zid, 0, 1, "MS", ns, node, cmd_fqn, TWIST)))
    pub = session.declare_publisher(topic_key(args.domain, pose_fqn, pose_type))
    tokens.append(session.liveliness().declare_token(
        token(args.domain, zid, 0, 2, "MP", ns, node, pose_fqn, pose_type)))
    gid = os.urandom(16)

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    seen = []

    def query_graph():
        """The other side's tokens, as `ros2 topic list` would find them, while it runs."""
        seen.extend(str(r.ok.key_expr)
                    for r in session.liveliness().get(f"@ros2_lv/{args.domain}/**")
                    if r.ok is not None)

    querier = None
    period = 1.0 / args.rate
    last = time.monotonic()
    nxt = last
    seq = 0
    while not stop.is_set():
        nxt += period
        delay = nxt - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        now = time.monotonic()
        with robot.lock:
            fresh = robot.cmd_at is not None and now - robot.cmd_at <= args.cmd_timeout
            v, w = robot.cmd if fresh else (0.0, 0.0)
            robot.x, robot.y, robot.th = step_exact(robot.x, robot.y, robot.th, v, w, now - last)
            x, y, th = robot.x, robot.y, robot.th
            first, cmd_at = robot.first_cmd_at, robot.cmd_at
        last = now
        yaw = math.atan2(math.sin(th), math.cos(th))
        if args.pose == "odom":
            msg = odom_message(x, y, yaw, v, w, "odom")
        else:
            msg = T[POSE2D](x=x, y=y, theta=yaw)
        seq += 1
        pub.put(bytes(TS.serialize_cdr(msg, pose_type)), attachment=attachment(seq, gid))
        robot.stats["odom_published"] += 1
        if querier is None and first is not None and now - first > 1.0:
            querier = threading.Thread(target=query_graph)
            querier.start()
        if first is not None and (now - first > args.until or now - cmd_at > args.idle):
            break

    if querier is not None:
        querier.join()
    with robot.lock:
        out = dict(robot.stats)
        out["transit_ns"] = percentiles(robot.transit_ns)
        out["final_pose"] = [robot.x, robot.y, robot.th]
    out["zid"] = zid
    out["cmd_key"] = topic_key(args.domain, cmd_fqn, TWIST)
    out["tokens_seen"] = seen
    with open(args.out, "w", encoding="utf-8") as f:
        json.dump(out, f, indent=1)
    del sub, pub, tokens
    session.close()


if __name__ == "__main__":
    main()
