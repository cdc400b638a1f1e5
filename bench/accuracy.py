"""Alignment accuracy on real clips with known warps, against baselines. Prints a table.

    python bench/accuracy.py [--quick] [--seeds N] [--clips a,b]

Errors are in motion time: how far the moment of the performance the spliced hand shows is from
the moment the body shows (ms, and body frames at 60 fps). Baselines run on the same cases, with
the same capture frame and bands, so only the cost differs: DTW on positions, DTW on derivative
values, uniform time scaling, and pass 1 alone (the paper's sign cost)."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pairs import BODY_FPS, MOCAP, SOURCES, make_pair  # noqa: E402

from handsplice.align.dtw import dtw  # noqa: E402
from handsplice.align.features import resample_track, rotated, smoothed_derivatives  # noqa: E402
from scipy.ndimage import gaussian_filter1d  # noqa: E402

from handsplice.align.constraints import knots  # noqa: E402
from handsplice.align.grid import grid_size, pass1_band  # noqa: E402
from handsplice.align.signals import common_markers, sign_features  # noqa: E402
from handsplice.align.warp import path_to_columns  # noqa: E402
from handsplice.motion.kinematics import local_rotations  # noqa: E402
from handsplice.pipeline import splice_motions  # noqa: E402

TARGET_MEDIAN_FRAMES, TARGET_P95_FRAMES, TARGET_MAX_MS = 0.5, 2.0, 100.0


def finger_error_deg(pair, motion) -> np.ndarray:
    rot = local_rotations(motion)
    idx = [motion.joint_index(n) for n in pair.finger_names]
    got = rot[:, idx]
    dots = np.abs(np.sum(got * pair.true_fingers, axis=-1))
    return np.degrees(2 * np.arccos(np.clip(dots, 0, 1)))


def _warp_from_path(path, n_rows, rate, n_body, body_fps) -> np.ndarray:
    columns = np.maximum.accumulate(gaussian_filter1d(path_to_columns(path, n_rows), 0.02 * rate, mode="nearest"))
    return np.interp(np.arange(n_body) / body_fps * rate, np.arange(n_rows), columns) / rate


def _znorm(x):
    return (x - x.mean(axis=0)) / (x.std(axis=0) + 1e-12)


def baselines(pair, result) -> dict[str, np.ndarray]:
    """Hand seconds per body frame for each baseline."""
    w = result.warps["both"]
    sides = w.sides
    body_tracks = [result.body_tracks[x] for x in sides]
    hand_tracks = [result.hand_tracks[x] for x in sides]
    body_tracks, hand_tracks = common_markers(body_tracks, hand_tracks)
    hand_tracks = [rotated(t, w.capture_rotation) for t in hand_tracks]
    rate = 60.0
    nb = grid_size(pair.body.n_frames, pair.body.fps, rate)
    nh = grid_size(pair.hand.n_frames, pair.hand.fps, rate)
    b = [resample_track(t, rate, 0, nb) for t in body_tracks]
    h = [resample_track(t, rate, 0, nh) for t in hand_tracks]
    s = result.settings
    tc = result.time_constraints
    ks = knots(tc, s.open_ends, (pair.body.n_frames - 1) / pair.body.fps, (pair.hand.n_frames - 1) / pair.hand.fps)
    lo, hi = pass1_band(nb, nh, s, ks, tc, rate)
    pos_b = np.hstack([t.markers.reshape(nb, -1) for t in b])
    pos_h = np.hstack([t.markers.reshape(nh, -1) for t in h])
    out = {}
    r = dtw(_znorm(pos_b), _znorm(pos_h), lo, hi, "sqeuclidean", s.open_ends, s.open_ends)
    out["dtw_positions"] = _warp_from_path(r.path, nb, rate, pair.body.n_frames, pair.body.fps)
    vb, _ = smoothed_derivatives(pos_b, rate, s.smooth_s)
    vh, _ = smoothed_derivatives(pos_h, rate, s.smooth_s)
    r = dtw(_znorm(vb), _znorm(vh), lo, hi, "sqeuclidean", s.open_ends, s.open_ends)
    out["dtw_velocity"] = _warp_from_path(r.path, nb, rate, pair.body.n_frames, pair.body.fps)
    tb = np.arange(pair.body.n_frames) / pair.body.fps
    out["uniform_scale"] = tb * ((pair.hand.n_frames - 1) / pair.hand.fps) / tb[-1]
    # Pass 1 alone, as the paper has it: DTW on the signs of the derivatives only.
    rate1 = s.coarse_fps
    b1 = [resample_track(t, rate1, 0, grid_size(pair.body.n_frames, pair.body.fps, rate1)) for t in body_tracks]
    h1 = [resample_track(t, rate1, 0, grid_size(pair.hand.n_frames, pair.hand.fps, rate1)) for t in hand_tracks]
    fb, fh = sign_features(b1, rate1, s), sign_features(h1, rate1, s)
    lo1, hi1 = pass1_band(len(fb), len(fh), s, ks, tc, rate1)
    r = dtw(fb, fh, lo1, hi1, "l1", s.open_ends, s.open_ends)
    out["pass1_only"] = _warp_from_path(r.path, len(fb), rate1, pair.body.n_frames, pair.body.fps)
    return out


def summarize(err_s: np.ndarray) -> tuple[float, float, float]:
    e = err_s[~np.isnan(err_s)] * 1000
    if len(e) == 0:
        return (np.nan, np.nan, np.nan)
    return float(np.median(e)), float(np.percentile(e, 95)), float(e.max())


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--clips", default=",".join(SOURCES))
    parser.add_argument("--easy", action="store_true", help="mild distortions instead of hard ones")
    args = parser.parse_args()
    if not MOCAP.is_dir():
        print(f"no mocap data at {MOCAP}", file=sys.stderr)
        return 2
    frame_ms = 1000 / BODY_FPS
    rows, failures = [], 0
    names = ["handsplice", "pass1_only", "dtw_velocity", "dtw_positions", "uniform_scale"]
    print(f"{'case':28s} {'method':14s} {'median ms':>9s} {'p95 ms':>8s} {'max ms':>8s} "
          f"{'med fr':>6s} {'p95 fr':>6s} {'finger° med':>11s} {'p95':>6s} {'time s':>6s}")
    for clip in args.clips.split(","):
        for seed in range(args.seeds):
            pair = make_pair(clip, seed=seed, hard=not args.easy)
            started = time.perf_counter()
            result = splice_motions(pair.body, pair.hand, options={"endpoints": "open"})
            elapsed = time.perf_counter() - started
            hand_t = np.array([np.nan if v is None else v for v in result.alignment["hand_frame_time"]])
            finger = finger_error_deg(pair, result.motion)
            case = f"{clip}/s{seed}"
            methods = {"handsplice": hand_t, **baselines(pair, result)}
            stats = {}
            for name in names:
                err = pair.motion_time_error(methods[name] * pair.hand.fps)
                stats[name] = summarize(err)
            for name in names:
                med, p95, mx = stats[name]
                extra = (f"{np.median(finger):11.2f} {np.percentile(finger, 95):6.2f} {elapsed:6.2f}"
                         if name == "handsplice" else "")
                print(f"{case:28s} {name:14s} {med:9.1f} {p95:8.1f} {mx:8.1f} {med / frame_ms:6.2f} "
                      f"{p95 / frame_ms:6.2f} {extra}")
            med, p95, mx = stats["handsplice"]
            ok = med <= TARGET_MEDIAN_FRAMES * frame_ms and p95 <= TARGET_P95_FRAMES * frame_ms and mx <= TARGET_MAX_MS
            beats = all(stats["handsplice"][1] < stats[n][1] for n in names[1:])
            failures += not (ok and beats)
            rows.append((case, stats, ok, beats))
            print(f"{'':28s} -> target {'met' if ok else 'MISSED'}; better than every baseline (p95): "
                  f"{'yes' if beats else 'NO'}  settings {pair.settings}")
            sys.stdout.flush()
    print(f"\n{len(rows) - failures}/{len(rows)} cases meet the target "
          f"(median <= {TARGET_MEDIAN_FRAMES} fr, p95 <= {TARGET_P95_FRAMES} fr, max <= {TARGET_MAX_MS:.0f} ms, beats baselines)")
    for name in names:
        p95s = [r[1][name][1] for r in rows]
        meds = [r[1][name][0] for r in rows]
        print(f"  {name:14s} mean of medians {np.nanmean(meds):7.1f} ms, mean of p95 {np.nanmean(p95s):7.1f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
