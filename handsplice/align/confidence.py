"""How well each match is determined, and the warp fitted through the well-determined ones."""

from __future__ import annotations

import numpy as np

from handsplice.align.settings import Settings
from handsplice.align.warp import confident_fit, path_to_columns, smooth_monotone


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
    """Each row's match moved to the vertex of the parabola through the costs one column either
    side: a DTW path lives on whole samples, the true match rarely does."""
    j = np.clip(np.round(columns).astype(np.int64), 1, len(fh) - 2)
    c_minus, c0, c_plus = (row_distances(fb, fh, j + k) for k in (-1, 0, 1))
    curvature = c_minus - 2 * c0 + c_plus
    delta = np.where(curvature > 1e-12, 0.5 * (c_minus - c_plus) / np.maximum(curvature, 1e-12), 0.0)
    return j + np.clip(delta, -1.0, 1.0)


def fit_warp(fb, fh, path, n_rows, rate, s: Settings, prior: np.ndarray | None = None) -> np.ndarray:
    """Smooth monotone warp (hand grid column per body grid row) through the confident part of a
    DTW path; `fb`, `fh` are soft-sign features on this grid, which say where the clips move.
    Where the matches are weak the warp follows `prior` (the previous pass) if given, else the
    tempo of the confident matches."""
    columns = subsample(fb, fh, path_to_columns(path, n_rows))
    confidence = sharpness(fb, fh, columns, rate)
    if not confidence.any():  # a clip that never moves: no match is better determined than another
        confidence = np.ones_like(confidence)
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
