"""DTW search bands, and user constraints turned into bands.

A band is two int64 arrays lo, hi of length n: body row i may use hand columns lo[i] <= j < hi[i].
Constraints are not penalties: they reshape the band, so the DTW path honours them exactly.
`with_constraints` also tightens the band to the cells some symmetric1 path can actually use
(lo and hi nondecreasing, each row reachable from the previous one), so an impossible request
fails here, with a message naming the constraint, instead of deep inside the DTW.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from handsplice.errors import ConstraintError

_BAND = -1  # owner of a bound that comes from the band itself, not from a constraint


def _connect(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Widen rows so each reaches the next row's first column (a diagonal step then links them)."""
    hi = hi.copy()
    hi[:-1] = np.maximum(hi[:-1], lo[1:])
    return lo, hi


def sakoe_chiba(n: int, m: int, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Columns within `radius` of the straight line from (0, 0) to (n-1, m-1).

    The line follows the aspect ratio m/n; each row also keeps its nearest column, and rows are
    widened where the line is steeper than the radius, so the band always holds a path between
    the two corners (fixed ends) and every open-ended path the radius allows."""
    if n < 1 or m < 1:
        raise ValueError(f"a band needs n, m >= 1, got n={n}, m={m}")
    if radius < 0:
        raise ValueError(f"radius must be >= 0, got {radius}")
    if n == 1:
        return np.zeros(1, np.int64), np.full(1, m, np.int64)
    return around_line(np.arange(n) * (m - 1) / (n - 1), m, radius)


def around_line(centre: np.ndarray, m: int, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Columns within `radius` of a line given as a fractional column per row (the diagonal, or
    a timecode line, which may leave the grid: its rows then keep the nearest edge column).
    Each row keeps its nearest column and reaches the next row's first, so a line that jumps
    (dropped frames) still holds a path."""
    if radius < 0:
        raise ValueError(f"radius must be >= 0, got {radius}")
    centre = np.asarray(centre, dtype=np.float64)
    nearest = np.rint(centre).clip(0, m - 1).astype(np.int64)
    lo = np.minimum(np.ceil(centre - radius).clip(-1, m), nearest).astype(np.int64).clip(0, m - 1)
    hi = np.maximum(np.floor(centre + radius).clip(-1, m) + 1, nearest + 1).astype(np.int64).clip(1, m)
    return _connect(lo, hi)


def around_path(path, n: int, m: int, radius: int) -> tuple[np.ndarray, np.ndarray]:
    """Cells within `radius` rows and `radius` columns of a monotone path (pass 2's band).

    Rows the path skips (a path from a coarser grid, scaled) get the columns between its
    neighbouring points; rows before its first / after its last point get that point's column."""
    path = np.asarray(path)
    if path.ndim != 2 or path.shape[1] != 2 or len(path) == 0:
        raise ValueError(f"path must be a non-empty (K, 2) array, got shape {path.shape}")
    path = path.astype(np.int64)
    rows, cols = path[:, 0], path[:, 1]
    if rows.min() < 0 or rows.max() >= n or cols.min() < 0 or cols.max() >= m:
        raise ValueError(f"path leaves the {n} x {m} grid")
    if np.any(np.diff(rows) < 0) or np.any(np.diff(cols) < 0):
        raise ValueError("path must be nondecreasing in rows and columns")
    if radius < 0:
        raise ValueError(f"radius must be >= 0, got {radius}")
    radius = int(radius)
    big = np.iinfo(np.int64).max
    pmin = np.full(n, big, np.int64)
    pmax = np.full(n, -1, np.int64)
    np.minimum.at(pmin, rows, cols)
    np.maximum.at(pmax, rows, cols)
    on = pmax >= 0
    # skipped rows: from the last column before them to the first column after them
    before = np.maximum.accumulate(np.where(on, pmax, cols[0]))
    after = np.minimum.accumulate(np.where(on, pmin, cols[-1])[::-1])[::-1]
    pmin = np.where(on, pmin, before)
    pmax = np.where(on, pmax, after)
    idx = np.arange(n)
    lo = (pmin[np.maximum(idx - radius, 0)] - radius).clip(0, m - 1)
    hi = (pmax[np.minimum(idx + radius, n - 1)] + radius + 1).clip(1, m)
    return _connect(lo, hi)


def _restrictions(pins, rects, n: int, m: int, labels: Sequence[str]):
    """Each constraint as boxes (k, row0, row1, col_lo, col_hi), all inclusive, clipped to the grid."""
    out = []

    def grid_error(k, why):
        raise ConstraintError(f"{labels[k]} is outside the alignment grid ({n} body x {m} hand frames): {why}")

    for k, (row, clo, chi) in enumerate(pins):
        row, clo, chi = int(row), int(clo), int(chi)
        if not 0 <= row < n:
            grid_error(k, f"body row {row} is not in [0, {n - 1}]")
        if clo > chi:
            raise ConstraintError(f"{labels[k]}: empty hand-column range [{clo}, {chi}]")
        if chi < 0 or clo > m - 1:
            grid_error(k, f"hand columns [{clo}, {chi}] do not meet [0, {m - 1}]")
        out.append((k, row, row, max(clo, 0), min(chi, m - 1)))
    for r, rect in enumerate(rects):
        k = len(pins) + r
        row0, row1, col0, col1 = (int(v) for v in rect[:4])
        tol = int(rect[4]) if len(rect) > 4 else 0
        if tol < 0:
            raise ConstraintError(f"{labels[k]}: negative tolerance {tol}")
        if row0 > row1 or col0 > col1:
            raise ConstraintError(f"{labels[k]}: region corners must be ordered, got body rows "
                                  f"[{row0}, {row1}] and hand columns [{col0}, {col1}]")
        if row0 < 0 or row1 > n - 1:
            grid_error(k, f"body rows [{row0}, {row1}] are not within [0, {n - 1}]")
        if col0 < 0 or col1 > m - 1:
            grid_error(k, f"hand columns [{col0}, {col1}] are not within [0, {m - 1}]")
        lo_, hi_ = max(col0 - tol, 0), min(col1 + tol, m - 1)
        enter, leave = min(col0 + tol, m - 1), max(col1 - tol, 0)
        if row0 > 0:  # earlier rows stay left of the region, later rows right of it
            out.append((k, 0, row0 - 1, 0, enter))
        if row1 < n - 1:
            out.append((k, row1 + 1, n - 1, leave, m - 1))
        if row0 == row1:  # one body row holds while the hand moves: the whole range in that row
            out.append((k, row0, row0, lo_, hi_))
            continue
        out.append((k, row0, row0, lo_, enter))  # enters at (row0, col0)
        if row1 > row0 + 1:
            out.append((k, row0 + 1, row1 - 1, lo_, hi_))
        out.append((k, row1, row1, leave, hi_))  # leaves at (row1, col1)
    return out


def with_constraints(lo, hi, pins=(), rects=(), *, m: int, open_begin: bool = False, open_end: bool = False,
                     labels: Sequence[str] | None = None, boxes=(), row_name=None,
                     col_name=None) -> tuple[np.ndarray, np.ndarray]:
    """The band reshaped by user constraints and tightened to what a symmetric1 path can use.

    pins: (row, col_lo, col_hi) inclusive: body row `row` matches a hand column in that range
    (a frame pair with its tolerance, on the grid). Ranges are clipped to the grid.
    rects: (row0, row1, col0, col1[, tol]) inclusive: a matching region. Rows row0..row1 keep
    columns [col0, col1]; row0 is pinned to col0 and row1 to col1 (each +- tol), so the path
    enters at (row0, col0) and leaves at (row1, col1); monotonicity then keeps every other row
    out of (col0, col1) (earlier rows <= col0, later rows >= col1). A single-row region keeps
    [col0, col1] in that row and the same exclusion for the others, so the path enters it at
    col0 or col0 + 1 and leaves it at col1 - 1 or col1.
    labels: one per pin then per rect, used in error messages (default "constraint k").
    boxes: (k, row0, row1, col_lo, col_hi) inclusive: rows row0..row1 keep only those columns,
    on behalf of labels[k] (the aligner's constraints, already in this form: constraints.py).
    row_name, col_name: name a row / column in messages (default "body row i", "hand column j";
    the aligner passes the user's frames and seconds).

    Raises ConstraintError naming the constraint(s) when one leaves the grid, two cross, or no
    path fits. The result satisfies: lo, hi nondecreasing, lo[i] < hi[i], lo[i] <= hi[i-1],
    (0, 0) inside unless open_begin, (n-1, m-1) inside unless open_end; every cell of it lies on
    some feasible path. Call it with no constraints to validate and tighten a plain band."""
    lo = np.array(lo, dtype=np.int64)
    hi = np.array(hi, dtype=np.int64)
    n = len(lo)
    if lo.shape != (n,) or hi.shape != (n,) or n == 0:
        raise ValueError(f"band must be two non-empty arrays of equal length, got {lo.shape} and {hi.shape}")
    if m < 1 or lo.min() < 0 or hi.max() > m:
        raise ValueError(f"band columns must lie in [0, {m}]")
    pins, rects, boxes = list(pins), list(rects), list(boxes)
    count = max(len(pins) + len(rects), max((b[0] + 1 for b in boxes), default=0))
    if labels is None:
        labels = [f"constraint {k}" for k in range(count)]
    elif len(labels) < count or (not boxes and len(labels) != count):
        raise ValueError(f"need one label per constraint ({count}), got {len(labels)}")

    lo_by = np.full(n, _BAND, np.int64)  # which constraint set each row's bound (for messages)
    hi_by = np.full(n, _BAND, np.int64)
    for k, r0, r1, clo, chi in _restrictions(pins, rects, n, m, labels) + boxes:
        rows = slice(r0, r1 + 1)
        lo_by[rows] = np.where(clo > lo[rows], k, lo_by[rows])
        hi_by[rows] = np.where(chi + 1 < hi[rows], k, hi_by[rows])
        lo[rows] = np.maximum(lo[rows], clo)
        hi[rows] = np.minimum(hi[rows], chi + 1)

    def name(k):
        return "the search band" if k == _BAND else labels[k]

    row_name = row_name or (lambda i: f"body row {i}")
    col_name = col_name or (lambda j: f"hand column {j}")
    if not open_begin and lo[0] > 0:
        raise ConstraintError(f"{name(lo_by[0])} excludes the fixed start: {row_name(0)} may only show "
                              f"{col_name(lo[0])} or later (allow an open begin for extra hand lead-in)")
    if not open_end and hi[n - 1] < m:
        raise ConstraintError(f"{name(hi_by[n - 1])} excludes the fixed end: {row_name(n - 1)} may only show "
                              f"{col_name(hi[n - 1] - 1)} or earlier (allow an open end for extra lead-out)")

    # monotone propagation: a path at column >= lo[r] in row r stays there in later rows, and
    # one at column < hi[r] in row r was there in every earlier row
    idx = np.arange(n)
    lo_p = np.maximum.accumulate(lo)
    hi_p = np.minimum.accumulate(hi[::-1])[::-1]
    # the row each propagated bound comes from: where it last rose (lo) / first fell (hi)
    rise = np.ones(n, bool)
    rise[1:] = lo[1:] > lo_p[:-1]
    lo_src = np.maximum.accumulate(np.where(rise, idx, 0))
    fall = np.ones(n, bool)
    fall[:-1] = hi[:-1] < hi_p[1:]
    hi_src = np.minimum.accumulate(np.where(fall, idx, n - 1)[::-1])[::-1]

    empty = lo_p >= hi_p
    gap = np.zeros(n, bool)
    gap[1:] = lo_p[1:] > hi_p[:-1]  # row i unreachable from row i-1 even by a diagonal step
    bad = np.flatnonzero(empty | gap)
    if bad.size:
        i = int(bad[0])
        hrow = i if empty[i] else i - 1
        ra, rb = int(lo_src[i]), int(hi_src[hrow])
        raise ConstraintError(_conflict(name(lo_by[ra]), ra, int(lo_p[i]), lo_by[ra],
                                        name(hi_by[rb]), rb, int(hi_p[hrow]) - 1, hi_by[rb], row_name, col_name))
    return lo_p, hi_p


def _conflict(a: str, ra: int, col_a: int, ka: int, b: str, rb: int, col_b: int, kb: int, row_name, col_name) -> str:
    """Why no path exists: `a` forces hand column >= col_a from body row ra on; `b` forces
    column <= col_b up to body row rb."""
    need_a = f"{col_name(col_a)} or later from {row_name(ra)} on"
    need_b = f"{col_name(col_b)} or earlier up to {row_name(rb)}"
    if ka == _BAND and kb == _BAND:
        return f"the search band admits no warping path: it needs {need_a} but {need_b}"
    if ka == _BAND or kb == _BAND:
        who, needs, band = (b, need_b, need_a) if ka == _BAND else (a, need_a, need_b)
        return f"{who} leaves no feasible path inside the search band: it needs {needs}, but the band allows only {band}"
    if ka == kb:
        return (f"{a} cannot be satisfied: it needs {need_a} but {need_b} (a region's first and last body "
                f"frames are pinned to its corner hand frames, so the frames between must cover the hand range)")
    if ra < rb:
        return (f"{a} and {b} cross: {b} needs {need_b}, but {a} needs {need_a}; "
                f"a monotone alignment cannot honour both")
    if ra == rb:
        return f"{a} and {b} contradict at {row_name(ra)}: {col_name(col_a)} or later and {col_name(col_b)} or earlier"
    return (f"{b} and {a} leave no path between them: {row_name(rb)} may reach {col_name(col_b)} at most, "
            f"but the next sample, {row_name(ra)}, needs {col_name(col_a)} or later")
