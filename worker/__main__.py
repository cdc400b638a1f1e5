"""`python -m worker [-n N] [--burst] [--check] [--webhooks]` (the same as `handsplice worker`)."""

import argparse
import sys

from worker.main import healthcheck, run


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m worker", description="Run handsplice RQ workers on REDIS_URL.")
    ap.add_argument("-n", type=int, default=1, help="worker processes (default 1)")
    ap.add_argument("--burst", action="store_true", help="exit when the queue is empty")
    ap.add_argument("--check", action="store_true", help="health check: exit 0 if a worker of this host is alive")
    ap.add_argument("--webhooks", action="store_true", help="deliver webhooks (their own queue) instead of splicing")
    args = ap.parse_args(argv)
    return healthcheck() if args.check else run(args.n, args.burst, webhooks=args.webhooks)


if __name__ == "__main__":
    sys.exit(main())
