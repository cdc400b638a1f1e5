"""What FBX and USD add: write and read time per minute of motion, and peak memory.

    .venv/bin/python bench/formats.py [--minutes 1] [--body PATH]

A real CMU body (31 joints, 120 fps) is repeated to the length asked for, written as BVH, FBX
(Blender, one child process per call, start-up included) and USD (usdc, usda), and read back.
Prints wall and CPU seconds (this process and its children) per minute of motion for each, the
Blender process's peak RSS (from RUSAGE_CHILDREN) and this process's peak RSS. On a shared
machine the CPU figures are the ones to compare."""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

from handsplice.motion import Motion
from handsplice.motion.bvh import read_bvh
from handsplice.motion.formats import read_clip, write_motion

MOCAP = Path(__file__).resolve().parents[2] / "shared" / "data" / "mocap"


def cpu() -> float:
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=1.0)
    ap.add_argument("--body", type=Path, default=MOCAP / "body_cmu_13_26_direct_traffic_wave.bvh")
    args = ap.parse_args()
    src = read_bvh(args.body)
    frames = int(round(args.minutes * 60 * src.fps))
    reps = -(-frames // src.n_frames)
    m = Motion(src.joints, src.frame_time, np.tile(src.data, (reps, 1))[:frames], src.name)
    minutes = m.n_frames * m.frame_time / 60
    print(f"{m.n_frames} frames ({minutes:.2f} min at {m.fps:.1f} fps), {len(m.joints)} joints")
    print(f"{'format':8} {'write s/min':>12} {'(cpu)':>6} {'read s/min':>11} {'(cpu)':>6} {'file MB':>8}")
    with tempfile.TemporaryDirectory() as tmp:
        for suffix in (".bvh", ".fbx", ".usd", ".usda"):
            path = Path(tmp) / f"clip{suffix}"
            t0, c0 = time.perf_counter(), cpu()
            write_motion(m, path)
            t1, c1 = time.perf_counter(), cpu()
            back = read_clip(path).motion
            t2, c2 = time.perf_counter(), cpu()
            assert back.n_frames == m.n_frames
            print(f"{suffix[1:]:8} {(t1 - t0) / minutes:12.2f} {(c1 - c0) / minutes:6.2f} "
                  f"{(t2 - t1) / minutes:11.2f} {(c2 - c1) / minutes:6.2f} {path.stat().st_size / 1e6:8.1f}")
    child = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak RSS: Blender child {child:.0f} MB, this process {own:.0f} MB")


if __name__ == "__main__":
    main()
