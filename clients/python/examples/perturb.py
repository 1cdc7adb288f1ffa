#!/usr/bin/env python3
"""Move one robot of a running fleet, like ``formation-monitor perturb``, from Python.

Learns the scenario hash from a poses sample, sends the request, and waits until the plant's
telemetry shows the robot repositioned.
"""

import argparse
import sys
import time

from formation_client import Fleet
from formation_client.messages import FLAG_REPOSITIONED


def main() -> int:
    """Parse the flags, send one request, and confirm it; exit 1 if the plant does not."""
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
        fleet.receive_telemetry()  # subscribe now, so the confirmation cannot be missed
        seen = fleet.wait_poses(timeout=args.timeout)
        if not seen:
            print(f"fleet {args.run!r} sent no poses within {args.timeout} s", file=sys.stderr)
            return 1
        if args.by:
            fleet.perturb_by(agent_id, *(values + [0.0])[:3])
        else:
            fleet.perturb_to(agent_id, *values)
        end = time.monotonic() + args.timeout
        while time.monotonic() < end:
            for t in fleet.wait_telemetry(timeout=0.1):
                # Later than the poses we saw: a scheduled push before it is not our move.
                if t.k > seen[-1].k and t.flags[agent_id] & FLAG_REPOSITIONED:
                    x, y, th = t.poses[agent_id]
                    print(f"robot {args.agent} moved at step {t.k} (t = {t.t:.2f} s) to ({x:.3f}, {y:.3f}, {th:.3f})")
                    return 0
    print("the plant did not confirm the move", file=sys.stderr)
    return 1


if __name__ == "__main__":
    sys.exit(main())
