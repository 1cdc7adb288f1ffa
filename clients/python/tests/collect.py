#!/usr/bin/env python3
"""Test helper for tests/tests/python_client.rs: collect a fleet's samples into a file.

Writes one line per received sample, ``k x_1 y_1 theta_1 x_2 ...`` with floats in repr form
(shortest round trip, like run.csv), and ``perturb K`` when it sent its disturbance after
seeing step K. Ends at step --until-k, or after --idle seconds without samples.
"""

import argparse
import time

from formation_client import Fleet, FleetError


def open_fleet(run: str, timeout: float) -> Fleet:
    """Retry until the fleet's services exist: the test starts this before the fleet is up."""
    end = time.monotonic() + timeout
    while True:
        try:
            return Fleet(run, node_name="pytest")
        except FleetError:
            if time.monotonic() > end:
                raise
            time.sleep(0.05)


def main() -> None:
    """Collect, perturb once if asked, write the file."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--run", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--channel", choices=["poses", "telemetry"], default="poses")
    ap.add_argument("--until-k", type=int, required=True)
    ap.add_argument("--idle", type=float, default=5.0)
    ap.add_argument("--perturb", metavar="K,AGENT_ID,DX,DY", help="send a move after step K")
    args = ap.parse_args()

    plan = args.perturb.split(",") if args.perturb else None
    fleet = open_fleet(args.run, timeout=20.0)
    wait = fleet.wait_poses if args.channel == "poses" else fleet.wait_telemetry
    # Subscribe before the publisher's first step. A replay starts as soon as this subscriber
    # exists, so what the subscribing call already drains is kept, not dropped.
    pending = fleet.receive_telemetry() if args.channel == "telemetry" else []
    last = time.monotonic()
    request = None
    with open(args.out, "w", encoding="utf-8") as out:
        done = False
        while not done and time.monotonic() - last < args.idle:
            batch, pending = (pending or wait(timeout=0.2)), []
            for s in batch:
                last = time.monotonic()
                out.write(" ".join([str(s.k)] + [repr(v) for p in s.poses for v in p]) + "\n")
                if plan and s.k >= int(plan[0]):
                    request = fleet.perturb_by(int(plan[1]), float(plan[2]), float(plan[3]))
                    out.write(f"perturb {s.k}\n")
                    plan = None
                done = done or s.k >= args.until_k
            reply = fleet.receive_replies().get(request) if request is not None else None
            if reply is not None:
                # The plant's answer: status (0 = accepted) and the step it was applied at.
                out.write(f"reply {reply.status} {reply.k}\n")
                request = None
        if request is not None:
            reply = fleet.wait_reply(request, timeout=2.0)
            if reply is not None:
                out.write(f"reply {reply.status} {reply.k}\n")
    fleet.close()


if __name__ == "__main__":
    main()
