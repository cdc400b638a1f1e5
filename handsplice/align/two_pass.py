"""The two-pass alignment of Majkowska et al. (SCA 2006), on arm tracks of both clips.

Pass 1 matches gesture phases: DTW over the signs (with dead zones) of the smoothed first and
second derivatives of the four markers, which survive a change of amplitude. Pass 2 aligns within
phases: DTW on the angle between the palms, in a narrow band around the pass-1 path. User
constraints are part of both bands. The capture frame of the hand session is found first, by a
DTW on rotation-invariant features and the directions of the matched arms (frames.py).
Beyond the paper: pass 1 also compares normalised orientations, pass 2 compares orientations and
wrist angles beside the palm angle, and the warp is fitted through the confident matches only
(confidence.py); README.md says why."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from handsplice.align import band as bands
from handsplice.align.confidence import fit_warp, match_confidence
from handsplice.align.constraints import Knot, check_feasible, fit_bounds, knots, slope_floor
from handsplice.align.dtw import band_cost, band_offsets, dtw_cost
from handsplice.align.features import ArmTrack, rotated
from handsplice.align.frames import find_capture_rotation, match_rotation
from handsplice.align.grid import constraint_band, grid_rate, pass1_band
from handsplice.align.multires import dtw_auto
from handsplice.align.settings import Settings, TimeConstraints
from handsplice.align.signals import common_markers, pass1_cost_features, pass2_features, resampled, soft_signs
from handsplice.align.warp import path_to_columns
from handsplice.errors import ConstraintError

__all__ = ["Alignment", "PassResult", "Settings", "TimeConstraints", "align", "pass1_features"]


@dataclass
class PassResult:
    fps: float
    distance: float
    path: np.ndarray  # (K, 2) rows body grid, cols hand grid
    lo: np.ndarray
    hi: np.ndarray
    n_rows: int
    n_cols: int


@dataclass
class Alignment:
    hand_time_for_body_frame: np.ndarray  # (n_body,) seconds into the hand clip; NaN where unmatched
    unmatched: np.ndarray  # (n_body,) bool: body frames an open end leaves without a hand moment
    confidence: np.ndarray  # (n_body,) trust in the warp at each body frame, [0, 1]; NaN where unmatched
    capture_rotation: Rotation  # hand capture frame -> body torso frame
    pass1: PassResult
    pass2: PassResult
    sides: list[str]


def _pass1_dtw(body_f, hand_f, lo, hi, s: Settings):
    return dtw_auto(body_f, hand_f, lo, hi, metric="l1", open_begin=s.open_ends, open_end=s.open_ends)


def pass1_features(body: list[ArmTrack], hand: list[ArmTrack], n_body: int, n_hand: int,
                   rotation: Rotation, rate: float, s: Settings) -> tuple[np.ndarray, np.ndarray]:
    """Pass-1 features (signs and orientations) of both clips on a grid of `rate`; the hand's
    tracks are in their capture frame, turned by `rotation`."""
    body, hand = common_markers(body, hand)
    hand = [rotated(t, rotation) for t in hand]
    b, h = resampled(body, n_body, rate), resampled(hand, n_hand, rate)
    return pass1_cost_features(b, rate, s), pass1_cost_features(h, rate, s)


def _dense_path(columns: np.ndarray) -> np.ndarray:
    """A connected staircase through (i, round(columns[i])) for every row: each row covers the
    columns from the previous row's to its own."""
    cols = np.maximum.accumulate(np.round(columns).astype(np.int64))
    starts = np.concatenate([cols[:1], cols[:-1]])
    counts = cols - starts + 1
    within = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    return np.stack([np.repeat(np.arange(len(cols)), counts), np.repeat(starts, counts) + within], axis=1)


def _palm_offset(body: ArmTrack, hand: ArmTrack, path: np.ndarray) -> Rotation:
    """Constant rotation between the two rigs' palm frames, over matched frames."""
    pb = Rotation.from_quat(body.palm[path[:, 0]])
    ph = Rotation.from_quat(hand.palm[path[:, 1]])
    return (ph.inv() * pb).mean()


def align(body: list[ArmTrack], hand: list[ArmTrack], n_body: int, n_hand: int,
          constraints: TimeConstraints | None = None, settings: Settings | None = None) -> Alignment:
    """Hand-clip time for every body frame, from the two passes. The capture frame found first
    is refined from the finished alignment's matches, and the passes run again in it."""
    s = settings or Settings()
    c = constraints or TimeConstraints()
    body, hand = common_markers(body, hand)
    ks = knots(c, s.open_ends, (n_body - 1) / body[0].fps, (n_hand - 1) / hand[0].fps)
    check_feasible(ks, c)
    rotation = find_capture_rotation(body, hand, n_body, n_hand, ks, c, s)
    result = _two_passes(body, hand, n_body, n_hand, ks, c, s, rotation)
    for _ in range(s.capture_rounds - 1):
        matched = ~np.isnan(result.hand_time_for_body_frame)
        rows = np.flatnonzero(matched)
        cols = np.clip(np.round(result.hand_time_for_body_frame[rows] * hand[0].fps), 0, n_hand - 1).astype(np.int64)
        rotation = match_rotation(body, hand, np.stack([rows, cols], axis=1))
        result = _two_passes(body, hand, n_body, n_hand, ks, c, s, rotation)
    return result


def _two_passes(body, hand, n_body, n_hand, ks: list[Knot], c: TimeConstraints, s: Settings,
                rotation: Rotation) -> Alignment:
    hand = [rotated(t, rotation) for t in hand]
    body_fps = body[0].fps

    # Pass 1: phases, from the signs of the derivatives.
    rate1 = grid_rate(n_body, body_fps, s.coarse_fps)
    b1, h1 = resampled(body, n_body, rate1), resampled(hand, n_hand, rate1)
    f_body, f_hand = pass1_cost_features(b1, rate1, s), pass1_cost_features(h1, rate1, s)
    n1 = len(f_body)
    lo1, hi1 = pass1_band(n1, len(f_hand), s, ks, c, rate1)
    r1 = _pass1_dtw(f_body, f_hand, lo1, hi1, s)
    pass1 = PassResult(rate1, r1.distance, r1.path, lo1, hi1, n1, len(f_hand))

    # Pass 2: within phases, in a narrow band around pass 1.
    # 120 Hz, or the clips' own rate if lower; long takes come down towards 60 Hz to keep pass 2's
    # band (and its memory) bounded: fine_max_rows body rows at most, while that is above 60 Hz.
    duration = (n_body - 1) / body_fps
    rate2 = min(s.fine_fps, min(body_fps, hand[0].fps), max(s.fine_max_rows / max(duration, 1e-9), 2 * s.coarse_fps))
    rate2 = grid_rate(n_body, body_fps, rate2)
    b2, h2 = resampled(body, n_body, rate2), resampled(hand, n_hand, rate2)
    n2, m2 = b2[0].n_frames, h2[0].n_frames
    coarse_cols, _, coarse_weights = fit_warp(soft_signs(b1, rate1, s), soft_signs(h1, rate1, s), r1.path, n1,
                                              rate1, s, bounds=fit_bounds(ks, rate1, n1), min_slope=slope_floor(ks, rate1, n1))
    fine_cols = np.interp(np.arange(n2) / rate2 * rate1, np.arange(len(f_body)), coarse_cols) * rate2 / rate1
    h2 = _palms_matched(b2, h2, np.clip(np.round(fine_cols), 0, m2 - 1).astype(np.int64))
    span = slice(int(np.floor(max(fine_cols.min(), 0))), int(np.ceil(min(fine_cols.max(), m2 - 1))) + 1)
    fb, fh = pass2_features(b2, rate2, s), pass2_features(h2, rate2, s, span)
    # The band follows both the pass-1 warp and its raw path: the warp rounds the corner where a
    # performer stops, the path keeps it.
    radius = max(2, int(round(s.band_pass2_s * rate2)))
    raw_cols = np.interp(np.arange(n2) / rate2 * rate1, np.arange(len(f_body)),
                         path_to_columns(r1.path, len(f_body))) * rate2 / rate1
    lo_fit, hi_fit = bands.around_path(_dense_path(np.clip(fine_cols, 0, m2 - 1)), n2, m2, radius)
    lo_raw, hi_raw = bands.around_path(_dense_path(np.clip(raw_cols, 0, m2 - 1)), n2, m2, radius)
    lo2, hi2 = np.minimum(lo_fit, lo_raw), np.maximum(hi_fit, hi_raw)
    if not s.open_ends:  # the fixed corners, wherever the rows' mean columns put the band
        lo2[0], hi2[-1] = 0, m2
    lo2, hi2 = constraint_band(n2, m2, ks, c, rate2, lo2, hi2, s.open_ends)
    cost = _pass2_cost(b2, h2, fb, fh, lo2, hi2, s)
    r2 = dtw_cost(cost, lo2, hi2, m2, open_begin=s.open_ends, open_end=s.open_ends)
    pass2 = PassResult(rate2, r2.distance, r2.path, lo2, hi2, n2, m2)

    # pass 1's warp pulls only where pass 1's own matches were determined: in a stretch where
    # both clips are still it is a guess too, and the smoother's continuation of pass 2's
    # well-matched tempo is the better one
    prior_weights = np.interp(np.arange(n2) / rate2 * rate1, np.arange(n1), coarse_weights)
    columns, matched, _ = fit_warp(fb, fh, r2.path, n2, rate2, s, prior=fine_cols, prior_weights=prior_weights,
                                   bounds=fit_bounds(ks, rate2, n2, body_fps, n_body),
                                   min_slope=slope_floor(ks, rate2, n2))
    _check_honoured(columns, ks, rate2, n2, body_fps, n_body)
    hand_time, unmatched = _to_body_frames(columns, r2.path, n2, m2, rate2, n_body, body_fps, s)
    hand_time = np.clip(hand_time, 0.0, (n_hand - 1) / hand[0].fps)
    body_rows = np.arange(n_body) / body_fps * rate2
    confidence = _pinned_down(match_confidence(matched, columns, rate2, body_rows), ks, body_fps)
    hand_time[_unconstrained(unmatched, ks, body_fps)] = np.nan
    if s.open_ends:
        hand_time[_held_at_clip_ends(hand_time, (n_hand - 1) / hand[0].fps, ks, body_fps)] = np.nan
    confidence[np.isnan(hand_time)] = np.nan
    return Alignment(hand_time, unmatched, confidence, rotation, pass1, pass2, [t.side for t in body])


def _palms_matched(body: list[ArmTrack], hand: list[ArmTrack], cols: np.ndarray) -> list[ArmTrack]:
    """Hand tracks with each palm turned by the rigs' constant palm offset (found over the
    pass-1 matches), so the palm angle measures motion, not calibration."""
    matched = np.stack([np.arange(len(cols)), cols], axis=1)
    out = []
    for tb, th in zip(body, hand):
        offset = _palm_offset(tb, th, matched)
        out.append(ArmTrack(th.side, th.fps, th.markers, (Rotation.from_quat(th.palm) * offset).as_quat(), th.wrist))
    return out


def _pass2_cost(b2, h2, fb, fh, lo, hi, s: Settings) -> np.ndarray:
    """Palm angle (the paper's pass 2) plus the orientation features, each scaled to its median
    in the band, then measured from each row's best (_regret). Built in place, one side at a
    time: long takes have tens of millions of cells."""
    cost = band_cost(fb, fh, lo, hi, metric="sqeuclidean")
    cost *= (1 - s.palm_weight) / (_median(cost) + 1e-9)
    scale = s.palm_weight / (_palm_angle_median(b2, h2, lo, hi) + 1e-9)
    for tb, th in zip(b2, h2):
        side = band_cost(tb.palm, th.palm, lo, hi, metric="quat_angle")
        side *= scale
        cost += side
        del side
    return _regret(cost, lo, hi)


def _regret(cost: np.ndarray, lo: np.ndarray, hi: np.ndarray, rows: int = 4096) -> np.ndarray:
    """Each cell's cost above the best of its row, in place. The DTW sums its cells' costs, so
    with raw costs a path that visits fewer cells wins: where one performer pauses, the true path
    runs straight through the held frames (many cells in one row or column) and a path that
    shares the hold out diagonally over the frames around it is cheaper, a corner 100-200 ms
    off. Measured from each body frame's best match, cells near it cost about nothing however
    many the path takes."""
    offs = band_offsets(lo, hi)
    best = np.minimum.reduceat(cost, offs[:-1])
    for start in range(0, len(lo), rows):  # a row block at a time: long takes have tens of millions of cells
        stop = min(start + rows, len(lo))
        cost[offs[start]:offs[stop]] -= np.repeat(best[start:stop], hi[start:stop] - lo[start:stop])
    return cost


def _palm_angle_median(b2, h2, lo, hi, samples: int = 100_000) -> float:
    """Median over the band of the palm angles summed over the arms, from a fixed sample of cells."""
    rng = np.random.default_rng(0)
    rows = rng.integers(0, len(lo), samples)
    cols = lo[rows] + (rng.random(samples) * (hi[rows] - lo[rows])).astype(np.int64)
    total = np.zeros(samples)
    for tb, th in zip(b2, h2):
        dots = np.abs(np.sum(tb.palm[rows] * th.palm[cols], axis=1))
        total += 2 * np.arccos(np.minimum(dots, 1.0))
    return float(np.median(total))


def _median(x: np.ndarray) -> float:
    """Median of a large array from an even sample of it (scaling needs no more precision)."""
    step = max(1, len(x) // 200_000)
    return float(np.median(x[::step]))


def _to_body_frames(columns, path, n_rows, n_cols, rate, n_body, body_fps, s: Settings):
    """The fine-grid warp sampled at the body's frames, in hand seconds, and which body frames
    are unmatched: with open ends, those the path leaves on the hand clip's first or last sample
    (the hand take starts later or ends sooner than the body's)."""
    body_rows = np.arange(n_body) / body_fps * rate
    hand_time = np.interp(body_rows, np.arange(n_rows), columns) / rate
    unmatched = np.zeros(n_body, dtype=bool)
    if s.open_ends:
        first_rows = path[path[:, 1] == path[0, 1], 0]
        last_rows = path[path[:, 1] == path[-1, 1], 0]
        if path[0, 1] == 0 and first_rows.max() > 0:
            unmatched |= body_rows < first_rows.max()
        if path[-1, 1] == n_cols - 1 and last_rows.min() < n_rows - 1:
            unmatched |= body_rows > last_rows.min()
    return hand_time, unmatched


def _check_honoured(columns, ks: list[Knot], rate, n_rows, body_fps, n_body) -> None:
    """Every constraint holds in the finished warp, or the request is refused: never a silent
    best effort (the feasibility check in the user's units should leave nothing to refuse here)."""
    for knot, bound in zip(ks, fit_bounds(ks, rate, n_rows, body_fps, n_body)):
        value = float(bound.weights @ columns[bound.rows])
        slack = 1e-6 * (1 + abs(value))
        if knot.user and not bound.lo - slack <= value <= bound.hi + slack:
            raise ConstraintError("cannot be honoured together with the constraints near it (the warp is "
                                  "given per body frame, linear between frames): move it or give it a tolerance",
                                  where=knot.label)


def _pinned_down(confidence: np.ndarray, ks: list[Knot], body_fps: float, reach_s: float = 0.1) -> np.ndarray:
    """Confidence is full at an exact user pin (the user said so) and fades back over `reach_s`."""
    frames = np.arange(len(confidence)) / body_fps
    out = confidence.copy()
    for k in ks:
        if k.user and k.hand_hi - k.hand_lo < 1e-9:
            out = np.maximum(out, np.exp(-np.abs(frames - k.body_t) / reach_s))
    return out


def _held_at_clip_ends(hand_time: np.ndarray, hand_end: float, ks: list[Knot], body_fps: float) -> np.ndarray:
    """Body frames the warp holds at the hand clip's first frame before its last such frame, or
    at its last frame after the first such: moments the hand take does not reach (a constraint
    pinned a later body frame to the hand's first frame, say)."""
    out = np.zeros(len(hand_time), bool)
    start = np.flatnonzero(hand_time <= 1e-6)
    end = np.flatnonzero(hand_time >= hand_end - 1e-6)
    if len(start) > 1:
        out[start[:-1]] = True
    if len(end) > 1:
        out[end[1:]] = True
    user = [k.body_t * body_fps for k in ks if k.user]  # frames a constraint speaks for stay
    frames = np.arange(len(hand_time))
    out &= (frames < min(user, default=np.inf) - 1e-6) | (frames > max(user, default=-np.inf) + 1e-6)
    return out


def _unconstrained(unmatched: np.ndarray, ks: list[Knot], body_fps: float) -> np.ndarray:
    """Unmatched body frames no constraint speaks for: those before the first user knot in the
    leading unmatched run, and after the last one in the trailing run."""
    frames = np.arange(len(unmatched))
    lead = frames < (np.argmin(unmatched) if not unmatched.all() else len(unmatched))
    tail = ~lead & unmatched
    user = [k.body_t * body_fps for k in ks if k.user]
    first, last = min(user, default=np.inf), max(user, default=-np.inf)
    return (lead & unmatched & (frames < first - 1e-9)) | (tail & (frames > last + 1e-9))
