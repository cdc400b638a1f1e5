"""How well each match is determined, and the warp fitted through the well-determined ones."""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d

from handsplice.align.settings import Settings
from handsplice.align.warp import MIN_SLOPE, Bound, confident_fit, path_to_columns


def row_distances(a: np.ndarray, b: np.ndarray, rows_b: np.ndarray, chunk: int = 8192) -> np.ndarray:
    """sum((a[i] - b[rows_b[i]])^2) for every row i, a chunk at a time (long takes)."""
    out = np.empty(len(a))
    for start in range(0, len(a), chunk):
        stop = start + chunk
        out[start:stop] = np.sum((a[start:stop] - b[rows_b[start:stop]]) ** 2, axis=1)
    return out


def self_change(f: np.ndarray, rate: float) -> np.ndarray:
    """How much each frame's features differ from those 33-133 ms around it, in the same clip."""
    change = np.zeros(len(f))
    shifts = [max(1, int(round(t * rate))) for t in (0.033, 0.066, 0.133)]
    for k in shifts:
        for sign in (-1, 1):
            change += row_distances(f, f, np.clip(np.arange(len(f)) + sign * k, 0, len(f) - 1))
    return change / (2 * len(shifts))


def sharpness(fb: np.ndarray, fh: np.ndarray, cols: np.ndarray, rate: float) -> np.ndarray:
    """How well a row's match is determined: both clips must be changing there (a still pose in
    either clip matches a whole stretch of the other equally well). Judged from each clip alone,
    so it is not fooled by the optimum always looking sharper than its neighbours."""
    j = np.clip(np.round(cols).astype(np.int64), 0, len(fh) - 1)
    return np.sqrt(self_change(fb, rate) * self_change(fh, rate)[j])


def subsample(fb: np.ndarray, fh: np.ndarray, columns: np.ndarray) -> np.ndarray:
    """Each row's match moved to the nearest point of the hand's feature curve, taken as
    piecewise linear between its samples: a DTW path lives on whole samples, the true match
    rarely does. A row matching its column exactly stays where it is (a clip aligned with itself
    is the identity), and the first and last columns may move only inwards."""
    m = len(fh)
    j = np.clip(np.round(columns).astype(np.int64), 0, m - 1)
    best = np.zeros(len(j))
    best_residual = row_distances(fb, fh, j)
    for step in (-1, 1):
        k = np.clip(j + step, 0, m - 1)
        offset, residual = _project(fb, fh, j, k)
        better = (k != j) & (residual < best_residual)
        best = np.where(better, step * offset, best)
        best_residual = np.where(better, residual, best_residual)
    return j + best


def _project(fb, fh, j, k, chunk: int = 8192) -> tuple[np.ndarray, np.ndarray]:
    """For every row i: the fraction t in [0, 1] of the segment fh[j] -> fh[k] nearest fb[i], and
    the squared distance left there."""
    t = np.empty(len(j))
    residual = np.empty(len(j))
    for start in range(0, len(j), chunk):
        sl = slice(start, start + chunk)
        a, d = fh[j[sl]], fh[k[sl]] - fh[j[sl]]
        g = fb[sl] - a
        dd = np.sum(d * d, axis=1)
        ts = np.clip(np.sum(g * d, axis=1) / np.maximum(dd, 1e-300), 0.0, 1.0)
        ts[dd <= 0] = 0.0
        t[sl] = ts
        residual[sl] = np.sum((g - ts[:, None] * d) ** 2, axis=1)
    return t, residual


def match_weights(fb, fh, path, n_rows, rate, s: Settings) -> tuple[np.ndarray, np.ndarray]:
    """Each row's sub-sample match and its weight in the warp fit (mean 1 over the clip)."""
    columns = subsample(fb, fh, path_to_columns(path, n_rows))
    weight = sharpness(fb, fh, columns, rate)
    if not weight.any():  # a clip that never moves: no match is better determined than another
        return columns, np.ones_like(weight)
    # weight = sharpness, the squared rate of change of the features: the inverse variance of a
    # match's position (a squared weight let slow but well-matched motion, as around a hold's
    # corners, count for nothing beside the smoother, which then rounded the corner) ...
    weight = weight / np.mean(weight)
    # ... except where the arms are still: there every column matches about equally well and the
    # DTW's tie-break places the whole stretch's matches together, so their errors do not average
    # out; under `still_sharpness` of the mean a match's weight falls off as its square, leaving
    # the stretch to the smoother, which continues the tempo of the well-matched motion beside it
    weight = weight * weight / (weight + s.still_sharpness)
    return columns, weight / np.mean(weight)


def fit_warp(fb, fh, path, n_rows, rate, s: Settings, prior: np.ndarray | None = None,
             bounds: list[Bound] = (), min_slope: float | np.ndarray = MIN_SLOPE,
             prior_weights: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Smooth monotone warp (hand grid column per body grid row) through the confident part of a
    DTW path, and exactly within every bound; `fb`, `fh` are soft-sign features on this grid,
    which say where the clips move. Where the matches are weak the warp follows `prior` (the
    previous pass, weighted per row by `prior_weights`: its own match weights) if given, else the
    tempo of the confident matches. Returns the warp, each row's sub-sample match (for
    match_confidence) and its weight (match_weights)."""
    columns, confidence = match_weights(fb, fh, path, n_rows, rate, s)
    matched = columns
    stiffness = s.stiffness * (rate / 60.0) ** 4  # second differences shrink with the rate squared
    scale = None if s.outlier_s is None else s.outlier_s * rate
    if prior is not None:
        weight = s.prior_weight if prior_weights is None else s.prior_weight * prior_weights
        total = confidence + weight
        # rows where neither pass weighs anything keep the prior's column (their weight stays ~0)
        columns = np.where(total > 0, (confidence * columns + weight * prior) / np.where(total > 0, total, 1.0), prior)
        fit = confident_fit(columns, total, stiffness, None, 0.0, s.robust_iterations, scale,
                            bounds, min_slope)
        return _finite(fit), matched, confidence
    rows = np.arange(n_rows, dtype=float)
    w = confidence / confidence.sum()
    r_mean, c_mean = w @ rows, w @ columns
    tempo = (w @ ((rows - r_mean) * (columns - c_mean))) / max(w @ (rows - r_mean) ** 2, 1e-9)  # confident slope
    tempo_prior = s.tempo_weight * (rate / 60.0) ** 2 / (1.0 + 20.0 * confidence)  # only where matches are weak
    fit = confident_fit(columns, confidence, stiffness, tempo, tempo_prior, s.robust_iterations, scale,
                        bounds, min_slope)
    return _finite(fit), matched, confidence


def _finite(fit: np.ndarray) -> np.ndarray:
    """A warp with a NaN in it would splice as garbage (every frame at hand frame 0): fail instead."""
    if not np.isfinite(fit).all():
        raise FloatingPointError("the warp fit produced non-finite values")
    return fit


CONFIDENCE_SCATTER_S = 0.012  # matches this far from the warp, on average, give confidence 0.5
CONFIDENCE_WINDOW_S = 0.1  # the average is Gaussian over this many seconds of body time
LOW_CONFIDENCE = 0.5  # below it for LOW_CONFIDENCE_MIN_S or more, a stretch is flagged
LOW_CONFIDENCE_MIN_S = 0.1


def match_confidence(matched: np.ndarray, warp: np.ndarray, rate: float, body_rows: np.ndarray) -> np.ndarray:
    """How much to trust the warp at each body frame, in [0, 1]: 1 / (1 + (r / 12 ms)^2), where r
    is how far the DTW's own matches lie from the fitted warp around that frame (hand-clip time,
    Gaussian mean over 0.1 s). Where the matches line up along the warp the data pinned it down;
    where they scatter (a still pose, a gesture the two takes perform differently, an ambiguous
    repeat) the warp is the smoother's interpolation and may be off (bench/accuracy.py measures
    the error by decile of this number)."""
    scatter = gaussian_filter1d(np.abs(matched - warp) / rate, CONFIDENCE_WINDOW_S * rate, mode="nearest")
    r = np.interp(body_rows, np.arange(len(warp)), scatter)
    return 1.0 / (1.0 + (r / CONFIDENCE_SCATTER_S) ** 2)


def low_confidence_stretches(confidence: np.ndarray, fps: float) -> list[list[int]]:
    """[first, last] body frames of the stretches below LOW_CONFIDENCE lasting at least
    LOW_CONFIDENCE_MIN_S (NaN, unmatched, frames are not flagged: nothing was matched there)."""
    low = np.nan_to_num(confidence, nan=1.0) < LOW_CONFIDENCE
    edges = np.diff(np.concatenate([[0], low.astype(np.int8), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    keep = (stops - starts + 1) >= max(1, int(round(LOW_CONFIDENCE_MIN_S * fps)))
    return [[int(a), int(b)] for a, b in zip(starts[keep], stops[keep])]
