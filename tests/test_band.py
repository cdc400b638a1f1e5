import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from handsplice.align.band import around_path, sakoe_chiba, with_constraints
from handsplice.align.dtw import band_cost, dtw, full_band
from handsplice.errors import ConstraintError

STEPS = {(1, 0), (0, 1), (1, 1)}


def band_mask(lo, hi, m):
    return (np.asarray(lo)[:, None] <= np.arange(m)) & (np.arange(m) < np.asarray(hi)[:, None])


def allowed_cells(n, m, pins, rects):
    """The constraints' meaning, cell by cell, written independently of the band arithmetic."""
    ok = np.ones((n, m), bool)
    j = np.arange(m)
    for row, clo, chi in pins:
        ok[row] &= (clo <= j) & (j <= chi)
    for row0, row1, col0, col1, tol in rects:
        for i in range(n):
            if row0 == row1 == i:
                ok[i] &= (col0 - tol <= j) & (j <= col1 + tol)
            elif i == row0:
                ok[i] &= np.abs(j - col0) <= tol
            elif i == row1:
                ok[i] &= np.abs(j - col1) <= tol
            elif row0 < i < row1:
                ok[i] &= (col0 - tol <= j) & (j <= col1 + tol)
            elif i < row0:
                ok[i] &= j <= col0 + tol
            else:
                ok[i] &= j >= col1 - tol
    return ok


def brute(c, ok, open_begin, open_end):
    """Full-matrix DP, inf outside `ok`; also which cells lie on some complete path."""
    n, m = c.shape
    F = np.full((n, m), np.inf)
    for i in range(n):
        for j in range(m):
            if ok[i, j]:
                p = [0.0] if i == 0 and (j == 0 or open_begin) else []
                p += [F[i - 1, j]] if i else []
                p += [F[i, j - 1]] if j else []
                p += [F[i - 1, j - 1]] if i and j else []
                F[i, j] = c[i, j] + min(p, default=np.inf)
    reach_end = np.zeros((n, m), bool)
    for i in range(n - 1, -1, -1):
        for j in range(m - 1, -1, -1):
            if ok[i, j]:
                end = i == n - 1 and (j == m - 1 or open_end)
                nxt = [(i + 1, j), (i, j + 1), (i + 1, j + 1)]
                reach_end[i, j] = end or any(a < n and b < m and reach_end[a, b] for a, b in nxt)
    best = F[n - 1].min() if open_end else F[n - 1, m - 1]
    return best, np.isfinite(F) & reach_end


@st.composite
def constrained_problem(draw):
    n = draw(st.integers(1, 7))
    m = draw(st.integers(1, 7))
    open_begin, open_end = draw(st.booleans()), draw(st.booleans())
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    if draw(st.booleans()):
        lo, hi = full_band(n, m)
    else:
        lo, hi = sakoe_chiba(n, m, draw(st.floats(0, 4)))
    pins = []
    for _ in range(draw(st.integers(0, 3))):
        row = int(rng.integers(0, n))
        clo = int(rng.integers(-1, m))
        pins.append((row, clo, int(clo + rng.integers(0, 3))))
    rects = []
    for _ in range(draw(st.integers(0, 2))):
        row0, row1 = sorted(int(v) for v in rng.integers(0, n, 2))
        col0, col1 = sorted(int(v) for v in rng.integers(0, m, 2))
        rects.append((row0, row1, col0, col1, int(rng.integers(0, 2)) * int(draw(st.booleans()))))
    metric = draw(st.sampled_from(["sqeuclidean", "l1"]))
    x, y = rng.normal(size=(n, 2)), rng.normal(size=(m, 2))
    return x, y, lo, hi, pins, rects, open_begin, open_end, metric


@settings(max_examples=400, deadline=None)
@given(constrained_problem())
def test_constraints_are_honoured_exactly_and_nothing_feasible_is_cut(problem):
    x, y, lo, hi, pins, rects, open_begin, open_end, metric = problem
    n, m = len(x), len(y)
    ok = band_mask(lo, hi, m) & allowed_cells(n, m, pins, rects)
    c = band_cost(x, y, *full_band(n, m), metric=metric).reshape(n, m)
    best, usable = brute(c, ok, open_begin, open_end)
    if not np.isfinite(best):
        with pytest.raises(ConstraintError):
            with_constraints(lo, hi, pins, rects, m=m, open_begin=open_begin, open_end=open_end)
        return
    clo, chi = with_constraints(lo, hi, pins, rects, m=m, open_begin=open_begin, open_end=open_end)
    # the band is exactly the cells some constrained path can use: tight, and nothing cut
    np.testing.assert_array_equal(band_mask(clo, chi, m), usable)
    r = dtw(x, y, clo, chi, metric=metric, open_begin=open_begin, open_end=open_end)
    assert r.distance == pytest.approx(best, rel=1e-9, abs=1e-12)
    rows, cols = r.path[:, 0], r.path[:, 1]
    assert {tuple(s) for s in np.diff(r.path, axis=0)} <= STEPS
    assert rows[0] == 0 and rows[-1] == n - 1
    assert open_begin or cols[0] == 0
    assert open_end or cols[-1] == m - 1
    assert ok[rows, cols].all()  # inside the original band and every constraint
    assert c[rows, cols].sum() == pytest.approx(r.distance, rel=1e-9, abs=1e-12)
    for row, lo_, hi_ in pins:
        assert np.all((lo_ <= cols[rows == row]) & (cols[rows == row] <= hi_))
    for row0, row1, col0, col1, tol in rects:
        inside = (rows >= row0) & (rows <= row1)
        assert np.all((cols[inside] >= col0 - tol) & (cols[inside] <= col1 + tol))
        if row0 < row1:
            assert np.all(np.abs(cols[rows == row0] - col0) <= tol)
            assert np.all(np.abs(cols[rows == row1] - col1) <= tol)


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 40), st.integers(1, 40), st.floats(0, 10))
def test_sakoe_chiba_holds_the_diagonal_and_a_path(n, m, radius):
    lo, hi = sakoe_chiba(n, m, radius)
    assert lo.dtype == hi.dtype == np.int64
    assert np.all(np.diff(lo) >= 0) and np.all(np.diff(hi) >= 0)
    assert lo[0] == 0 and hi[-1] == m
    with_constraints(lo, hi, m=m)  # feasible with fixed ends
    if n > 1:
        centre = np.arange(n) * (m - 1) / (n - 1)
        mask = band_mask(lo, hi, m)
        near = np.abs(np.arange(m) - centre[:, None]) <= radius
        assert mask[near].all()
        assert np.all(np.abs(np.arange(m)[None, :] - centre[:, None])[mask] <= max(radius + 1, (m - 1) / (n - 1) + 1))


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 12), st.integers(1, 12), st.integers(0, 3), st.integers(0, 2**32 - 1), st.booleans())
def test_around_path_is_every_cell_near_the_path(n, m, radius, seed, open_ends):
    rng = np.random.default_rng(seed)
    r = dtw(rng.normal(size=n), rng.normal(size=m), *full_band(n, m), open_begin=open_ends, open_end=open_ends)
    lo, hi = around_path(r.path, n, m, radius)
    expected = np.zeros((n, m), bool)
    for i, j in r.path:
        expected[max(i - radius, 0):i + radius + 1, max(j - radius, 0):j + radius + 1] = True
    np.testing.assert_array_equal(band_mask(lo, hi, m), expected)
    again = dtw(rng.normal(size=n), rng.normal(size=m), lo, hi, open_begin=open_ends, open_end=open_ends)
    assert band_mask(lo, hi, m)[again.path[:, 0], again.path[:, 1]].all()


def test_around_path_fills_rows_a_coarse_path_skips():
    lo, hi = around_path(np.array([[0, 0], [2, 4], [4, 6]]), 5, 8, 0)
    np.testing.assert_array_equal(lo, [0, 0, 4, 4, 6])
    np.testing.assert_array_equal(hi, [1, 5, 5, 7, 7])
    with_constraints(lo, hi, m=8, open_end=True)


def test_pin_clips_rows_before_and_after():
    lo, hi = with_constraints(*full_band(10, 10), pins=[(5, 6, 7)], m=10)
    np.testing.assert_array_equal(lo, [0, 0, 0, 0, 0, 6, 6, 6, 6, 6])
    np.testing.assert_array_equal(hi, [8, 8, 8, 8, 8, 8, 10, 10, 10, 10])


def test_region_keeps_other_rows_out_of_its_columns():
    lo, hi = with_constraints(*full_band(10, 12), rects=[(3, 6, 2, 8)], m=12)
    np.testing.assert_array_equal(lo, [0, 0, 0, 2, 2, 2, 8, 8, 8, 8])
    np.testing.assert_array_equal(hi, [3, 3, 3, 3, 9, 9, 9, 12, 12, 12])


LABELS = ["pairs[0] (body_frame 120, hand_frame 250)", "pairs[1] (body_frame 400, hand_frame 190)",
          "regions[0] (body 600-700, hand 1150-1400)"]


def test_crossing_pairs_name_both_constraints():
    with pytest.raises(ConstraintError) as e:
        with_constraints(*full_band(100, 100), pins=[(12, 25, 25), (40, 19, 19)], m=100, labels=LABELS[:2])
    msg = str(e.value)
    assert "cross" in msg and LABELS[0] in msg and LABELS[1] in msg
    assert e.value.code == "constraint_invalid"


def test_pair_crossing_a_region_names_both():
    with pytest.raises(ConstraintError, match=r"pairs\[0\].*regions\[0\]|regions\[0\].*pairs\[0\]"):
        with_constraints(*full_band(100, 200), pins=[(80, 100, 100)], rects=[(60, 70, 115, 140)], m=200,
                         labels=[LABELS[0], LABELS[2]])


def test_constraint_outside_the_grid_is_named():
    with pytest.raises(ConstraintError, match=r"pairs\[1\].*outside the alignment grid.*body row 400"):
        with_constraints(*full_band(100, 100), pins=[(12, 25, 25), (400, 19, 19)], m=100, labels=LABELS[:2])
    with pytest.raises(ConstraintError, match="constraint 0 is outside.*hand columns"):
        with_constraints(*full_band(10, 10), rects=[(1, 2, 3, 12)], m=10)


def test_tolerance_reaching_past_the_grid_is_clipped():
    lo, hi = with_constraints(*full_band(10, 10), pins=[(9, 7, 12)], m=10)
    assert lo[9] == 7 and hi[9] == 10


def test_constraint_outside_a_narrow_band_is_named():
    with pytest.raises(ConstraintError, match=r"pairs\[0\].*no feasible path inside the search band"):
        with_constraints(*sakoe_chiba(100, 100, 5), pins=[(50, 80, 80)], m=100, labels=LABELS[:1])


def test_constraint_against_a_fixed_end_is_named_and_open_end_fixes_it():
    band = full_band(10, 10)
    with pytest.raises(ConstraintError, match=r"pairs\[0\].*excludes the fixed end: body row 9 may only show hand column 4"):
        with_constraints(*band, pins=[(9, 4, 4)], m=10, labels=LABELS[:1])
    with pytest.raises(ConstraintError, match=r"constraint 0 excludes the fixed start"):
        with_constraints(*band, pins=[(0, 3, 5)], m=10)
    lo, hi = with_constraints(*band, pins=[(9, 4, 4), (0, 3, 5)], m=10, open_begin=True, open_end=True)
    assert dtw(np.zeros(10), np.zeros(10), lo, hi, open_begin=True, open_end=True).path[-1].tolist() == [9, 4]


def test_region_too_steep_for_its_rows_is_named():
    # two body rows cannot cover 10 hand columns when each corner row is pinned
    with pytest.raises(ConstraintError, match=r"regions\[0\].*cannot be satisfied"):
        with_constraints(*full_band(10, 20), rects=[(4, 5, 2, 12)], m=20, labels=["regions[0]"])


def test_bad_arguments():
    with pytest.raises(ValueError, match="one label per constraint"):
        with_constraints(*full_band(4, 4), pins=[(1, 1, 1)], m=4, labels=[])
    with pytest.raises(ValueError, match="nondecreasing"):
        around_path(np.array([[0, 2], [1, 1]]), 2, 3, 1)
    with pytest.raises(ConstraintError, match="region corners must be ordered"):
        with_constraints(*full_band(4, 4), rects=[(2, 1, 0, 3)], m=4)
