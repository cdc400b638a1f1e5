"""Banded DTW with symmetric1 steps, in numba.

Rows i are body frames (n), columns j hand frames (m). A band (lo, hi) lets row i use columns
lo[i] <= j < hi[i]. Everything lives packed row after row (cell (i, j) at offs[i] + j - lo[i],
offs = cumulative row widths), so memory is O(cells in band), never O(n*m): long takes under a
narrow band cost megabytes, not gigabytes. Local costs are computed one row at a time from the
feature arrays into a scratch row, so no cost matrix exists unless a caller asks for one.

Recurrence (symmetric1): D[i, j] = c[i, j] + min(D[i-1, j], D[i, j-1], D[i-1, j-1]).
Fixed ends: the path runs from (0, 0) to (n-1, m-1). open_begin: it may start at any column of
row 0; open_end: it may end at any column of row n-1 (the hand clip has extra lead-in/out; every
body row is always matched).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from handsplice.errors import ConstraintError

METRICS = {"sqeuclidean": 0, "euclidean": 1, "l1": 2, "quat_angle": 3}


@dataclass(frozen=True)
class DTWResult:
    distance: float  # sum of local costs along the path
    path: np.ndarray  # (K, 2) int64 (row, col), from start to end
    cells: int  # cells in the band (work done), for ns/cell figures


def full_band(n: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    return np.zeros(n, np.int64), np.full(n, m, np.int64)


def band_offsets(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Start of each row in the packed layout; offs[-1] is the number of cells."""
    offs = np.zeros(len(lo) + 1, np.int64)
    np.cumsum(hi - lo, out=offs[1:])
    return offs


def check_band(lo, hi, n: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    """The band as int64 arrays, after checking its shape; an empty row is a ConstraintError."""
    lo = np.ascontiguousarray(lo, dtype=np.int64)
    hi = np.ascontiguousarray(hi, dtype=np.int64)
    if lo.shape != (n,) or hi.shape != (n,):
        raise ValueError(f"band must be two arrays of length n={n}, got {lo.shape} and {hi.shape}")
    if n == 0 or m == 0:
        raise ValueError(f"DTW needs at least one frame on each side, got n={n}, m={m}")
    if lo.min() < 0 or hi.max() > m:
        raise ValueError(f"band columns must lie in [0, {m}]")
    empty = np.flatnonzero(lo >= hi)
    if empty.size:
        i = int(empty[0])
        raise ConstraintError(f"the search band is empty at body row {i} (columns [{lo[i]}, {hi[i]}))")
    return lo, hi


def unpack_band(packed: np.ndarray, lo: np.ndarray, hi: np.ndarray, m: int, fill: float = np.inf) -> np.ndarray:
    """Dense (n, m) copy of a packed band array, `fill` outside the band (plots, small tests)."""
    lo = np.asarray(lo, np.int64)
    hi = np.asarray(hi, np.int64)
    offs = band_offsets(lo, hi)
    widths = hi - lo
    out = np.full((len(lo), m), fill, dtype=np.float64)
    rows = np.repeat(np.arange(len(lo)), widths)
    cols = np.arange(offs[-1]) - np.repeat(offs[:-1] - lo, widths)
    out[rows, cols] = packed
    return out


# ---------------------------------------------------------------------------------------------
# kernels


@njit(cache=True, nogil=True)
def _row_cost(x, yt, i, jlo, jhi, metric, out):
    """out[k] = cost(x[i], y[jlo + k]); y is given transposed (d, m) so the loops over k are
    contiguous and vectorise. (Zero-based slices matter: with jlo + k indices numba's
    negative-index handling stays in the loop and makes it 2-3x slower.)"""
    w = jhi - jlo
    d = x.shape[1]
    if metric == 3:  # quat_angle
        xv = x[i, 0]
        yr = yt[0, jlo:jhi]
        for k in range(w):
            out[k] = xv * yr[k]
        for t in range(1, d):
            xv = x[i, t]
            yr = yt[t, jlo:jhi]
            for k in range(w):
                out[k] += xv * yr[k]
        for k in range(w):
            a = abs(out[k])
            out[k] = 2.0 * np.arccos(a if a < 1.0 else 1.0)
    elif metric == 2:  # l1
        xv = x[i, 0]
        yr = yt[0, jlo:jhi]
        for k in range(w):
            out[k] = abs(xv - yr[k])
        for t in range(1, d):
            xv = x[i, t]
            yr = yt[t, jlo:jhi]
            for k in range(w):
                out[k] += abs(xv - yr[k])
    else:  # sqeuclidean, euclidean
        xv = x[i, 0]
        yr = yt[0, jlo:jhi]
        for k in range(w):
            e = xv - yr[k]
            out[k] = e * e
        for t in range(1, d):
            xv = x[i, t]
            yr = yt[t, jlo:jhi]
            for k in range(w):
                e = xv - yr[k]
                out[k] += e * e
        if metric == 1:
            for k in range(w):
                out[k] = np.sqrt(out[k])


@njit(cache=True, nogil=True)
def _edge_cell(D, po, pl, ph, j, left):
    """min over the three predecessors of (i, j) when some may lie outside row i-1's band."""
    best = left
    if pl <= j < ph:
        v = D[po + j - pl]
        if v < best:
            best = v
    if pl <= j - 1 < ph:
        v = D[po + j - 1 - pl]
        if v < best:
            best = v
    return best


@njit(cache=True, nogil=True)
def _dp_row(D, offs, lo, hi, i, crow, open_begin):
    """Fill row i of the packed accumulated cost D, given its local costs crow."""
    o = offs[i]
    rl = lo[i]
    rh = hi[i]
    if i == 0:
        # D[0, j] = c + D[0, j-1] from a virtual 0 before the start (fixed: only if lo[0] == 0);
        # open begin may also start afresh at any column: c + min(D[0, j-1], 0).
        left = 0.0 if (open_begin or rl == 0) else np.inf
        for j in range(rl, rh):
            if open_begin and left > 0.0:
                left = 0.0
            left = crow[j - rl] + left
            D[o + j - rl] = left
        return
    po = offs[i - 1]
    pl = lo[i - 1]
    ph = hi[i - 1]
    a = max(rl, pl + 1)  # [a, b): all three predecessors inside the band
    b = min(rh, ph)
    left = np.inf
    for j in range(rl, min(a, rh)):
        left = crow[j - rl] + _edge_cell(D, po, pl, ph, j, left)
        D[o + j - rl] = left
    if b > a:  # the hot loop; zero-based slices keep index fix-ups out of it
        prev = D[po + a - 1 - pl:po + b - pl]  # row i-1, columns a-1 .. b-1
        cur = D[o + a - rl:o + b - rl]
        c = crow[a - rl:b - rl]
        for k in range(b - a):
            u = prev[k + 1]
            g = prev[k]
            best = u if u < g else g
            if left < best:
                best = left
            left = c[k] + best
            cur[k] = left
    for j in range(max(a, b), rh):
        left = crow[j - rl] + _edge_cell(D, po, pl, ph, j, left)
        D[o + j - rl] = left


@njit(cache=True, nogil=True)
def _forward_features(x, yt, lo, hi, offs, metric, open_begin, D, buf):
    for i in range(lo.shape[0]):
        _row_cost(x, yt, i, lo[i], hi[i], metric, buf)
        _dp_row(D, offs, lo, hi, i, buf, open_begin)


@njit(cache=True, nogil=True)
def _forward_packed(cost, lo, hi, offs, open_begin, D):
    for i in range(lo.shape[0]):
        _dp_row(D, offs, lo, hi, i, cost[offs[i]:offs[i + 1]], open_begin)


@njit(cache=True, nogil=True)
def _band_cost(x, yt, lo, hi, offs, metric, out):
    for i in range(lo.shape[0]):
        _row_cost(x, yt, i, lo[i], hi[i], metric, out[offs[i]:offs[i + 1]])


@njit(cache=True, nogil=True)
def _backtrack(D, offs, lo, hi, jend, open_begin):
    """Walk back from (n-1, jend) to the start along the cheapest predecessor (ties: diagonal,
    then vertical, then horizontal), reading D only: no direction matrix is stored."""
    n = lo.shape[0]
    path = np.empty((n + jend + 1, 2), np.int64)
    i = n - 1
    j = jend
    k = 0
    while True:
        path[k, 0] = i
        path[k, 1] = j
        k += 1
        if i == 0:
            if j > lo[0]:
                # fixed begin: row 0 is only reached from its left; open begin: from the left
                # only where that was cheaper than starting afresh (mirrors _dp_row)
                if not open_begin or D[offs[0] + j - 1 - lo[0]] < 0.0:
                    j -= 1
                    continue
            break
        pl = lo[i - 1]
        ph = hi[i - 1]
        g = np.inf
        u = np.inf
        lf = np.inf
        if pl <= j - 1 < ph:
            g = D[offs[i - 1] + j - 1 - pl]
        if pl <= j < ph:
            u = D[offs[i - 1] + j - pl]
        if j - 1 >= lo[i]:
            lf = D[offs[i] + j - 1 - lo[i]]
        if g <= u and g <= lf:
            i -= 1
            j -= 1
        elif u <= lf:
            i -= 1
        else:
            j -= 1
    return path[:k][::-1].copy()


# ---------------------------------------------------------------------------------------------
# public API


def _features(a, name: str) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2:
        raise ValueError(f"{name} must be (frames,) or (frames, d), got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} contains NaN or inf")
    return np.ascontiguousarray(a)


def _metric_code(metric: str, d: int) -> int:
    try:
        code = METRICS[metric]
    except KeyError:
        raise ValueError(f"unknown metric {metric!r}; expected one of {sorted(METRICS)}") from None
    if code == 3 and d != 4:
        raise ValueError(f"quat_angle needs (frames, 4) quaternions, got d={d}")
    return code


def _prepare(x, y, lo, hi, metric):
    x = _features(x, "x")
    y = _features(y, "y")
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"x and y must have the same feature dimension, got {x.shape[1]} and {y.shape[1]}")
    code = _metric_code(metric, x.shape[1])
    lo, hi = check_band(lo, hi, len(x), len(y))
    return x, np.ascontiguousarray(y.T), lo, hi, code


def band_cost(x, y, lo, hi, metric: str = "sqeuclidean") -> np.ndarray:
    """Local costs of every band cell, packed (length = cells in band)."""
    x, yt, lo, hi, code = _prepare(x, y, lo, hi, metric)
    offs = band_offsets(lo, hi)
    out = np.empty(offs[-1], np.float64)
    _band_cost(x, yt, lo, hi, offs, code, out)
    return out


def _finish(D, offs, lo, hi, m, open_begin, open_end) -> DTWResult:
    n = len(lo)
    last = D[offs[n - 1]:offs[n]]
    if open_end:
        jend = int(lo[n - 1] + np.argmin(last))  # first minimum: least extra hand lead-out
    else:
        jend = m - 1
        if not lo[n - 1] <= jend < hi[n - 1]:
            raise ConstraintError(f"the search band does not contain the fixed end ({n - 1}, {m - 1})")
    distance = float(D[offs[n - 1] + jend - lo[n - 1]])
    if not np.isfinite(distance):
        raise ConstraintError(_unreachable_message(D, offs, lo, hi, open_begin))
    path = _backtrack(D, offs, lo, hi, jend, bool(open_begin))
    return DTWResult(distance=distance, path=path, cells=int(offs[-1]))


def _unreachable_message(D, offs, lo, hi, open_begin) -> str:
    if not open_begin and lo[0] != 0:
        return f"the search band does not contain the fixed start (0, 0) (row 0 starts at column {lo[0]})"
    row_min = np.minimum.reduceat(D, offs[:-1])
    unreachable = np.flatnonzero(~np.isfinite(row_min))
    if unreachable.size == 0:
        return f"no finite-cost path reaches the end in body row {len(lo) - 1}"
    i = int(unreachable[0])
    if i == 0:
        return "no finite-cost start in body row 0 of the search band"
    return (f"no warping path fits the search band: body row {i} (columns [{lo[i]}, {hi[i]})) cannot be "
            f"reached from row {i - 1} (columns [{lo[i - 1]}, {hi[i - 1]})) with steps (1,0), (0,1), (1,1)")


def dtw(x, y, lo, hi, metric: str = "sqeuclidean", open_begin: bool = False, open_end: bool = False) -> DTWResult:
    """Banded DTW of x (n, d) against y (m, d) (1-D arrays mean d = 1).

    metric: "sqeuclidean", "euclidean", "l1", or "quat_angle" (x, y unit quaternions (., 4);
    cost = rotation angle between them in radians, 2 arccos(min(1, |<x, y>|)), sign-blind)."""
    x, yt, lo, hi, code = _prepare(x, y, lo, hi, metric)
    offs = band_offsets(lo, hi)
    D = np.empty(offs[-1], np.float64)
    buf = np.empty(int((hi - lo).max()), np.float64)
    _forward_features(x, yt, lo, hi, offs, code, bool(open_begin), D, buf)
    return _finish(D, offs, lo, hi, yt.shape[1], open_begin, open_end)


def dtw_cost(cost, lo, hi, m: int, open_begin: bool = False, open_end: bool = False) -> DTWResult:
    """Banded DTW over caller-supplied local costs, packed like band_cost's output.

    `m` is the number of columns (the fixed end is (n-1, m-1)). inf marks a forbidden cell."""
    lo, hi = check_band(lo, hi, len(lo), m)
    offs = band_offsets(lo, hi)
    cost = np.ascontiguousarray(cost, dtype=np.float64)
    if cost.shape != (offs[-1],):
        raise ValueError(f"packed cost must have one value per band cell ({offs[-1]}), got shape {cost.shape}")
    if np.isnan(cost).any():
        raise ValueError("cost contains NaN")
    D = np.empty(offs[-1], np.float64)
    _forward_packed(cost, lo, hi, offs, bool(open_begin), D)
    return _finish(D, offs, lo, hi, m, open_begin, open_end)


def warm_up() -> None:
    """Compile (or load from the numba cache) every kernel, so a worker's first job is not slow."""
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(4, 2)), rng.normal(size=(5, 2))
    lo, hi = full_band(4, 5)
    for metric in ("sqeuclidean", "l1"):
        dtw(x, y, lo, hi, metric=metric)
    q = rng.normal(size=(5, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    dtw(q[:4], q, lo, hi, metric="quat_angle", open_begin=True, open_end=True)
    dtw_cost(band_cost(x, y, lo, hi), lo, hi, 5, open_begin=True)
