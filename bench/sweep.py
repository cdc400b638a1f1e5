"""Every real body against every real hand clip in ../shared/data/mocap, with fixed and open
ends (the side from the hand file's name where its joints do not say it): each pair must splice
or be refused with a typed error (a code and a message), never crash nor collapse (every body
frame on one hand frame). Prints one line per pair and a summary; exit 1 if anything crashed.

    python bench/sweep.py [--only-bvh]
"""

from __future__ import annotations

import argparse
import sys
import time
import traceback
from pathlib import Path

from pairs import MOCAP  # the benchmarks' one path to ../shared/data/mocap (run as python bench/sweep.py)

from handsplice.errors import HandspliceError
from handsplice.pipeline import splice_files

TAKES = {"body_quaternius_animated_human_2017.fbx": "Idle"}


def clips(prefix: str, only_bvh: bool) -> list[Path]:
    found = sorted(p for p in MOCAP.glob(f"{prefix}_*") if p.suffix in (".bvh", ".fbx"))
    return [p for p in found if p.suffix == ".bvh" or not only_bvh]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only-bvh", action="store_true", help="skip FBX clips (no Blender needed)")
    args = ap.parse_args()
    if not MOCAP.is_dir():
        print(f"no mocap folder at {MOCAP}", file=sys.stderr)
        return 2
    bodies, hands = clips("body", args.only_bvh), clips("hand", args.only_bvh)
    hands += [b for b in bodies if b.suffix == ".fbx"]  # a full-body FBX with fingers serves as a hand clip too
    counts = {"ok": 0, "refused": 0, "crashed": 0}
    for body in bodies:
        for hand in hands:
            for endpoints in ("fixed", "open"):
                options = {"endpoints": endpoints}
                for side in ("left", "right"):  # single-hand clips whose joints carry no side (ManipNet)
                    if f"_{side}hand" in hand.stem.lower():
                        options["side"] = side
                for name, key in ((body.name, "body_take"), (hand.name, "hand_take")):
                    if name in TAKES:
                        options[key] = TAKES[name]
                t0 = time.perf_counter()
                try:
                    r = splice_files(body, hand, options=options)
                    frames = [v for v in r.alignment["hand_frame_for_body_frame"] if v is not None]
                    span = (max(frames) - min(frames)) / max(r.alignment["hand"]["frames"] - 1, 1) if frames else 0.0
                    if span == 0.0:  # every body frame on one hand frame: a collapsed warp, not an alignment
                        what = "CRASHED (collapsed warp: one hand frame for the whole take)"
                        counts["crashed"] += 1
                    else:
                        what = f"ok      sides={','.join(r.alignment['sides'])} span={span:.2f}"
                        counts["ok"] += 1
                except HandspliceError as e:
                    what = f"refused {e.code}: {str(e)[:90]}"
                    counts["refused"] += 1
                except Exception:  # noqa: BLE001 (the point: find what is not a typed error)
                    what = "CRASHED " + traceback.format_exc().strip().splitlines()[-1][:110]
                    counts["crashed"] += 1
                print(f"{body.stem[:34]:34} {hand.stem[:34]:34} {endpoints:5} {time.perf_counter() - t0:6.1f}s {what}",
                      flush=True)
    print(f"\n{sum(counts.values())} pairs: {counts['ok']} spliced, {counts['refused']} refused with a typed error, "
          f"{counts['crashed']} crashed")
    return 1 if counts["crashed"] else 0


if __name__ == "__main__":
    sys.exit(main())
