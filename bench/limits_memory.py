"""Estimated vs measured peak memory of a whole splice (handsplice.limits.estimate against the
process's peak RSS), on real pairs and on real clips tiled to long takes.

    python bench/limits_memory.py [--minutes 1,5,20] [--tmp /tmp/handsplice-limits]

Each case runs `splice_files` in a fresh process; "peak" is that process's VmHWM after the splice
(imports included, as in a worker), "estimate" the limits module's figure for the same files."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
MOCAP = REPO.parent / "shared" / "data" / "mocap"

PAIRS = [
    ("body_cmu_13_26_direct_traffic_wave.bvh", "hand_manipnet_mug1_leftHand.bvh", {"side": "left"}),
    ("body_bandai_dataset-1_dance-short_normal_001.bvh", "hand_manipnet_cube_med2_rightHand.bvh", {"side": "right"}),
    ("body_cmu_138_36_story_talking_walk.bvh", "hand_leap_jaanga_thumbelina.bvh", {"side": "right"}),
]
LONG_BODY, LONG_HAND = "body_cmu_01_03_playground_climb_hang_swing.bvh", "hand_manipnet_cube_med2_rightHand.bvh"


def tiled(src: Path, minutes: float, dst: Path) -> Path:
    from handsplice.motion.bvh import read_bvh, write_bvh

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m = read_bvh(src)
    n = int(round(minutes * 60 * m.fps))
    reps = -(-n // m.n_frames)
    frames = np.concatenate([m.data if k % 2 == 0 else m.data[::-1] for k in range(reps)])[:n]  # no jumps
    m.data = frames
    write_bvh(m, dst)
    return dst


def child(body: str, hand: str, options: str) -> None:
    from handsplice.pipeline import splice_files

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        splice_files(body, hand, None, json.loads(options))
    with open("/proc/self/status") as f:
        peak = next(int(line.split()[1]) for line in f if line.startswith("VmHWM:")) / 1024
    print(json.dumps({"peak_mb": peak}))


def measure(body: Path, hand: Path, options: dict) -> tuple[float, float]:
    from handsplice.limits import check_files

    est = check_files(body, hand, options).memory_mb
    out = subprocess.run([sys.executable, __file__, "--child", str(body), str(hand), json.dumps(options)],
                         capture_output=True, text=True, check=True, cwd=REPO)
    return est, json.loads(out.stdout.strip().splitlines()[-1])["peak_mb"]


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--minutes", default="1,5,20")
    parser.add_argument("--tmp", type=Path, default=Path("/tmp/handsplice-limits"))
    parser.add_argument("--child", nargs=3)
    args = parser.parse_args()
    if args.child:
        return child(*args.child)
    args.tmp.mkdir(parents=True, exist_ok=True)
    print("| case | body frames | hand frames | estimate MB | peak MB | estimate / peak |")
    print("| --- | --- | --- | --- | --- | --- |")
    cases = [(MOCAP / b, MOCAP / h, o, f"{b[:22]} + {h[:24]}") for b, h, o in PAIRS]
    for minutes in [float(x) for x in args.minutes.split(",") if x]:
        body = tiled(MOCAP / LONG_BODY, minutes, args.tmp / f"body_{minutes}.bvh")
        hand = tiled(MOCAP / LONG_HAND, minutes * 1.05, args.tmp / f"hand_{minutes}.bvh")
        cases.append((body, hand, {"side": "right"}, f"{minutes:g} min, 120 fps, tiled"))
    from handsplice.limits import summarize

    for body, hand, options, label in cases:
        est, peak = measure(body, hand, options)
        print(f"| {label} | {summarize(body).frames} | {summarize(hand).frames} | {est:.0f} | {peak:.0f} | "
              f"{est / peak:.2f} |", flush=True)


if __name__ == "__main__":
    main()
