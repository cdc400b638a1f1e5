"""Multi-resolution banded DTW, for bands too large to fill (long takes).

Pass 1's Sakoe-Chiba band is 0.3 x the longer clip: 20-minute takes at 30 fps make it ~780 M
cells. Instead: average the features over pairs of frames, solve the coarse problem (recursively,
until its band is small enough to solve exactly), project the coarse path onto the fine grid,
widen it by `radius` cells each way, and solve exactly inside that window intersected with the
caller's band (so constraints hold exactly). When the fine path touches the window's edge where
the caller's band would have allowed more, the optimum may lie outside: the window is re-centred
on the new path with twice the radius and solved again (a few times at most). The result is the
exact banded path whenever the optimum lies within the final window, which is the usual case
(bench/long_takes.py measures how often and by how much it differs); it can never be cheaper
than the exact one, since it searches a subset of the band.

Use `dtw_auto` where `dtw` would be called on a band that may be large: it runs `dtw` itself
below `max_cells` band cells, so short clips keep the exact result bit for bit.
"""

from __future__ import annotations

import numpy as np

from handsplice.align.band import with_constraints
from handsplice.align.dtw import DTWResult, check_band, dtw
from handsplice.errors import ConstraintError

EXACT_CELLS = 20_000_000  # bands up to this many cells run exact DTW (20 MB of directions, ~0.1 s)
RADIUS = 16  # fine cells each side of the projected coarse path
MAX_WIDENINGS = 3


def coarsen(a: np.ndarray) -> np.ndarray:
    """Means of consecutive pairs of frames (the last one alone when the count is odd)."""
    n = len(a)
    out = a[: n - n % 2].reshape(-1, 2, a.shape[1]).mean(axis=1)
    return np.vstack([out, a[-1:]]) if n % 2 else out


def coarse_band(lo: np.ndarray, hi: np.ndarray, mc: int) -> tuple[np.ndarray, np.ndarray]:
    """The band on the half-rate grid: coarse cell (I, J) is in it when any of its fine cells is."""
    starts = np.arange(0, len(lo), 2)
    clo = np.minimum.reduceat(lo, starts) // 2
    chi = np.minimum(-(-np.maximum.reduceat(hi, starts) // 2), mc)
    return clo.astype(np.int64), chi.astype(np.int64)


def projected_window(path: np.ndarray, n: int, m: int, radius: int, scale: int) -> tuple[np.ndarray, np.ndarray]:
    """Fine cells within `radius` rows and columns of the cells a path covers on a grid `scale`
    times coarser (scale 1: the path itself)."""
    rows, cols = path[:, 0], path[:, 1]
    nc = rows.max() + 1
    cmin = np.full(nc, np.iinfo(np.int64).max, np.int64)
    cmax = np.full(nc, -1, np.int64)
    np.minimum.at(cmin, rows, cols)
    np.maximum.at(cmax, rows, cols)
    fine = np.minimum(np.arange(n) // scale, nc - 1)
    plo = cmin[fine] * scale  # a monotone path covers every coarse row, so no gaps
    phi = np.minimum((cmax[fine] + 1) * scale, m)
    idx = np.arange(n)
    lo = np.clip(plo[np.maximum(idx - radius, 0)] - radius, 0, m - 1)
    hi = np.clip(phi[np.minimum(idx + radius, n - 1)] + radius, 1, m)
    return lo, hi


def _touches_edge(path, wlo, whi, lo, hi) -> bool:
    """Does the path run along an edge of the window where the band itself goes further?"""
    i, j = path[:, 0], path[:, 1]
    left = (j == wlo[i]) & (wlo[i] > lo[i])
    right = (j == whi[i] - 1) & (whi[i] < hi[i])
    return bool(left.any() or right.any())


def _solve_in_window(x, y, lo, hi, metric, open_begin, open_end, window, path_scale, radius):
    """Exact DTW inside (window around the guide path) & band, widened while the path rides the
    window's edge. Returns the result and the cells visited."""
    n, m = len(x), len(y)
    guide, scale = window, path_scale
    cells = 0
    for attempt in range(MAX_WIDENINGS + 1):
        wlo, whi = projected_window(guide, n, m, radius, scale)
        wlo, whi = np.maximum(wlo, lo), np.minimum(whi, hi)
        try:
            wlo, whi = with_constraints(wlo, whi, m=m, open_begin=open_begin, open_end=open_end)
        except ConstraintError:
            radius *= 2  # the projection missed a narrow part of the band: look wider
            continue
        result = dtw(x, y, wlo, whi, metric, open_begin, open_end)
        cells += result.cells
        if not _touches_edge(result.path, wlo, whi, lo, hi):
            return result, cells
        guide, scale = result.path, 1
        radius *= 2
    result = dtw(x, y, lo, hi, metric, open_begin, open_end)  # give up on windows: the whole band
    return result, cells + result.cells


def _multires(x, y, lo, hi, metric, open_begin, open_end, radius, exact_cells) -> tuple[DTWResult, int]:
    n, m = len(x), len(y)
    if int((hi - lo).sum()) <= exact_cells or min(n, m) < 4 * radius:
        result = dtw(x, y, lo, hi, metric, open_begin, open_end)
        return result, result.cells
    xc, yc = coarsen(x), coarsen(y)
    clo, chi = with_constraints(*coarse_band(lo, hi, len(yc)), m=len(yc), open_begin=open_begin, open_end=open_end)
    coarse, coarse_cells = _multires(xc, yc, clo, chi, metric, open_begin, open_end, radius, exact_cells)
    result, cells = _solve_in_window(x, y, lo, hi, metric, open_begin, open_end, coarse.path, 2, radius)
    return result, coarse_cells + cells


def dtw_multires(x, y, lo, hi, metric: str = "sqeuclidean", open_begin: bool = False, open_end: bool = False,
                 *, radius: int = RADIUS, exact_cells: int = EXACT_CELLS) -> DTWResult:
    """Like handsplice.align.dtw.dtw, by coarse-to-fine search; `cells` counts every level's work."""
    x = np.asarray(x, np.float64)
    y = np.asarray(y, np.float64)
    x = x[:, None] if x.ndim == 1 else x
    y = y[:, None] if y.ndim == 1 else y
    lo, hi = check_band(lo, hi, len(x), len(y))
    if radius < 1:
        raise ValueError(f"radius must be >= 1, got {radius}")
    lo, hi = with_constraints(lo, hi, m=len(y), open_begin=open_begin, open_end=open_end)
    result, cells = _multires(x, y, lo, hi, metric, bool(open_begin), bool(open_end), int(radius), int(exact_cells))
    return DTWResult(distance=result.distance, path=result.path, cells=cells)


def dtw_auto(x, y, lo, hi, metric: str = "sqeuclidean", open_begin: bool = False, open_end: bool = False,
             *, max_cells: int = EXACT_CELLS) -> DTWResult:
    """Exact banded DTW when the band has at most `max_cells` cells, multi-resolution otherwise.
    Same arguments and result as dtw."""
    cells = int(np.sum(np.asarray(hi, np.int64) - np.asarray(lo, np.int64)))
    if cells <= max_cells:
        return dtw(x, y, lo, hi, metric, open_begin, open_end)
    return dtw_multires(x, y, lo, hi, metric, open_begin, open_end, exact_cells=max_cells)
