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


def _frames(result) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in result.alignment["hand_frame_for_body_frame"]], float)


def constraint_case(pair, free_frames: np.ndarray) -> tuple:
    """Two pins, one on the true match (30% into the take), one 8 hand frames off it (65%, an
    accent): error away from the accent (outside +-0.5 s) with and without the pins, and the
    largest miss of a pin (hand frames)."""
    nb, truth = pair.body.n_frames, pair.true_hand_frame
    agree, accent = int(0.3 * nb), int(0.65 * nb)
    pins = [{"body_frame": agree, "hand_frame": int(round(truth[agree]))},
            {"body_frame": accent, "hand_frame": int(round(truth[accent])) + 8}]
    pinned = _frames(splice_motions(pair.body, pair.hand, {"pairs": pins}, options={"endpoints": "open"}))
    far = np.abs(np.arange(nb) - accent) > 0.5 * pair.body.fps
    free_err, pinned_err = pair.motion_time_error(free_frames)[far], pair.motion_time_error(pinned)[far]
    miss = max(abs(pinned[p["body_frame"]] - p["hand_frame"]) for p in pins)
    return summarize(free_err), summarize(pinned_err), miss


def confidence_table(confidence: np.ndarray, err_s: np.ndarray) -> list[str]:
    """Error by decile of the alignment's own confidence, pooled over the cases."""
    ok = ~np.isnan(confidence) & ~np.isnan(err_s)
    c, e = confidence[ok], err_s[ok] * 1000
    order = np.argsort(c, kind="stable")
    lines = [f"{'decile':>6s} {'confidence':>13s} {'median ms':>9s} {'p95 ms':>8s} {'max ms':>8s}"]
    for k, part in enumerate(np.array_split(order, 10)):
        lines.append(f"{k + 1:6d} {c[part].min():6.3f}-{c[part].max():5.3f} {np.median(e[part]):9.1f} "
                     f"{np.percentile(e[part], 95):8.1f} {e[part].max():8.1f}")
    return lines


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--clips", default=",".join(SOURCES))
    parser.add_argument("--easy", action="store_true", help="mild distortions instead of hard ones")
    parser.add_argument("--no-constraints", action="store_true", help="skip the constraint table")
    args = parser.parse_args()
    if not MOCAP.is_dir():
        print(f"no mocap data at {MOCAP}", file=sys.stderr)
        return 2
    frame_ms = 1000 / BODY_FPS
    rows, failures = [], 0
    constraint_rows, all_conf, all_err = [], [], []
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
            all_conf.append(np.array([np.nan if v is None else v for v in result.alignment["confidence"]], float))
            all_err.append(pair.motion_time_error(hand_t * pair.hand.fps))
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
            if not args.no_constraints:
                constraint_rows.append((case, *constraint_case(pair, hand_t * pair.hand.fps)))
            print(f"{'':28s} -> target {'met' if ok else 'MISSED'}; better than every baseline (p95): "
                  f"{'yes' if beats else 'NO'}  settings {pair.settings}")
            sys.stdout.flush()
    print(f"\n{len(rows) - failures}/{len(rows)} cases meet the target "
          f"(median <= {TARGET_MEDIAN_FRAMES} fr, p95 <= {TARGET_P95_FRAMES} fr, max <= {TARGET_MAX_MS:.0f} ms, beats baselines)")
    for name in names:
        p95s = [r[1][name][1] for r in rows]
        meds = [r[1][name][0] for r in rows]
        print(f"  {name:14s} mean of medians {np.nanmean(meds):7.1f} ms, mean of p95 {np.nanmean(p95s):7.1f} ms")
    maxes = [r[1]["handsplice"][2] for r in rows]
    print(f"  handsplice     frames over {TARGET_MAX_MS:.0f} ms: in {sum(m > TARGET_MAX_MS for m in maxes)} of {len(rows)} "
          f"cases; worst {max(maxes):.1f} ms")
    if constraint_rows:
        print("\nConstraints: a pin on the true match (30% in) and one 8 hand frames off it (65% in); error away "
              "from the offset pin (outside +-0.5 s), without and with the pins, and the largest pin miss")
        print(f"{'case':28s} {'median ms':>9s} {'pinned':>7s} {'p95 ms':>8s} {'pinned':>7s} {'pin miss (hand fr)':>19s}")
        for case, free, pinned, miss in constraint_rows:
            print(f"{case:28s} {free[0]:9.1f} {pinned[0]:7.1f} {free[1]:8.1f} {pinned[1]:7.1f} {miss:19.2g}")
        print(f"{'mean':28s} {np.mean([r[1][0] for r in constraint_rows]):9.1f} "
              f"{np.mean([r[2][0] for r in constraint_rows]):7.1f} {np.mean([r[1][1] for r in constraint_rows]):8.1f} "
              f"{np.mean([r[2][1] for r in constraint_rows]):7.1f}")
    print("\nError by decile of the alignment's confidence (all cases pooled)")
    for line in confidence_table(np.concatenate(all_conf), np.concatenate(all_err)):
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
