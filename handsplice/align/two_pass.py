"""The two-pass alignment of Majkowska et al. (SCA 2006), on arm tracks of both clips.

Pass 1 matches gesture phases: DTW over the signs (with dead zones) of the smoothed first and
second derivatives of the four markers, which survive a change of amplitude. Pass 2 aligns within
phases: DTW on the angle between the palms, in a narrow band around the pass-1 path. User
constraints are part of both bands. The capture frame of the hand session is found first, by a
coarse search and Procrustes refinement over the same pass-1 cost."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from handsplice.align import band as bands
from handsplice.align.dtw import band_cost, dtw_cost
from handsplice.align.multires import dtw_auto
from handsplice.align.features import (ArmTrack, dead_zone_signs, resample_track, rotated,
                                       smoothed_derivatives)
from handsplice.align.frames import procrustes_rotation
from handsplice.align.warp import confident_fit, path_to_columns, smooth_monotone, through_knots


@dataclass(frozen=True)
class Settings:
    search_fps: float = 15.0  # grid of the capture-frame search
    coarse_fps: float = 30.0  # grid of pass 1
    fine_fps: float = 120.0  # grid of pass 2 (capped by the clips' own rates)
    smooth_s: float = 0.04  # Gaussian sigma of the derivative filter, seconds
    pass1_value_weight: float = 2.0  # weight of normalised orientations beside the signs in pass 1
    dead_zone: float = 0.1  # derivative values under this fraction of their RMS have sign 0
    soft_sign: float = 0.3  # pass-2 phases: tanh(derivative / (soft_sign * RMS))
    palm_weight: float = 0.3  # share of the palm angle (the paper's pass-2 cost) in ours
    value_weight: float = 1.0  # weight of the normalised values beside the soft signs in pass 2
    wrist_weight: float = 0.5  # weight of the wrist angles among the pass-2 features
    band_pass1: float | None = None  # half-width, fraction of the longer clip (None: automatic)
    band_pass2_s: float = 0.25  # half-width around the pass-1 path, seconds
    stiffness: float = 3e3  # warp fit: resistance to tempo change where matches are weak (at 60 Hz)
    tempo_weight: float = 10.0  # warp fit: pull towards the mean tempo where nothing is matched
    refine_iterations: int = 2
    prior_weight: float = 0.05  # pass-2 fit: pull towards the pass-1 warp where matches are weak
    outlier_s: float | None = None  # warp fit: if set, matches this far (s) from the warp lose their pull
    robust_iterations: int = 3  # warp fit: reweightings that let the tempo change abruptly
    open_ends: bool = False


@dataclass(frozen=True)
class TimeConstraints:
    """Constraints in seconds of each clip: pins (body_t, hand_lo_t, hand_hi_t) and regions
    (body0_t, body1_t, hand0_t, hand1_t, tolerance_t), each with a label naming it."""

    pins: list[tuple[float, float, float]] = field(default_factory=list)
    pin_labels: list[str] = field(default_factory=list)
    regions: list[tuple[float, float, float, float, float]] = field(default_factory=list)
    region_labels: list[str] = field(default_factory=list)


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
    hand_time_for_body_frame: np.ndarray  # (n_body,) seconds into the hand clip
    unmatched: np.ndarray  # (n_body,) bool: body frames an open end leaves without a hand moment
    capture_rotation: Rotation  # hand capture frame -> body torso frame
    pass1: PassResult
    pass2: PassResult
    sides: list[str]


def grid_size(n_frames: int, fps: float, rate: float) -> int:
    return int(math.floor((n_frames - 1) / fps * rate + 1e-9)) + 1


def _grid_band(n, m, c: TimeConstraints, rate, lo, hi, open_ends) -> tuple[np.ndarray, np.ndarray]:
    """Intersect a band with the constraints expressed on a grid of `rate` samples per second."""
    def row(t):
        return int(min(max(round(t * rate), 0), n - 1))

    def cols(t0, t1):
        return int(min(max(math.floor(t0 * rate + 1e-9), 0), m - 1)), int(min(max(math.ceil(t1 * rate - 1e-9), 0), m - 1))

    pins = [(row(b), *cols(h0, h1)) for b, h0, h1 in c.pins]
    rects = []
    for b0, b1, h0, h1, tol in c.regions:
        rects.append((row(b0), row(b1), cols(h0, h0)[0], cols(h1, h1)[1], int(math.ceil(tol * rate - 1e-9))))
    return bands.with_constraints(lo, hi, pins, rects, m=m, open_begin=open_ends, open_end=open_ends,
                                  labels=list(c.pin_labels) + list(c.region_labels))


def _sign_features(tracks: list[ArmTrack], fps: float, s: Settings, rotation: Rotation | None = None) -> np.ndarray:
    """(F, D) ternary signs of the smoothed velocity and acceleration of every marker coordinate."""
    columns = []
    for track in tracks:
        t = track if rotation is None else rotated(track, rotation)
        x = t.markers.reshape(t.n_frames, -1)
        v, a = smoothed_derivatives(x, fps, s.smooth_s)
        columns += [dead_zone_signs(v, s.dead_zone), dead_zone_signs(a, s.dead_zone)]
    return np.hstack(columns)


def _orientation_values(tracks: list[ArmTrack]) -> np.ndarray:
    """Palm frame, forearm direction and wrist angles of every arm, normalised per clip."""
    columns = []
    for t in tracks:
        columns.append(Rotation.from_quat(t.palm).as_matrix().reshape(t.n_frames, -1))
        if t.markers.shape[1] == 4:
            forearm = t.markers[:, 0] - t.markers[:, 3]
            columns.append(forearm / (np.linalg.norm(forearm, axis=1, keepdims=True) + 1e-12))
        if t.wrist is not None:
            columns.append(t.wrist)
    return _znorm(np.hstack(columns))


def _pass1_cost_features(tracks: list[ArmTrack], rate: float, s: Settings) -> np.ndarray:
    """The paper's signs, and (weighted, L1 like them) the normalised orientations: signs say
    nothing while an arm is still, and a still arm at rest must not match a pose held mid-gesture."""
    signs = _sign_features(tracks, rate, s)
    if s.pass1_value_weight <= 0:
        return signs
    values = _orientation_values(tracks)
    return np.hstack([signs, s.pass1_value_weight * signs.shape[1] / values.shape[1] * values])


def _common_markers(body: list[ArmTrack], hand: list[ArmTrack]) -> tuple[list[ArmTrack], list[ArmTrack]]:
    """Drop the forearm marker from both clips when either lacks it."""
    k = min(min(t.markers.shape[1] for t in body), min(t.markers.shape[1] for t in hand))

    wrist = all(t.wrist is not None for t in body + hand)

    def cut(t):
        return ArmTrack(t.side, t.fps, t.markers[:, :k], t.palm, t.wrist if wrist else None)
    return [cut(t) for t in body], [cut(t) for t in hand]


def _resampled(tracks: list[ArmTrack], n_frames: int, rate: float) -> list[ArmTrack]:
    n = grid_size(n_frames, tracks[0].fps, rate)
    return [resample_track(t, rate, 0.0, n) for t in tracks]


def _pass1_band(n, m, s: Settings, c: TimeConstraints, rate) -> tuple[np.ndarray, np.ndarray]:
    radius_fraction = s.band_pass1 if s.band_pass1 is not None else 0.3
    radius = max(int(math.ceil(radius_fraction * max(n, m))), abs(n - m) + 2, 3)
    lo, hi = bands.sakoe_chiba(n, m, radius)
    return _grid_band(n, m, c, rate, lo, hi, s.open_ends)


def _pass1_dtw(body_f, hand_f, lo, hi, s: Settings):
    return dtw_auto(body_f, hand_f, lo, hi, metric="l1", open_begin=s.open_ends, open_end=s.open_ends)


def _znorm(x: np.ndarray) -> np.ndarray:
    return (x - x.mean(axis=0)) / (x.std(axis=0) + 1e-12)


def _invariant_features(tracks: list[ArmTrack], rate: float, s: Settings) -> np.ndarray:
    """Features no capture rotation changes: marker speeds, wrist flexion, the hands' distance."""
    columns = []
    for t in tracks:
        v, _ = smoothed_derivatives(t.markers.reshape(t.n_frames, -1), rate, s.smooth_s)
        columns.append(np.linalg.norm(v.reshape(t.n_frames, -1, 3), axis=2))
        columns.append(np.linalg.norm(t.markers[:, 2] - t.markers[:, -1], axis=1)[:, None])
    if len(tracks) == 2:
        columns.append(np.linalg.norm(tracks[0].markers[:, 0] - tracks[1].markers[:, 0], axis=1)[:, None])
    return _znorm(np.hstack(columns))


def _soft_signs(tracks: list[ArmTrack], rate: float, s: Settings) -> np.ndarray:
    """Signs of the derivatives made continuous: tanh(d / (k RMS)). Like the paper's signs they
    ignore amplitude; unlike them they locate a direction change within a frame."""
    columns = []
    for t in tracks:
        v, a = smoothed_derivatives(t.markers.reshape(t.n_frames, -1), rate, s.smooth_s)
        for d in (v, a):
            columns.append(np.tanh(d / (s.soft_sign * np.sqrt(np.mean(d * d, axis=0)) + 1e-12)))
    return np.hstack(columns)


def _match_rotation(b: list[ArmTrack], h: list[ArmTrack], path: np.ndarray) -> Rotation:
    body_points = np.concatenate([t.markers for t in b], axis=1)
    hand_points = np.concatenate([t.markers for t in h], axis=1)
    i, j = path[:, 0], path[:, 1]
    return procrustes_rotation(hand_points[j].reshape(-1, 3), body_points[i].reshape(-1, 3))


def find_capture_rotation(body: list[ArmTrack], hand: list[ArmTrack], n_body, n_hand,
                          c: TimeConstraints, s: Settings) -> Rotation:
    """DTW on rotation-invariant features gives matched frames, Procrustes on their markers the
    rotation; then DTW on the soft signs seen through it, and Procrustes again."""
    rate = s.search_fps
    b, h = _resampled(body, n_body, rate), _resampled(hand, n_hand, rate)
    lo, hi = _pass1_band(b[0].n_frames, h[0].n_frames, s, c, rate)
    ends = dict(open_begin=s.open_ends, open_end=s.open_ends)
    result = dtw_auto(_invariant_features(b, rate, s), _invariant_features(h, rate, s), lo, hi, "sqeuclidean", **ends)
    rotation = _match_rotation(b, h, result.path)
    body_f = _soft_signs(b, rate, s)
    for _ in range(s.refine_iterations):
        hand_f = _soft_signs([rotated(t, rotation) for t in h], rate, s)
        result = dtw_auto(body_f, hand_f, lo, hi, "sqeuclidean", **ends)
        rotation = _match_rotation(b, h, result.path)
    return rotation


def pass1_features(body: list[ArmTrack], hand: list[ArmTrack], n_body: int, n_hand: int,
                   rotation: Rotation, rate: float, s: Settings) -> tuple[np.ndarray, np.ndarray]:
    """Pass-1 sign features of both clips on a grid of `rate` (hand tracks in their capture frame)."""
    body, hand = _common_markers(body, hand)
    hand = [rotated(t, rotation) for t in hand]
    b, h = _resampled(body, n_body, rate), _resampled(hand, n_hand, rate)
    return _pass1_cost_features(b, rate, s), _pass1_cost_features(h, rate, s)


def _dense_path(columns: np.ndarray) -> np.ndarray:
    """A connected staircase through (i, round(columns[i])) for every row."""
    cols = np.maximum.accumulate(np.round(columns).astype(np.int64))
    cells = []
    prev = cols[0]
    for i, c in enumerate(cols):
        cells.extend((i, j) for j in range(prev, c + 1))
        prev = c
    return np.array(cells, dtype=np.int64)


def _palm_offset(body: ArmTrack, hand: ArmTrack, path: np.ndarray) -> Rotation:
    """Constant rotation between the two rigs' palm frames, over matched frames."""
    pb = Rotation.from_quat(body.palm[path[:, 0]])
    ph = Rotation.from_quat(hand.palm[path[:, 1]])
    return (ph.inv() * pb).mean()


def align(body: list[ArmTrack], hand: list[ArmTrack], n_body: int, n_hand: int,
          constraints: TimeConstraints | None = None, settings: Settings | None = None) -> Alignment:
    """Hand-clip time for every body frame, from the two passes."""
    s = settings or Settings()
    c = constraints or TimeConstraints()
    body, hand = _common_markers(body, hand)
    rotation = find_capture_rotation(body, hand, n_body, n_hand, c, s)
    hand = [rotated(t, rotation) for t in hand]

    # Pass 1: phases, from the signs of the derivatives.
    rate1 = s.coarse_fps
    b1, h1 = _resampled(body, n_body, rate1), _resampled(hand, n_hand, rate1)
    f_body, f_hand = _pass1_cost_features(b1, rate1, s), _pass1_cost_features(h1, rate1, s)
    lo1, hi1 = _pass1_band(len(f_body), len(f_hand), s, c, rate1)
    r1 = _pass1_dtw(f_body, f_hand, lo1, hi1, s)
    pass1 = PassResult(rate1, r1.distance, r1.path, lo1, hi1, len(f_body), len(f_hand))

    # Pass 2: within phases, in a narrow band around pass 1.
    rate2 = min(s.fine_fps, max(body[0].fps, hand[0].fps))
    b2, h2 = _resampled(body, n_body, rate2), _resampled(hand, n_hand, rate2)
    n2, m2 = b2[0].n_frames, h2[0].n_frames
    coarse_cols = _fit_warp(_soft_signs(b1, rate1, s), _soft_signs(h1, rate1, s), r1.path, len(f_body), rate1, s)
    fine_cols = np.interp(np.arange(n2) / rate2 * rate1, np.arange(len(f_body)), coarse_cols) * rate2 / rate1
    h2 = _palms_matched(b2, h2, np.clip(np.round(fine_cols), 0, m2 - 1).astype(np.int64))
    span = slice(int(np.floor(max(fine_cols.min(), 0))), int(np.ceil(min(fine_cols.max(), m2 - 1))) + 1)
    fb, fh = _pass2_features(b2, rate2, s), _pass2_features(h2, rate2, s, span)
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
    lo2, hi2 = _grid_band(n2, m2, c, rate2, lo2, hi2, s.open_ends)
    cost = _pass2_cost(b2, h2, fb, fh, lo2, hi2, s)
    r2 = dtw_cost(cost, lo2, hi2, m2, open_begin=s.open_ends, open_end=s.open_ends)
    pass2 = PassResult(rate2, r2.distance, r2.path, lo2, hi2, n2, m2)

    columns = _fit_warp(fb, fh, r2.path, n2, rate2, s, prior=fine_cols)
    hand_time, unmatched = _to_body_frames(columns, r2.path, n2, m2, rate2, n_body, body[0].fps, s)
    return Alignment(hand_time, unmatched, rotation, pass1, pass2, [t.side for t in body])


def _palms_matched(body: list[ArmTrack], hand: list[ArmTrack], cols: np.ndarray) -> list[ArmTrack]:
    """Hand tracks with each palm turned by the rigs' constant palm offset (found over the
    pass-1 matches), so the palm angle measures motion, not calibration."""
    matched = np.stack([np.arange(len(cols)), cols], axis=1)
    out = []
    for tb, th in zip(body, hand):
        offset = _palm_offset(tb, th, matched)
        out.append(ArmTrack(th.side, th.fps, th.markers, (Rotation.from_quat(th.palm) * offset).as_quat(), th.wrist))
    return out


def _pass2_features(tracks: list[ArmTrack], rate: float, s: Settings, matched: slice = slice(None)) -> np.ndarray:
    """Orientations, which do not depend on limb lengths: the forearm's direction and the palm
    frame (in the shared frame), and the wrist angles. Each as soft signs of its derivatives and
    as values normalised per clip (a gesture made larger keeps its normalised shape), with
    statistics over the `matched` frames only, so a lead-in the other clip lacks adds no bias."""
    columns = []
    for t in tracks:
        parts = [Rotation.from_quat(t.palm).as_matrix().reshape(t.n_frames, -1)]
        if t.markers.shape[1] == 4:
            forearm = t.markers[:, 0] - t.markers[:, 3]
            parts.append(forearm / (np.linalg.norm(forearm, axis=1, keepdims=True) + 1e-12))
        weights = [1.0] * len(parts)
        if t.wrist is not None:
            parts.append(t.wrist)
            weights.append(s.wrist_weight)
        for x, w in zip(parts, weights):
            v, a = smoothed_derivatives(x, rate, s.smooth_s)
            for d in (v, a):
                rms = np.sqrt(np.mean(d[matched] ** 2, axis=0))
                columns.append(w * np.tanh(d / (s.soft_sign * rms + 1e-12)))
            columns.append(s.value_weight * w * (x - x[matched].mean(axis=0)) / (x[matched].std(axis=0) + 1e-12))
    return np.hstack(columns)


def _pass2_cost(b2, h2, fb, fh, lo, hi, s: Settings) -> np.ndarray:
    """Palm angle (the paper's pass 2) plus the orientation features, each scaled to its median
    in the band. Built in place: long takes have tens of millions of cells here."""
    cost = band_cost(fb, fh, lo, hi, metric="sqeuclidean")
    cost *= (1 - s.palm_weight) / (_median(cost) + 1e-9)
    palm = None
    for tb, th in zip(b2, h2):
        side = band_cost(tb.palm, th.palm, lo, hi, metric="quat_angle")
        if palm is None:
            palm = side
        else:
            palm += side
            del side
    palm *= s.palm_weight / (_median(palm) + 1e-9)
    cost += palm
    return cost


def _median(x: np.ndarray) -> float:
    """Median of a large array from an even sample of it (scaling needs no more precision)."""
    step = max(1, len(x) // 200_000)
    return float(np.median(x[::step]))


def _row_distances(a: np.ndarray, b: np.ndarray, rows_b: np.ndarray, chunk: int = 8192) -> np.ndarray:
    """sum((a[i] - b[rows_b[i]])^2) for every row i, a chunk at a time (long takes)."""
    out = np.empty(len(a))
    for start in range(0, len(a), chunk):
        stop = start + chunk
        out[start:stop] = np.sum((a[start:stop] - b[rows_b[start:stop]]) ** 2, axis=1)
    return out


def _self_change(f: np.ndarray, rate: float) -> np.ndarray:
    """How much each frame's features differ from those 33-133 ms around it, in the same clip."""
    change = np.zeros(len(f))
    shifts = [max(1, int(round(t * rate))) for t in (0.033, 0.066, 0.133)]
    for k in shifts:
        for sign in (-1, 1):
            change += _row_distances(f, f, np.clip(np.arange(len(f)) + sign * k, 0, len(f) - 1))
    return change / (2 * len(shifts))


def _sharpness(fb: np.ndarray, fh: np.ndarray, cols: np.ndarray, rate: float) -> np.ndarray:
    """How well a row's match is determined: both clips must be changing there (a still pose in
    either clip matches a whole stretch of the other equally well). Judged from each clip alone,
    so it is not fooled by the optimum always looking sharper than its neighbours."""
    j = np.clip(np.round(cols).astype(np.int64), 0, len(fh) - 1)
    return np.sqrt(_self_change(fb, rate) * _self_change(fh, rate)[j])


def _subsample(fb: np.ndarray, fh: np.ndarray, columns: np.ndarray) -> np.ndarray:
    """Each row's match moved to the vertex of the parabola through the costs one column either
    side: a DTW path lives on whole samples, the true match rarely does."""
    j = np.clip(np.round(columns).astype(np.int64), 1, len(fh) - 2)
    c_minus, c0, c_plus = (_row_distances(fb, fh, j + k) for k in (-1, 0, 1))
    curvature = c_minus - 2 * c0 + c_plus
    delta = np.where(curvature > 1e-12, 0.5 * (c_minus - c_plus) / np.maximum(curvature, 1e-12), 0.0)
    return j + np.clip(delta, -1.0, 1.0)


def _fit_warp(fb, fh, path, n_rows, rate, s: Settings, prior: np.ndarray | None = None) -> np.ndarray:
    """Smooth monotone warp (hand grid column per body grid row) through the confident part of a
    DTW path; `fb`, `fh` are soft-sign features on this grid, which say where the clips move.
    Where the matches are weak the warp follows `prior` (the previous pass) if given, else the
    tempo of the confident matches."""
    columns = _subsample(fb, fh, path_to_columns(path, n_rows))
    confidence = _sharpness(fb, fh, columns, rate)
    confidence = (confidence / (np.mean(confidence) + 1e-12)) ** 2
    stiffness = s.stiffness * (rate / 60.0) ** 4  # second differences shrink with the rate squared
    if prior is not None:
        weight = s.prior_weight
        columns = (confidence * columns + weight * prior) / (confidence + weight)
        fit = confident_fit(columns, confidence + weight, stiffness, None, 0.0, s.robust_iterations,
                            None if s.outlier_s is None else s.outlier_s * rate)
        return smooth_monotone(fit, 0)
    rows = np.arange(n_rows, dtype=float)
    w = confidence / confidence.sum()
    r_mean, c_mean = w @ rows, w @ columns
    tempo = (w @ ((rows - r_mean) * (columns - c_mean))) / max(w @ (rows - r_mean) ** 2, 1e-9)  # confident slope
    tempo_prior = s.tempo_weight * (rate / 60.0) ** 2 / (1.0 + 20.0 * confidence)  # only where matches are weak
    fit = confident_fit(columns, confidence, stiffness, tempo, tempo_prior, s.robust_iterations,
                        None if s.outlier_s is None else s.outlier_s * rate)
    return smooth_monotone(fit, 0)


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


def pin_knots(c: TimeConstraints) -> list[tuple[float, float, float]]:
    """Every constraint as (body_t, hand_lo_t, hand_hi_t), region corners included."""
    knots = list(c.pins)
    for b0, b1, h0, h1, tol in c.regions:
        knots += [(b0, h0 - tol, h0 + tol), (b1, h1 - tol, h1 + tol)]
    return knots


def honour_constraints(hand_time: np.ndarray, unmatched: np.ndarray, body_fps: float, c: TimeConstraints,
                       fixed_end_t: float | None) -> np.ndarray:
    """Bend the warp (hand seconds per body frame) exactly through every constraint; with fixed
    ends, also through (first frame, 0) and (last frame, `fixed_end_t`). Unmatched body frames
    become NaN, except where a constraint says what they match."""
    knots = [(bt * body_fps, lo, hi) for bt, lo, hi in pin_knots(c)]
    if fixed_end_t is not None:
        knots += [(0.0, 0.0, 0.0), (len(hand_time) - 1.0, fixed_end_t, fixed_end_t)]
    out = through_knots(hand_time, knots)
    rows = np.arange(len(out))
    lead = rows < (np.argmin(unmatched) if not unmatched.all() else len(out))  # the leading run
    tail = ~lead & unmatched
    first = min((k[0] for k in knots), default=np.inf)
    last = max((k[0] for k in knots), default=-np.inf)
    out[(lead & unmatched & (rows < first)) | (tail & (rows > last))] = np.nan
    return out
