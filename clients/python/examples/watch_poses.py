#!/usr/bin/env python3
"""Print a running fleet's poses live, and its formation errors when references are given.

References are not on the wire; any run.csv of the same scenario has them, e.g. from
``formation-plant --scenario FILE --in-process --out DIR`` (DIR/run.csv).
"""

import argparse
import time

from formation_client import Fleet, formation_errors, tracking_errors
from formation_client.client import load_references


def main() -> None:
    """Parse the flags, then print every --every-th step until --seconds have passed."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--run", required=True, help="fleet run name (launch.sh prints it)")
    ap.add_argument("--prefix", help="iceoryx2 prefix [env FORMATION_PREFIX, formation_]")
    ap.add_argument("--references", metavar="RUN_CSV", help="run.csv of the same scenario")
    ap.add_argument("--every", type=int, default=25, help="print every N-th step (25)")
    ap.add_argument("--seconds", type=float, default=10.0, help="stop after S seconds (10)")
    args = ap.parse_args()

    refs = load_references(args.references) if args.references else None
    end = time.monotonic() + args.seconds
    with Fleet(args.run, prefix=args.prefix) as fleet:
        while time.monotonic() < end:
            for s in fleet.wait_poses(timeout=0.5):
                if s.k % args.every:
                    continue
                line = "  ".join(f"({x:+.3f},{y:+.3f},{th:+.2f})" for x, y, th in s.poses)
                print(f"k={s.k:6d} t={s.t:7.2f}  {line}")
                if refs is not None and s.k < len(refs):
                    e = max(tracking_errors(s.poses, refs[s.k]))
                    d = max(abs(v) for v in formation_errors(s.poses, refs[s.k]).values())
                    print(f"{'':22}max|e_i| = {e * 1e3:8.3f} mm  max|delta_ij| = {d * 1e3:8.3f} mm")


if __name__ == "__main__":
    main()
