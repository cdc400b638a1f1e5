"""What the API process spends refusing hostile clips at submission (issue 8 §2): the core's work
estimate (handsplice.limits.check_files) and then the header check the API runs
(handsplice.pipeline.check_inputs), on files built here. Prints seconds and peak memory per case.

    .venv/bin/python bench/submission_check.py [--mb 100]
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
HAND = REPO.parent / "shared" / "data" / "mocap" / "hand_leap_jaanga_gesture-typing.bvh"

ROOT = "HIERARCHY\nROOT Hips\n{\nOFFSET 0 0 0\nCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"


def flat_joints(n: int) -> str:
    joint = "JOINT j{i}\n{{\nOFFSET 0 1 0\nCHANNELS 3 Zrotation Xrotation Yrotation\nEnd Site\n{{\nOFFSET 0 1 0\n}}\n}}\n"
    return ROOT + "".join(joint.format(i=i) for i in range(n)) + "}\nMOTION\nFrames: 1\nFrame Time: 0.01\n" + \
        " ".join(["0"] * (6 + 3 * n)) + "\n"


def deep_joints(n: int) -> str:
    opens = "".join(f"JOINT j{i}\n{{\nOFFSET 0 1 0\nCHANNELS 3 Zrotation Xrotation Yrotation\n" for i in range(n))
    return ROOT + opens + "End Site\n{\nOFFSET 0 1 0\n}\n" + "}\n" * (n + 1) + "MOTION\nFrames: 0\nFrame Time: 0.01\n"


def no_motion(mb: int) -> bytes:
    line = b"OFFSET 0.000000 1.000000 0.000000\n"
    return (ROOT.encode() + line * (mb * 2**20 // len(line)))


def hour_frames() -> str:
    return ROOT + "}\nMOTION\nFrames: 40\nFrame Time: 3600\n" + "0 0 0 0 0 0\n" * 40


def run(name: str, data: bytes, tmp: Path) -> None:
    from handsplice.errors import HandspliceError
    from handsplice.pipeline import check_inputs

    try:
        from handsplice.limits import check_files
    except ImportError:
        check_files = None
    body = tmp / f"{name}.bvh"
    body.write_bytes(data)
    t0 = time.perf_counter()
    outcome = "accepted"
    try:
        if check_files is not None:
            check_files(body, HAND)
        check_inputs(body, HAND, None, None)
    except HandspliceError as e:
        outcome = f"{e.code}: {str(e).replace(str(body), name)[:90]}"
    except RecursionError:
        outcome = "RecursionError (a 500 without the core's limits)"
    dt = time.perf_counter() - t0
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"{name:<26} {len(data) / 2**20:8.1f} MB {dt:8.3f} s  peak RSS {rss:6.0f} MB  {outcome}", flush=True)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--mb", type=int, default=100, help="size of the file without a MOTION line")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        run("frame time 3600 s", hour_frames().encode(), tmp)
        run("10 000 flat joints", flat_joints(10_000).encode(), tmp)
        run("100 000 flat joints", flat_joints(100_000).encode(), tmp)
        run("5 000 nested joints", deep_joints(5_000).encode(), tmp)
        run(f"{args.mb} MB, no MOTION line", no_motion(args.mb), tmp)
    return 0


if __name__ == "__main__":
    sys.exit(main())
