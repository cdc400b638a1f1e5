"""From a DTW path to a smooth, strictly monotone warp body time -> hand time.

A staircase path would freeze the fingers for a frame and then jump; the warp is the path's
per-row mean column, smoothed, made strictly increasing, and then bent (monotonically, piecewise)
through every constraint so smoothing never undoes what the user pinned."""

from __future__ import annotations

import numpy as np
from scipy.linalg import solveh_banded
from scipy.ndimage import gaussian_filter1d

MIN_SLOPE = 1e-3  # hand samples per body sample: strictly increasing even through a hold


def path_to_columns(path: np.ndarray, n_rows: int) -> np.ndarray:
    """Mean matched column of every row (rows the path covers several times get their midpoint)."""
    sums = np.bincount(path[:, 0], weights=path[:, 1], minlength=n_rows)
    counts = np.bincount(path[:, 0], minlength=n_rows)
    return sums / np.maximum(counts, 1)


def smooth_monotone(columns: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian-smoothed and strictly increasing; the ends keep their values."""
    if len(columns) < 3:
        return columns.astype(float)
    smooth = gaussian_filter1d(columns.astype(float), sigma, mode="nearest") if sigma >= 0.1 else columns.astype(float)
    increments = np.maximum(np.diff(smooth), MIN_SLOPE)
    out = smooth[0] + np.concatenate([[0.0], np.cumsum(increments)])
    # Keep the overall span of the smoothed curve (a hold's minimum slope must not push the end out).
    span, got = smooth[-1] - smooth[0], out[-1] - out[0]
    if got > 0 and span > 0:
        out = smooth[0] + (out - out[0]) * (span / got)
    return out


def through_knots(warp: np.ndarray, knots: list[tuple[float, float, float]]) -> np.ndarray:
    """Bend `warp` (sampled at rows 0..n-1) so it passes each knot (row, lo, hi) within [lo, hi].

    Between consecutive knots the warp is remapped linearly in its own value, so it stays strictly
    increasing and keeps its shape; outside the first and last knot it is shifted."""
    if not knots:
        return warp
    rows = np.arange(len(warp), dtype=float)
    knots = sorted(knots)
    at = np.array([np.interp(r, rows, warp) for r, _, _ in knots])
    lo = np.maximum.accumulate(np.array([k[1] for k in knots]))  # a later knot cannot go lower
    hi = np.minimum.accumulate(np.array([k[2] for k in knots])[::-1])[::-1]  # nor an earlier higher
    target = np.maximum.accumulate(np.clip(at, lo, np.maximum(lo, hi)))  # nearest increasing choice
    out = warp.copy()
    first, last = knots[0][0], knots[-1][0]
    out[rows <= first] += target[0] - at[0]
    out[rows > last] += target[-1] - at[-1]
    for k in range(len(knots) - 1):
        r0, r1 = knots[k][0], knots[k + 1][0]
        inside = (rows >= r0) & (rows <= r1)
        if at[k + 1] > at[k]:
            scale = (target[k + 1] - target[k]) / (at[k + 1] - at[k])
            out[inside] = target[k] + (warp[inside] - at[k]) * scale
        else:
            out[inside] = target[k]
    return out


def confident_fit(columns: np.ndarray, confidence: np.ndarray, stiffness: float,
                  tempo: float | None = None, tempo_weight: float | np.ndarray = 0.0,
                  robust_iterations: int = 0, data_scale: float | None = None) -> np.ndarray:
    """Warp that follows `columns` where the match is well determined and bends smoothly where it
    is not: a weighted Whittaker smoother,
    argmin_w  sum c_i (w_i - columns_i)^2 + stiffness sum (w_{i+1} - 2 w_i + w_{i-1})^2
                                           + sum t_i (w_{i+1} - w_i - tempo)^2.

    Still or featureless stretches (a pose held in both clips, a quiet lead-in) then take their
    tempo from the confident matches around them, and (with a per-row `tempo_weight` t_i, heavy
    where confidence is low) far from any, the clips' mean tempo.

    `robust_iterations` reweightings (iteratively reweighted least squares) make both terms
    robust: the curvature penalty tends to |second difference| (L1), so a performer who stops and
    starts again keeps the warp's corners; and with `data_scale` (in columns), matches that stray
    far from the warp lose their pull (Cauchy), so a weak stretch matched to the wrong place
    cannot drag the warp there."""
    n = len(columns)
    if n < 4:
        return columns.astype(float)
    c = np.maximum(confidence.astype(float), 1e-9)
    tempo_band, tempo_rhs = np.zeros((3, n)), np.zeros(n)
    if tempo is not None and np.any(np.asarray(tempo_weight) > 0):
        t = np.broadcast_to(np.asarray(tempo_weight, dtype=float), (n,))[:-1]
        tempo_band = _first_difference_normal(t, n)
        tempo_rhs = np.zeros(n)
        tempo_rhs[:-1] -= t * tempo
        tempo_rhs[1:] += t * tempo
    curvature_weights = np.full(n - 2, float(stiffness))
    data = c
    fit = _solve(data, curvature_weights, tempo_band, data * columns + tempo_rhs)
    for _ in range(robust_iterations):
        curvature = np.abs(fit[:-2] - 2 * fit[1:-1] + fit[2:])
        scale = np.median(curvature) + 1e-9
        curvature_weights = stiffness * scale / (curvature + scale)
        data = c if data_scale is None else c / (1.0 + ((fit - columns) / data_scale) ** 2)
        fit = _solve(data, curvature_weights, tempo_band, data * columns + tempo_rhs)
    return fit


def _first_difference_normal(t: np.ndarray, n: int) -> np.ndarray:
    """D1^T diag(t) D1 in upper banded form (3, n): rows 2nd superdiagonal, 1st, main."""
    band = np.zeros((3, n))
    band[2, :-1] += t
    band[2, 1:] += t
    band[1, 1:] -= t
    return band


def _solve(data: np.ndarray, w: np.ndarray, extra: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """(diag(data) + D2^T diag(w) D2 + extra) x = rhs; the system is symmetric positive definite
    and pentadiagonal, so a banded Cholesky solves it in O(n) time and memory."""
    band = extra.copy()
    band[2] += data
    # each second difference k touches x_k, x_k+1, x_k+2 with (1, -2, 1)
    band[2, :-2] += w
    band[2, 1:-1] += 4 * w
    band[2, 2:] += w
    band[1, 1:-1] -= 2 * w  # (k, k+1)
    band[1, 2:] -= 2 * w  # (k+1, k+2)
    band[0, 2:] += w  # (k, k+2)
    return solveh_banded(band, rhs, lower=False, check_finite=False)
