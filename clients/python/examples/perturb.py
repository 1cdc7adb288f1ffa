#!/usr/bin/env python3
"""Move one robot of a running fleet, like ``formation-monitor perturb``, from Python.

Learns the scenario hash from a poses sample, sends the request, and waits for the plant's
reply: exit 0 when it applied the request, 3 when it refused it (the reason is printed), 1
when no reply came.
"""

import argparse
import sys

from formation_client import Fleet


def main() -> int:
    """Parse the flags, send one request, and print the plant's reply."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--run", required=True, help="fleet run name")
    ap.add_argument("--prefix", help="iceoryx2 prefix [env FORMATION_PREFIX, formation_]")
    ap.add_argument("--agent", type=int, required=True, help="robot id, 1-based as in the scenario")
    how = ap.add_mutually_exclusive_group(required=True)
    how.add_argument("--by", metavar="DX,DY[,DTH]", help="move by (m, m, rad)")
    how.add_argument("--to", metavar="X,Y,TH", help="move to (m, m, rad)")
    ap.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for each answer")
    args = ap.parse_args()

    values = [float(v) for v in (args.by or args.to).split(",")]
    agent_id = args.agent - 1  # the wire is 0-based
    with Fleet(args.run, prefix=args.prefix) as fleet:
        if not fleet.wait_poses(timeout=args.timeout):
            print(f"fleet {args.run!r} sent no poses within {args.timeout} s", file=sys.stderr)
            return 1
        if args.by:
            request = fleet.perturb_by(agent_id, *(values + [0.0])[:3])
        else:
            request = fleet.perturb_to(agent_id, *values)
        reply = fleet.wait_reply(request, timeout=args.timeout)
    if reply is None:
        print(f"no reply to request {request} within {args.timeout} s", file=sys.stderr)
        return 1
    if not reply.accepted:
        print(f"request {request} refused at step {reply.k}: {reply.reason}", file=sys.stderr)
        return 3
    x, y, th = reply.pose
    print(f"robot {args.agent} moved at step {reply.k} (t = {reply.t:.2f} s) to ({x:.3f}, {y:.3f}, {th:.3f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
