"""`python -m service [--host H] [--port P] [--workers N]` (the same as `handsplice serve`)."""

import argparse
import sys

from service.runner import serve


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m service", description="Run the handsplice API and its workers.")
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=8000)
    ap.add_argument("--workers", type=int, default=2, help="worker processes to start (0: API only)")
    args = ap.parse_args(argv)
    return serve(args.host, args.port, args.workers)


if __name__ == "__main__":
    sys.exit(main())
