#!/usr/bin/env python3
"""A stand-in ROS 2 tool for tests/tests/ros2.rs: watches a simulated fleet exposed by
`formation-ros2 expose` and drives one of its robots, in rmw_zenoh's wire format, no ROS 2.

Subscribes to nav_msgs/msg/Odometry on /<ns_i>/odom of every robot (each message must
deserialize with rosbags, serialize back to the same bytes and carry the 33-byte attachment)
and publishes a constant geometry_msgs/msg/Twist on /<ns>/cmd_vel of the --control robot at
--rate Hz until it has seen --until-odom messages of every robot, --idle seconds without odometry, or --timeout. Writes
what it saw to --out (JSON).
"""

import argparse
import json
import os
import threading
import time

from ros2_robot import ODOM, TS, TWIST, T, attachment, open_session, token, topic_key


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--connect", action="append", default=[])
    ap.add_argument("--namespaces", required=True, help="comma list, robot 1 first")
    ap.add_argument("--domain", type=int, default=0)
    ap.add_argument("--control", required=True, help="namespace of the robot to drive")
    ap.add_argument("--v", type=float, required=True)
    ap.add_argument("--w", type=float, required=True)
    ap.add_argument("--rate", type=float, default=50.0)
    ap.add_argument("--until-odom", type=int, required=True)
    ap.add_argument("--timeout", type=float, default=120.0)
    ap.add_argument("--idle", type=float, default=2.0, help="end this long after the last odom")
    ap.add_argument("--ready", help="file to create once subscribed")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()

    session = open_session(args.connect)
    zid = str(session.info.zid())
    lock = threading.Lock()
    seen = {}
    keep = []
    last_odom = [None]

    def watcher(ns):
        st = seen[ns] = {"odom": 0, "decode_errors": 0, "reserialize_mismatches": 0,
                         "bad_attachments": 0, "last": None, "frame_id": None}

        def on_odom(sample):
            data = bytes(sample.payload.to_bytes())
            att = sample.attachment.to_bytes() if sample.attachment is not None else None
            with lock:
                try:
                    msg = TS.deserialize_cdr(data, ODOM)
                except Exception:  # noqa: BLE001 - any failure is a decode error to count
                    st["decode_errors"] += 1
                    return
                if bytes(TS.serialize_cdr(msg, ODOM)) != data:
                    st["reserialize_mismatches"] += 1
                if att is None or len(att) != 33 or att[16] != 16:
                    st["bad_attachments"] += 1
                st["odom"] += 1
                last_odom[0] = time.monotonic()
                p, t = msg.pose.pose, msg.twist.twist
                st["last"] = [p.position.x, p.position.y, t.linear.x, t.angular.z]
                st["frame_id"] = [msg.header.frame_id, msg.child_frame_id]
        return on_odom

    names = args.namespaces.split(",")
    node = "fleet_tool"
    keep.append(session.liveliness().declare_token(token(args.domain, zid, 0, 0, "NN", "/", node)))
    for ns in names:
        fqn = f"/{ns}/odom"
        keep.append(session.declare_subscriber(topic_key(args.domain, fqn, ODOM), watcher(ns)))
    cmd_fqn = f"/{args.control}/cmd_vel"
    pub = session.declare_publisher(topic_key(args.domain, cmd_fqn, TWIST))
    keep.append(session.liveliness().declare_token(
        token(args.domain, zid, 0, 1, "MP", "/", node, cmd_fqn, TWIST)))
    gid = os.urandom(16)
    V = T["geometry_msgs/msg/Vector3"]
    twist = T[TWIST](linear=V(x=args.v, y=0.0, z=0.0), angular=V(x=0.0, y=0.0, z=args.w))
    payload = bytes(TS.serialize_cdr(twist, TWIST))
    if args.ready:
        open(args.ready, "w", encoding="utf-8").close()
    end = time.monotonic() + args.timeout
    seq = 0
    tokens_seen = None
    while time.monotonic() < end:
        seq += 1
        pub.put(payload, attachment=attachment(seq, gid))
        if tokens_seen is None and last_odom[0] is not None:
            # The fleet's tokens, as `ros2 topic list` would find them, while it runs.
            tokens_seen = [str(r.ok.key_expr)
                           for r in session.liveliness().get(f"@ros2_lv/{args.domain}/**")
                           if r.ok is not None]
        with lock:
            if all(seen[ns]["odom"] >= args.until_odom for ns in names):
                break
            if last_odom[0] is not None and time.monotonic() - last_odom[0] > args.idle:
                break
        time.sleep(1.0 / args.rate)
    with lock:
        out = {"robots": seen, "cmd_vel_sent": seq}
    out["tokens_seen"] = tokens_seen or []
    with open(args.out, "w", encoding="utf-8") as f:
        json.dump(out, f, indent=1)
    del keep, pub
    session.close()


if __name__ == "__main__":
    main()
