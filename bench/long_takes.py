"""Long takes: wall time and peak memory of alignment for take pairs of 1, 5, 20 and 60 minutes.

    python bench/long_takes.py [--sizes 1,5,20,60] [--skip-pipeline] [--agreement N]

Body 60 fps, hand 120 fps. Each measurement runs in a fresh process (peak RSS is per process):
  kernel    pass 1 alone on synthetic features: ternary signs (d = 48, as pass 1 builds them) of
            smooth random marker tracks, the hand's a warped (tempo 0.8-1.25x) copy with lead-in and
            lead-out, both on pass 1's 30 fps grid, in pass 1's band (Sakoe-Chiba, 0.3 x the
            longer clip), by exact banded DTW and by multires.dtw_auto.
  pipeline  handsplice.pipeline.splice_motions (open ends) on long clips made by looping a real
            body/hand pair built from CMU 01_03 (bench/pairs.py: known warp, the hand another
            performance at 120 fps). "as_is" is the aligner as it stands (capture search and pass 1
            through multires.dtw_auto); "exact" the same with dtw_auto replaced by exact banded DTW
            (monkeypatched, in that process only), run back to back with it. The error columns
            are the median / p95 motion-time error against the known warp.
Then an agreement study: exact vs multires on many random take pairs, how often and by how much
they differ. Growth: the exponent k in time ~ minutes^k between consecutive sizes.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from handsplice.align.band import sakoe_chiba
from handsplice.align.dtw import dtw, warm_up
from handsplice.align.features import dead_zone_signs, smoothed_derivatives
from handsplice.align.multires import dtw_auto

RATE = 30.0  # pass 1's grid
BODY_FPS, HAND_FPS = 60.0, 120.0
TIMEOUT_S = 600


def reset_peak_rss() -> None:
    """Linux: restart the process's peak-RSS count (VmHWM), so input building is not counted."""
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")


def peak_rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def current_rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize() / 2**20


def synthetic_take(minutes: float, rng) -> tuple[np.ndarray, np.ndarray]:
    """Pass-1 features of a body take and of a hand take of the same performance."""
    dur = minutes * 60.0
    lead_in, lead_out = rng.uniform(0.5, 3.0, 2)
    src_rate = 60.0
    t_src = np.arange(-lead_in - 1, dur + lead_out + 1, 1 / src_rate)
    steps = rng.normal(size=(len(t_src), 24))
    from scipy.ndimage import gaussian_filter1d
    tracks = gaussian_filter1d(np.cumsum(steps, axis=0), 0.25 * src_rate, axis=0)
    body_t = np.arange(0, dur, 1 / RATE)
    tempo = np.exp(gaussian_filter1d(rng.normal(size=len(t_src)), 2 * src_rate) * 8)
    tempo = np.clip(tempo, 0.8, 1.25)
    hand_clock = np.cumsum(1 / tempo) / src_rate  # hand time at each source sample
    hand_clock -= np.interp(-lead_in, t_src, hand_clock)
    hand_t = np.arange(0, np.interp(dur + lead_out, t_src, hand_clock), 1 / RATE)
    src_of_hand = np.interp(hand_t, hand_clock, t_src)

    def features(times):
        x = np.stack([np.interp(times, t_src, tracks[:, k]) for k in range(tracks.shape[1])], 1)
        x += 0.02 * rng.normal(size=x.shape)
        v, a = smoothed_derivatives(x, RATE, 0.04)
        return np.hstack([dead_zone_signs(v, 0.1), dead_zone_signs(a, 0.1)])
    return features(body_t), features(src_of_hand)


def run_kernel(minutes: float, method: str) -> dict:
    rng = np.random.default_rng(int(minutes * 1000))
    x, y = synthetic_take(minutes, rng)
    n, m = len(x), len(y)
    lo, hi = sakoe_chiba(n, m, max(math.ceil(0.3 * max(n, m)), abs(n - m) + 2, 3))
    warm_up()
    base = current_rss_mb()
    reset_peak_rss()
    fn = dtw if method == "exact" else dtw_auto
    t = time.perf_counter()
    r = fn(x, y, lo, hi, "l1", True, True)
    wall = time.perf_counter() - t
    out = {"rows": n, "cols": m, "band_cells": int((hi - lo).sum()), "cells_visited": r.cells,
           "distance": r.distance, "wall_s": wall, "peak_rss_mb": peak_rss_mb(), "inputs_rss_mb": base}
    if method == "compare":
        t = time.perf_counter()
        e = dtw(x, y, lo, hi, "l1", True, True)
        out["exact_wall_s"] = time.perf_counter() - t
        out.update(_agreement(r.path, e.path, r.distance, e.distance, n))
    return out


def _agreement(fast_path, exact_path, fast_d, exact_d, n) -> dict:
    same = fast_path.shape == exact_path.shape and bool(np.array_equal(fast_path, exact_path))
    from handsplice.align.warp import path_to_columns
    diff = np.abs(path_to_columns(fast_path, n) - path_to_columns(exact_path, n))
    return {"same_path": same, "distance_excess": (fast_d - exact_d) / max(exact_d, 1e-12),
            "rows_differing": float(np.mean(diff > 0)), "max_col_diff": float(diff.max())}


def looped_pair(minutes: float):
    from pairs import make_pair

    from handsplice.motion import Motion
    pair = make_pair("cmu_01_03_climb", seed=0)
    reps = max(1, round(minutes * 60 * BODY_FPS / pair.body.n_frames))

    def tile(mo):
        return Motion(mo.joints, mo.frame_time, np.tile(mo.data, (reps, 1)), f"{mo.name}_x{reps}")
    return pair, reps, tile(pair.body), tile(pair.hand)


def run_pipeline(minutes: float, method: str) -> dict:
    from handsplice.align import two_pass
    from handsplice.pipeline import splice_motions
    if method == "exact":
        two_pass.dtw_auto = dtw  # exact banded DTW however large the band (this process only)
    pair, reps, body, hand = looped_pair(minutes)
    warm_up()
    base = current_rss_mb()
    reset_peak_rss()
    t = time.perf_counter()
    result = splice_motions(body, hand, options={"endpoints": "open"})
    wall = time.perf_counter() - t
    est = np.array([np.nan if v is None else v for v in result.alignment["hand_frame_for_body_frame"]])
    nb, nh = pair.body.n_frames, pair.hand.n_frames
    k = np.arange(len(est)) // nb
    shown = np.interp(np.clip(est - k * nh, 0, nh - 1), np.arange(nh), pair.hand_source_time)
    err = np.abs(shown - np.tile(pair.body_source_time, reps))  # motion-time error, rep by rep
    ok = err[np.isfinite(est)]
    w = result.warps["both"]
    peak = peak_rss_mb()
    digest = hashlib.sha1(np.nan_to_num(est, nan=-1.0).tobytes()).hexdigest()[:12]
    return {"alignment_sha1": digest, "body_frames": body.n_frames, "hand_frames": hand.n_frames, "reps": reps, "wall_s": wall,
            "timings": {key: round(v, 2) for key, v in result.timings.items()},
            "pass1_cells": int((w.pass1.hi - w.pass1.lo).sum()), "peak_rss_mb": peak,
            "inputs_rss_mb": base, "median_err_ms": float(np.median(ok) * 1000),
            "p95_err_ms": float(np.percentile(ok, 95) * 1000)}


def one(kind: str, minutes: float, method: str) -> None:
    out = run_kernel(minutes, method) if kind == "kernel" else run_pipeline(minutes, method)
    print(json.dumps(out))


def spawn(kind: str, minutes: float, method: str) -> dict:
    cmd = [sys.executable, __file__, "--one", kind, str(minutes), method]
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=TIMEOUT_S, check=False)
    except subprocess.TimeoutExpired:
        return {"error": f"timeout after {TIMEOUT_S} s"}
    if p.returncode != 0:
        tail = (p.stderr or p.stdout).strip().splitlines()[-1:] or ["?"]
        return {"error": f"exit {p.returncode}: {tail[0][:160]}"}
    return json.loads(p.stdout.strip().splitlines()[-1])


def growth(sizes, values) -> str:
    ks = [math.log(b / a) / math.log(sb / sa) for sa, sb, a, b in zip(sizes, sizes[1:], values, values[1:]) if a > 0 and b > 0]
    return ", ".join(f"{k:.2f}" for k in ks)


def agreement_study(count: int) -> None:
    """Exact vs multires on random take pairs short enough for both (0.5-3 minutes); multires
    forced (exact_cells small) so every pair exercises the coarse-to-fine search."""
    from handsplice.align.multires import dtw_multires
    rng = np.random.default_rng(12345)
    stats = []
    for _ in range(count):
        x, y = synthetic_take(float(rng.uniform(0.5, 3.0)), rng)
        n, m = len(x), len(y)
        lo, hi = sakoe_chiba(n, m, max(math.ceil(0.3 * max(n, m)), abs(n - m) + 2, 3))
        e = dtw(x, y, lo, hi, "l1", True, True)
        f = dtw_multires(x, y, lo, hi, "l1", True, True, exact_cells=200_000)
        stats.append(_agreement(f.path, e.path, f.distance, e.distance, n) | {"cells_ratio": f.cells / e.cells})
    same = sum(s["same_path"] for s in stats)
    excess = [s["distance_excess"] for s in stats if not s["same_path"]]
    print(f"\nagreement, {count} random pairs of 0.5-3 min (pass-1 signs, 0.3 band, multires forced):")
    print(f"  identical path: {same}/{count}; distance identical: {sum(s['distance_excess'] == 0 for s in stats)}/{count}")
    if excess:
        print(f"  where they differ: distance excess max {max(excess):.2e}, median {np.median(excess):.2e}; "
              f"rows differing max {max(s['rows_differing'] for s in stats):.4f}, "
              f"max column difference {max(s['max_col_diff'] for s in stats):.0f} cells")
    print(f"  multires visits {np.mean([s['cells_ratio'] for s in stats]):.3f} of the exact band's cells on average")
    # The worst case for any coarse-to-fine search: white noise, where averaging pairs of frames
    # keeps nothing of the fine cost landscape.
    same, excess = 0, []
    for _ in range(count // 2):
        n, m = int(rng.integers(300, 1500)), int(rng.integers(300, 1500))
        x, y = rng.normal(size=(n, 3)), rng.normal(size=(m, 3))
        lo, hi = sakoe_chiba(n, m, max(abs(n - m) + 2, int(0.3 * max(n, m))))
        e, f = dtw(x, y, lo, hi), dtw_multires(x, y, lo, hi, exact_cells=5000)
        same += bool(np.array_equal(e.path, f.path))
        if f.distance > e.distance:
            excess.append(f.distance / e.distance - 1)
    print(f"  white noise (no structure to coarsen), {count // 2} pairs: identical path {same}/{count // 2}; "
          f"distance excess median {np.median(excess) if excess else 0:.1e}, max {max(excess) if excess else 0:.1e}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--one", nargs=3, metavar=("KIND", "MINUTES", "METHOD"))
    ap.add_argument("--sizes", default="1,5,20,60")
    ap.add_argument("--skip-pipeline", action="store_true")
    ap.add_argument("--agreement", type=int, default=40)
    args = ap.parse_args()
    if args.one:
        one(args.one[0], float(args.one[1]), args.one[2])
        return
    sizes = [float(s) for s in args.sizes.split(",")]
    print("kernel (pass 1 alone, synthetic signs, 30 fps grid, 0.3 band, open ends):")
    print(f"{'min':>4} {'method':>9} {'rows':>7} {'band cells':>12} {'visited':>11} {'wall s':>8} {'peak MB':>8} {'inputs MB':>9}  agreement")
    walls = {}
    for method in ("exact", "compare"):
        for mins in sizes:
            if method == "exact" and mins > 20:
                print(f"{mins:4g} {method:>9}  skipped: the exact band needs one byte per cell "
                      f"(~{0.3 * 2 * (mins * 60 * RATE) ** 2 / 2**30:.1f} GB)")
                continue
            if method == "compare" and mins > 20:
                method_run = "auto"
            else:
                method_run = method
            r = spawn("kernel", mins, method_run)
            if "error" in r:
                print(f"{mins:4g} {method_run:>9}  {r['error']}")
                continue
            agree = ""
            if "same_path" in r:
                agree = (f"same path {r['same_path']}, distance excess {r['distance_excess']:.1e}, "
                         f"exact took {r['exact_wall_s']:.2f} s")
            label = "dtw_auto" if method_run != "exact" else "exact"
            walls.setdefault(label, []).append((mins, r["wall_s"]))
            print(f"{mins:4g} {label:>9} {r['rows']:>7} {r['band_cells']:>12,} {r['cells_visited']:>11,} "
                  f"{r['wall_s']:8.2f} {r['peak_rss_mb']:8.0f} {r['inputs_rss_mb']:9.0f}  {agree}", flush=True)
    for label, pts in walls.items():
        if len(pts) > 1:
            print(f"  growth exponent ({label}): {growth([p[0] for p in pts], [p[1] for p in pts])}")

    if not args.skip_pipeline:
        print("\npipeline (splice_motions, looped real pair, open ends):")
        print(f"{'min':>4} {'method':>9} {'body fr':>8} {'hand fr':>8} {'pass1 cells':>12} {'wall s':>8} {'peak MB':>8} "
              f"{'inputs MB':>9} {'med ms':>7} {'p95 ms':>7}  stages")
        pwalls, digests = {}, {}
        for mins in sizes:  # exact and as_is back to back, so both run the same code
            for method in ("exact", "as_is"):
                if method == "exact" and mins > 20:
                    print(f"{mins:4g} {method:>9}  skipped: pass 1 alone would hold ~{0.3 * 2 * (mins * 60 * RATE) ** 2 / 2**30:.1f} GB")
                    continue
                r = spawn("pipeline", mins, method)
                if "error" in r:
                    print(f"{mins:4g} {method:>9}  {r['error']}")
                    continue
                pwalls.setdefault(method, []).append((mins, r["wall_s"]))
                digests.setdefault(mins, {})[method] = r["alignment_sha1"]
                same = ""
                if method == "as_is" and "exact" in digests[mins]:
                    same = f", alignment identical to exact: {digests[mins]['exact'] == r['alignment_sha1']}"
                print(f"{mins:4g} {method:>9} {r['body_frames']:>8} {r['hand_frames']:>8} {r['pass1_cells']:>12,} "
                      f"{r['wall_s']:8.2f} {r['peak_rss_mb']:8.0f} {r['inputs_rss_mb']:9.0f} {r['median_err_ms']:7.1f} "
                      f"{r['p95_err_ms']:7.1f}  {r['timings']}{same}", flush=True)
        for label, pts in pwalls.items():
            if len(pts) > 1:
                print(f"  growth exponent ({label}): {growth([p[0] for p in pts], [p[1] for p in pts])}")
    if args.agreement:
        agreement_study(args.agreement)


if __name__ == "__main__":
    main()
