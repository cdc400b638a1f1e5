"""Banded DTW with symmetric1 steps, in numba.

Rows i are body frames (n), columns j hand frames (m). A band (lo, hi) lets row i use columns
lo[i] <= j < hi[i]. Per-cell data lives packed row after row (cell (i, j) at offs[i] + j - lo[i],
offs = cumulative row widths), so memory is O(cells in band), never O(n*m), and only one byte per
cell: the step each cell took. Accumulated costs live in a ring of five rows, local costs are
computed a few rows at a time from the feature arrays, so no cost matrix exists unless a caller
asks for one. Long takes under a narrow band cost megabytes, not gigabytes.

Speed (bench/kernels.py): bands with rows of 48+ cells advance four rows together as a wavefront,
so four independent min+add chains overlap; it gives the same distance and path, bit for bit, as
the plain row-major loop. (An anti-diagonal kernel that beat both on d = 1-12 was slower than them
on the pipeline's own features, d = 4-78, and is gone.)

What the pipeline runs, and so all there is: dtw() with "sqeuclidean" (the capture-frame search)
and "l1" (pass 1, signs beside float orientations), and band_cost() with "sqeuclidean" and
"quat_angle" then dtw_cost() (pass 2).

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

METRICS = {"sqeuclidean": 0, "l1": 1, "quat_angle": 2}  # band_cost's; dtw() takes the first two
_ROWS = 4  # rows per wavefront step (1: plain row-major, the benchmarks' reference)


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


# ---------------------------------------------------------------------------------------------
# kernels
#
# The forward pass keeps only a ring of _RING rows of accumulated cost (the rows a step reads
# or writes) and one byte per band cell: which predecessor each cell took (0 diagonal, 1
# vertical, 2 horizontal, 3 start), with the same ties as reading D back would break them
# (diagonal, then vertical, then horizontal). An 8-byte D per cell would cost 8x the memory and,
# on large bands, about 1 ns per cell of page faults alone.

_RING = 5  # rows i-1 .. i+3 of a wavefront step
_WAVEFRONT_MIN_WIDTH = 48  # narrower rows go one at a time (bench/kernels.py)
_DIAG, _UP, _LEFT, _START = 0, 1, 2, 3


@njit(cache=True, nogil=True)
def _row_cost(x, yt, i, jlo, jhi, metric, out):
    """out[k] = cost(x[i], y[jlo + k]); y is given transposed (d, m) so the loops over k are
    contiguous and vectorise. (Zero-based slices matter: with jlo + k indices numba's
    negative-index handling stays in the loop and makes it 2-3x slower.)"""
    w = jhi - jlo
    d = x.shape[1]
    if metric == 2:  # quat_angle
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
    elif metric == 1:  # l1
        xv = x[i, 0]
        yr = yt[0, jlo:jhi]
        for k in range(w):
            out[k] = abs(xv - yr[k])
        for t in range(1, d):
            xv = x[i, t]
            yr = yt[t, jlo:jhi]
            for k in range(w):
                out[k] += abs(xv - yr[k])
    else:  # sqeuclidean
        if d >= 4:
            xa, xb, xc, xd = x[i, 0], x[i, 1], x[i, 2], x[i, 3]
            ya, yb, yc, yd = yt[0, jlo:jhi], yt[1, jlo:jhi], yt[2, jlo:jhi], yt[3, jlo:jhi]
            for k in range(w):
                e = xa - ya[k]
                acc = e * e
                e = xb - yb[k]
                acc += e * e
                e = xc - yc[k]
                acc += e * e
                e = xd - yd[k]
                out[k] = acc + e * e
            t = 4
        else:
            xv = x[i, 0]
            yr = yt[0, jlo:jhi]
            for k in range(w):
                e = xv - yr[k]
                out[k] = e * e
            t = 1
        while t + 4 <= d:  # four dimensions per pass over out (same order of additions)
            xa, xb, xc, xd = x[i, t], x[i, t + 1], x[i, t + 2], x[i, t + 3]
            ya, yb, yc, yd = yt[t, jlo:jhi], yt[t + 1, jlo:jhi], yt[t + 2, jlo:jhi], yt[t + 3, jlo:jhi]
            for k in range(w):
                e = xa - ya[k]
                acc = out[k] + e * e
                e = xb - yb[k]
                acc += e * e
                e = xc - yc[k]
                acc += e * e
                e = xd - yd[k]
                out[k] = acc + e * e
            t += 4
        for u in range(t, d):
            xv = x[i, u]
            yr = yt[u, jlo:jhi]
            for k in range(w):
                e = xv - yr[k]
                out[k] += e * e


@njit(cache=True, nogil=True)
def _pick(u, g, left):
    """Cheapest predecessor and its direction; ties: diagonal, then vertical, then horizontal.
    The value is two plain mins (the latency chain); the direction is read off it by equality,
    which keeps the compares off that chain."""
    ug = u if u < g else g
    best = left if left < ug else ug
    # arithmetic, not branches (ties are data-dependent); best <= g, u, so '>' means '!='
    ng = np.int64(g > best)
    step = ng + (ng & np.int64(u > best))  # 0 diagonal, 1 vertical, 2 horizontal
    return best, step


@njit(cache=True, nogil=True)
def _first_row(R, dirs, offs, lo, crow, open_begin):
    """Row 0: D[0, j] = c + D[0, j-1] from a virtual 0 before the start (fixed: only if
    lo[0] == 0); open begin may also start afresh at any column: c + min(D[0, j-1], 0)."""
    cur = R[0]
    left = 0.0 if (open_begin or lo[0] == 0) else np.inf
    for k in range(offs[1]):
        # the path came from the left unless it starts here (or, open begin, starting afresh
        # was no dearer than the left cell)
        dirs[k] = _LEFT if k > 0 and (not open_begin or left < 0.0) else _START
        if open_begin and left > 0.0:
            left = 0.0
        left = crow[k] + left
        cur[k] = left


@njit(cache=True, nogil=True)
def _row_span(R, dirs, offs, lo, hi, i, crow, j0, j1, left):
    """Columns [j0, j1) of row i >= 1 from local costs crow (crow[0] is column lo[i]);
    `left` is D[i, j0 - 1] (inf outside the band). Returns D[i, j1 - 1].

    Edge cells (some predecessor outside row i-1's band) are written inline here: calling a numba
    function that takes arrays costs tens of ns (reference counting), more than a narrow band's
    whole row."""
    cur = R[i % _RING]
    prv = R[(i - 1) % _RING]
    dr = dirs[offs[i]:offs[i + 1]]
    rl = lo[i]
    pl = lo[i - 1]
    ph = hi[i - 1]
    a = max(j0, pl + 1)  # [a, b): all three predecessors inside the band
    b = min(j1, ph)
    j = j0
    while j < j1:
        if j == a and b > a:  # the hot loop; zero-based slices keep index fix-ups out of it
            prev = prv[a - 1 - pl:b - pl]  # row i-1, columns a-1 .. b-1
            out = cur[a - rl:b - rl]
            c = crow[a - rl:b - rl]
            st = dr[a - rl:b - rl]
            for k in range(b - a):
                best, step = _pick(prev[k + 1], prev[k], left)
                left = c[k] + best
                out[k] = left
                st[k] = step
            j = b
            continue
        g = prv[j - 1 - pl] if pl <= j - 1 < ph else np.inf
        u = prv[j - pl] if pl <= j < ph else np.inf
        best, step = _pick(u, g, left)
        left = crow[j - rl] + best
        cur[j - rl] = left
        dr[j - rl] = step
        j += 1
    return left


@njit(cache=True, nogil=True)
def _rows4(R, dirs, offs, lo, hi, i, c0, c1, c2, c3):
    """Rows i .. i+3 (i >= 1) as a wavefront: step k fills column t0 + k - r of row i + r, so
    four independent min+add chains overlap instead of one waiting on its own latency; each row
    hands its two latest values to the row below in registers. Columns outside the common
    interior [t0, t1) (band edges) go through _row_span, in an order that respects dependencies."""
    t0 = max(lo[i], lo[i - 1] + 1)  # (no literal start values: each would compile _row_span again)
    t1 = min(hi[i], hi[i - 1])
    for r in range(1, 4):
        t0 = max(t0, max(lo[i + r], lo[i + r - 1] + 1) + r)
        t1 = min(t1, min(hi[i + r], hi[i + r - 1]) + r)
    if t1 - t0 < 16:  # no room for a wavefront (a band with steep edges): row by row
        for r in range(4):
            c = c0 if r == 0 else c1 if r == 1 else c2 if r == 2 else c3
            _row_span(R, dirs, offs, lo, hi, i + r, c, lo[i + r], hi[i + r], np.inf)
        return
    # prologue: row r up to column t0 - r - 1
    l0 = _row_span(R, dirs, offs, lo, hi, i, c0, lo[i], t0, np.inf)
    l1 = _row_span(R, dirs, offs, lo, hi, i + 1, c1, lo[i + 1], t0 - 1, np.inf)
    l2 = _row_span(R, dirs, offs, lo, hi, i + 2, c2, lo[i + 2], t0 - 2, np.inf)
    l3 = _row_span(R, dirs, offs, lo, hi, i + 3, c3, lo[i + 3], t0 - 3, np.inf)
    r0, r1, r2, r3 = lo[i], lo[i + 1], lo[i + 2], lo[i + 3]
    q0, q1, q2, q3 = R[i % _RING], R[(i + 1) % _RING], R[(i + 2) % _RING], R[(i + 3) % _RING]
    g0 = q0[t0 - 2 - r0]  # diagonal predecessors of the row below's first wavefront cell
    g1 = q1[t0 - 3 - r1]
    g2 = q2[t0 - 4 - r2]
    pl = lo[i - 1]
    prev = R[(i - 1) % _RING][t0 - 1 - pl:t1 - pl]  # row i-1, columns t0-1 .. t1-1
    d3 = q3[t0 - 3 - r3:t1 - 3 - r3]  # rows 0-2 pass their values on in registers only
    e0, e1, e2, e3 = c0[t0 - r0:t1 - r0], c1[t0 - 1 - r1:t1 - 1 - r1], c2[t0 - 2 - r2:t1 - 2 - r2], c3[t0 - 3 - r3:t1 - 3 - r3]
    s0 = dirs[offs[i] + t0 - r0:offs[i] + t1 - r0]
    s1 = dirs[offs[i + 1] + t0 - 1 - r1:offs[i + 1] + t1 - 1 - r1]
    s2 = dirs[offs[i + 2] + t0 - 2 - r2:offs[i + 2] + t1 - 2 - r2]
    s3 = dirs[offs[i + 3] + t0 - 3 - r3:offs[i + 3] + t1 - 3 - r3]
    for k in range(t1 - t0):
        b3, k3 = _pick(l2, g2, l3)
        b2, k2 = _pick(l1, g1, l2)
        b1, k1 = _pick(l0, g0, l1)
        b0, k0 = _pick(prev[k + 1], prev[k], l0)
        g2 = l2
        g1 = l1
        g0 = l0
        l3 = e3[k] + b3
        l2 = e2[k] + b2
        l1 = e1[k] + b1
        l0 = e0[k] + b0
        d3[k] = l3
        s0[k] = k0
        s1[k] = k1
        s2[k] = k2
        s3[k] = k3
    # the two last wavefront values of rows 0-2, which their epilogues and the rows below read
    q0[t1 - 1 - r0], q0[t1 - 2 - r0] = l0, g0
    q1[t1 - 2 - r1], q1[t1 - 3 - r1] = l1, g1
    q2[t1 - 3 - r2], q2[t1 - 4 - r2] = l2, g2
    # epilogue, top row first: row r from column t1 - r on
    _row_span(R, dirs, offs, lo, hi, i, c0, t1, hi[i], l0)
    _row_span(R, dirs, offs, lo, hi, i + 1, c1, t1 - 1, hi[i + 1], l1)
    _row_span(R, dirs, offs, lo, hi, i + 2, c2, t1 - 2, hi[i + 2], l2)
    _row_span(R, dirs, offs, lo, hi, i + 3, c3, t1 - 3, hi[i + 3], l3)


@njit(cache=True, nogil=True)
def _row_minima(R, offs, i, g, rowmin):
    """rowmin[i .. i+g-1] = minimum accumulated cost of those rows (a plain loop compiles in a
    fraction of the time numpy's .min() takes)."""
    for r in range(g):
        row = R[(i + r) % _RING]
        best = np.inf
        for k in range(offs[i + r + 1] - offs[i + r]):
            best = min(best, row[k])
        rowmin[i + r] = best


@njit(cache=True, nogil=True)
def _dp_rows(R, dirs, offs, lo, hi, i, g, buf, open_begin, rowmin):
    """DP of rows i .. i+g-1 (g = 1 or 4) from their local costs buf[0 .. g-1]. rowmin (length n,
    or empty to skip) receives each row's minimum, for error messages only."""
    if i == 0:
        _first_row(R, dirs, offs, lo, buf[0], open_begin)
    elif g == 4:
        _rows4(R, dirs, offs, lo, hi, i, buf[0], buf[1], buf[2], buf[3])
    else:
        _row_span(R, dirs, offs, lo, hi, i, buf[0], lo[i], hi[i], np.inf)
    if rowmin.shape[0] == lo.shape[0]:
        _row_minima(R, offs, i, g, rowmin)


@njit(cache=True, nogil=True)
def _wide4(lo, hi, i):
    """Are rows i .. i+3 all wide enough for the wavefront to repay its edge handling?"""
    return (hi[i] - lo[i] >= _WAVEFRONT_MIN_WIDTH and hi[i + 1] - lo[i + 1] >= _WAVEFRONT_MIN_WIDTH
            and hi[i + 2] - lo[i + 2] >= _WAVEFRONT_MIN_WIDTH and hi[i + 3] - lo[i + 3] >= _WAVEFRONT_MIN_WIDTH)


@njit(cache=True, nogil=True)
def _narrow_features(x, yt, lo, hi, offs, metric, buf, open_begin, dirs, R):
    """Row by row with nothing else in the loop (bands too narrow for the wavefront, or the
    row-major reference): a third less per-row overhead than going through the general loop."""
    for i in range(lo.shape[0]):
        _row_cost(x, yt, i, lo[i], hi[i], metric, buf[0])
        if i == 0:
            _first_row(R, dirs, offs, lo, buf[0], open_begin)
        else:
            _row_span(R, dirs, offs, lo, hi, i, buf[0], lo[i], hi[i], np.inf)


@njit(cache=True, nogil=True)
def _forward_features(x, yt, lo, hi, offs, metric, buf, open_begin, dirs, R, rows, rowmin):
    """Forward pass from float features: local costs of a step's rows, then their DP."""
    n = lo.shape[0]
    if rowmin.shape[0] == 0 and (rows == 1 or buf.shape[1] < _WAVEFRONT_MIN_WIDTH):
        _narrow_features(x, yt, lo, hi, offs, metric, buf, open_begin, dirs, R)
        return
    i = np.int64(0)  # not a literal 0, which would compile every kernel it reaches a second time
    while i < n:
        g = 4 if rows == 4 and i > 0 and i + 4 <= n and _wide4(lo, hi, i) else 1  # row 0 alone
        for r in range(g):
            _row_cost(x, yt, i + r, lo[i + r], hi[i + r], metric, buf[r])
        if g == 1 and i > 0 and rowmin.shape[0] == 0:  # narrow bands: one call deep (calls cost ~100 ns)
            _row_span(R, dirs, offs, lo, hi, i, buf[0], lo[i], hi[i], np.inf)
        else:
            _dp_rows(R, dirs, offs, lo, hi, i, g, buf, open_begin, rowmin)
        i += g


@njit(cache=True, nogil=True)
def _narrow_packed(cost, lo, hi, offs, open_begin, dirs, R):
    _first_row(R, dirs, offs, lo, cost[offs[0]:offs[1]], open_begin)
    for i in range(1, lo.shape[0]):
        _row_span(R, dirs, offs, lo, hi, i, cost[offs[i]:offs[i + 1]], lo[i], hi[i], np.inf)


@njit(cache=True, nogil=True)
def _forward_packed(cost, lo, hi, offs, open_begin, dirs, R, rows, rowmin):
    """Forward pass over caller-supplied packed local costs (rows are views, no copies)."""
    n = lo.shape[0]
    if rowmin.shape[0] == 0 and (rows == 1 or R.shape[1] < _WAVEFRONT_MIN_WIDTH):
        _narrow_packed(cost, lo, hi, offs, open_begin, dirs, R)
        return
    i = np.int64(0)  # not a literal 0, which would compile every kernel it reaches a second time
    while i < n:
        g = 4 if rows == 4 and i > 0 and i + 4 <= n and _wide4(lo, hi, i) else 1  # row 0 alone
        if g == 4:
            _rows4(R, dirs, offs, lo, hi, i, cost[offs[i]:offs[i + 1]], cost[offs[i + 1]:offs[i + 2]],
                   cost[offs[i + 2]:offs[i + 3]], cost[offs[i + 3]:offs[i + 4]])
        elif i == 0:
            _first_row(R, dirs, offs, lo, cost[offs[0]:offs[1]], open_begin)
        else:
            _row_span(R, dirs, offs, lo, hi, i, cost[offs[i]:offs[i + 1]], lo[i], hi[i], np.inf)
        if rowmin.shape[0] == n:
            _row_minima(R, offs, i, g, rowmin)
        i += g


@njit(cache=True, nogil=True)
def _band_cost(x, y, lo, hi, offs, metric, out, block):
    """Row by row, from a transposed copy of only the block of y's frames the band is in (the
    (d, m) copy of all of y would be as large as y: 160 MB for 20 minutes of pass-2 features)."""
    m = y.shape[0]
    width = block.shape[1]
    b0 = 0
    b1 = 0
    for i in range(lo.shape[0]):
        if lo[i] < b0 or hi[i] > b1:  # move the block to start at this row's first column
            b0 = lo[i]
            b1 = min(m, b0 + width)
            for j in range(b0, b1):
                for t in range(y.shape[1]):
                    block[t, j - b0] = y[j, t]
        _row_cost(x, block, i, lo[i] - b0, hi[i] - b0, metric, out[offs[i]:offs[i + 1]])


@njit(cache=True, nogil=True)
def _backtrack(dirs, offs, lo, jend):
    """Follow the stored directions back from (n-1, jend) to the start."""
    n = lo.shape[0]
    path = np.empty((n + jend + 1, 2), np.int64)
    i = n - 1
    j = jend
    k = 0
    while True:
        path[k, 0] = i
        path[k, 1] = j
        k += 1
        step = dirs[offs[i] + j - lo[i]]
        if step == _START:
            break
        if step == _DIAG:
            i -= 1
            j -= 1
        elif step == _UP:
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


def _metric_code(metric: str, d: int, allowed=tuple(METRICS)) -> int:
    if metric not in allowed:
        raise ValueError(f"unknown metric {metric!r}; expected one of {sorted(allowed)}")
    code = METRICS[metric]
    if metric == "quat_angle" and d != 4:
        raise ValueError(f"quat_angle needs (frames, 4) quaternions, got d={d}")
    return code


def _prepare(x, y, lo, hi, metric, allowed=tuple(METRICS)):
    x = _features(x, "x")
    y = _features(y, "y")
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"x and y must have the same feature dimension, got {x.shape[1]} and {y.shape[1]}")
    code = _metric_code(metric, x.shape[1], allowed)
    lo, hi = check_band(lo, hi, len(x), len(y))
    return x, y, lo, hi, code


def band_cost(x, y, lo, hi, metric: str = "sqeuclidean") -> np.ndarray:
    """Local costs of every band cell, packed (length = cells in band). metric: "sqeuclidean",
    "l1", or "quat_angle" (x, y unit quaternions (., 4); cost = rotation angle between them in
    radians, 2 arccos(min(1, |<x, y>|)), sign-blind)."""
    x, y, lo, hi, code = _prepare(x, y, lo, hi, metric)
    offs = band_offsets(lo, hi)
    out = np.empty(offs[-1], np.float64)
    width = int((hi - lo).max())
    block = np.empty((y.shape[1], min(len(y), max(4 * width, 4096))), np.float64)
    _band_cost(x, y, lo, hi, offs, code, out, block)
    return out




def _run(forward, args: tuple, lo, hi, offs, open_begin, open_end, m: int) -> DTWResult:
    """Forward pass, end cell, backtrack. forward(*args, open_begin, dirs, R, rows, rowmin) fills
    the directions and the ring of accumulated-cost rows."""
    n = len(lo)
    dirs = np.empty(offs[-1], np.uint8)
    R = np.empty((_RING, int((hi - lo).max())), np.float64)
    forward(*args, bool(open_begin), dirs, R, _ROWS, np.empty(0, np.float64))
    last = R[(n - 1) % _RING][:hi[n - 1] - lo[n - 1]]
    if open_end:
        jend = int(lo[n - 1] + np.argmin(last))  # first minimum: least extra hand lead-out
    else:
        jend = m - 1
        if not lo[n - 1] <= jend < hi[n - 1]:
            raise ConstraintError(f"the search band does not contain the fixed end ({n - 1}, {m - 1})")
    distance = float(last[jend - lo[n - 1]])
    if not np.isfinite(distance):
        rowmin = np.empty(n, np.float64)
        forward(*args, bool(open_begin), dirs, R, 1, rowmin)  # again, for row minima (errors only)
        raise ConstraintError(_unreachable_message(rowmin, lo, hi, open_begin))
    path = _backtrack(dirs, offs, lo, jend)
    return DTWResult(distance=distance, path=path, cells=int(offs[-1]))


def _unreachable_message(row_min, lo, hi, open_begin) -> str:
    if not open_begin and lo[0] != 0:
        return f"the search band does not contain the fixed start (0, 0) (row 0 starts at column {lo[0]})"
    unreachable = np.flatnonzero(~np.isfinite(row_min))
    if unreachable.size == 0:
        return f"no finite-cost path reaches the end in body row {len(lo) - 1}"
    i = int(unreachable[0])
    if i == 0:
        return "no finite-cost start in body row 0 of the search band"
    return (f"no warping path fits the search band: body row {i} (columns [{lo[i]}, {hi[i]})) cannot be "
            f"reached from row {i - 1} (columns [{lo[i - 1]}, {hi[i - 1]})) with steps (1,0), (0,1), (1,1)")


def dtw(x, y, lo, hi, metric: str = "sqeuclidean", open_begin: bool = False, open_end: bool = False) -> DTWResult:
    """Banded DTW of x (n, d) against y (m, d) (1-D arrays mean d = 1), metric "sqeuclidean" or
    "l1" (other costs: band_cost, then dtw_cost). Memory: one byte per band cell plus five rows."""
    x, y, lo, hi, code = _prepare(x, y, lo, hi, metric, allowed=("sqeuclidean", "l1"))
    yt = np.ascontiguousarray(y.T)
    offs = band_offsets(lo, hi)
    buf = np.empty((4, int((hi - lo).max())), np.float64)
    return _run(_forward_features, (x, yt, lo, hi, offs, code, buf), lo, hi, offs, open_begin, open_end, yt.shape[1])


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
    return _run(_forward_packed, (cost, lo, hi, offs), lo, hi, offs, open_begin, open_end, m)


def warm_up() -> None:
    """Compile (or load from the numba cache) the kernels the pipeline runs, so a worker's first
    job is not slow: each has one signature, and one call here compiles it with all it calls."""
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(4, 2)), rng.normal(size=(5, 2))
    lo, hi = full_band(4, 5)
    dtw(x, y, lo, hi, metric="l1")  # the row kernels (metric is a run-time argument)
    dtw_cost(band_cost(x, y, lo, hi), lo, hi, 5, open_begin=True)
