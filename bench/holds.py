"""Alignment error on clean pairs with holds: the same performance captured twice, differing only
in timing (tempo warp, a hold in each clip, frame rates, lead-in/out). Prints a table; with
--worst, the worst frames of each case and where they lie relative to the holds.

    python bench/holds.py [--seeds N] [--clips a,b] [--worst K]

Open endpoints run with the hand's lead-in and lead-out, fixed endpoints without them. Beside the
finished warp, the table gives the error of pass 2's raw path (per-row mean column) and of its
sub-sample matches, so an error can be traced to the search or to the fit; and how far the spliced
fingers are from the clip's own (degrees) on the frames over 100 ms, beside the p95 of the rest:
where both clips are still, motion time says little about what a viewer sees."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pairs import MOCAP, SOURCES, make_pair  # noqa: E402
from accuracy import finger_error_deg  # noqa: E402

from handsplice.align.warp import path_to_columns  # noqa: E402
from handsplice.pipeline import splice_motions  # noqa: E402

LIMIT_MS = 100.0


def holds(source_time: np.ndarray, fps: float) -> list[tuple[float, float]]:
    """(source time, own seconds) of each run where the clip's source time nearly stops."""
    slow = np.diff(source_time) * fps < 0.1
    edges = np.diff(np.concatenate([[0], slow.astype(np.int8), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return [(float(source_time[a]), (b - a) / fps) for a, b in zip(starts, stops) if b - a > 0.1 * fps]


def where(pair, frame: int) -> str:
    """A body frame's place relative to the holds: body hold by its own frames, hand hold by the
    body frame that shows the held moment."""
    fps = pair.body.fps
    t = pair.body_source_time
    out = []
    for s0, length in holds(t, fps):
        first = int(np.searchsorted(t, s0))
        last = first + int(round(length * fps))
        out.append(f"body hold [{first},{last}] {_offset(frame, first, last, fps)}")
    for s0, length in holds(pair.hand_source_time, pair.hand.fps):
        at = int(np.searchsorted(t, s0))
        out.append(f"hand hold ({length:.2f}s) at body {at} {_offset(frame, at, at, fps)}")
    return "; ".join(out)


def _offset(frame, first, last, fps) -> str:
    if frame < first:
        return f"{(frame - first) / fps * 1000:+.0f}ms before"
    if frame > last:
        return f"{(frame - last) / fps * 1000:+.0f}ms after"
    return "inside"


def case(clip: str, seed: int, endpoints: str, worst: int) -> tuple:
    pair = make_pair(clip, seed=seed, clean=True, lead_in_out=endpoints == "open")
    result = splice_motions(pair.body, pair.hand, options={"endpoints": endpoints})
    frames = np.array([np.nan if v is None else v for v in result.alignment["hand_frame_for_body_frame"]], float)
    err = pair.motion_time_error(frames) * 1000
    p2 = result.warps["both"].pass2
    rows = np.arange(pair.body.n_frames) / pair.body.fps * p2.fps
    raw = np.interp(rows, np.arange(p2.n_rows), path_to_columns(p2.path, p2.n_rows)) / p2.fps * pair.hand.fps
    raw_err = pair.motion_time_error(raw) * 1000
    raw_err[np.isnan(err)] = np.nan
    if worst:
        order = np.argsort(-np.nan_to_num(err, nan=-1))[:worst]
        for f in sorted(order):
            if err[f] > LIMIT_MS:
                print(f"    {clip}/s{seed}/{endpoints} frame {f}: {err[f]:.0f} ms (raw path {raw_err[f]:.0f} ms); "
                      f"{where(pair, int(f))}")
    fingers = finger_error_deg(pair, result.motion)
    over = err > LIMIT_MS
    finger = (float(fingers[over].max()) if over.any() else np.nan, float(np.percentile(fingers[~over], 95)))
    return _stats(err), _stats(raw_err), finger


def _stats(e):
    e = e[~np.isnan(e)]
    return float(np.median(e)), float(np.percentile(e, 95)), float(e.max()), int((e > LIMIT_MS).sum())


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--clips", default=",".join(SOURCES))
    parser.add_argument("--endpoints", default="open,fixed")
    parser.add_argument("--worst", type=int, default=0, help="print this many worst frames of each case")
    args = parser.parse_args()
    if not MOCAP.is_dir():
        print(f"no mocap data at {MOCAP}", file=sys.stderr)
        return 2
    print(f"{'case':34s} {'median ms':>9s} {'p95 ms':>7s} {'max ms':>7s} {'>100':>5s}   raw path: {'p95':>6s} {'max':>6s}"
          f"   fingers°: {'max >100':>8s} {'p95 rest':>8s}")
    rows, fingers_over = [], []
    for clip in args.clips.split(","):
        for seed in range(args.seeds):
            for endpoints in args.endpoints.split(","):
                fit, raw, finger = case(clip, seed, endpoints, args.worst)
                rows.append(fit)
                fingers_over.append(finger[0])
                print(f"{clip + '/s' + str(seed) + '/' + endpoints:34s} {fit[0]:9.1f} {fit[1]:7.1f} {fit[2]:7.1f} "
                      f"{fit[3]:5d}   {'':10s}{raw[1]:6.1f} {raw[2]:6.1f}   {'':10s}{finger[0]:8.2f} {finger[1]:8.2f}")
                sys.stdout.flush()
    print(f"\n{len(rows)} cases: mean of medians {np.mean([r[0] for r in rows]):.1f} ms, mean of p95 "
          f"{np.mean([r[1] for r in rows]):.1f} ms, worst {max(r[2] for r in rows):.1f} ms; frames over "
          f"{LIMIT_MS:.0f} ms in {sum(r[3] > 0 for r in rows)} cases ({sum(r[3] for r in rows)} frames); "
          f"fingers on those frames at most {np.nanmax(fingers_over + [0.0]):.2f}° off")
    return 0


if __name__ == "__main__":
    sys.exit(main())
