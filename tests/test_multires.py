"""Multi-resolution DTW against exact banded DTW, and the fast kernel paths it runs on (the
wavefront must give exactly what the plain row-major kernel gives)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.ndimage import gaussian_filter1d

from handsplice.align import dtw as kernel
from handsplice.align.band import sakoe_chiba, with_constraints
from handsplice.align.dtw import band_cost, dtw, dtw_cost, full_band
from handsplice.align.multires import coarsen, dtw_auto, dtw_multires
from handsplice.errors import ConstraintError

STEPS = {(1, 0), (0, 1), (1, 1)}


def brute_distance(c, lo, hi, open_begin, open_end):
    n, m = c.shape
    D = np.full((n + 1, m + 1), np.inf)
    D[0, 0] = 0.0
    if open_begin:
        D[0, :] = 0.0
    for i in range(n):
        for j in range(lo[i], hi[i]):
            D[i + 1, j + 1] = c[i, j] + min(D[i, j + 1], D[i + 1, j], D[i, j])
    return D[n, 1:].min() if open_end else D[n, m]


def row_major(fn, *args):
    """Run fn with the plain row-major kernel forced (the wavefront's reference)."""
    saved, kernel._ROWS = kernel._ROWS, 1
    try:
        return fn(*args)
    finally:
        kernel._ROWS = saved


def assert_valid_path(path, lo, hi, n, m, open_begin=False, open_end=False):
    assert path[0, 0] == 0 and path[-1, 0] == n - 1
    assert open_begin or path[0, 1] == 0
    assert open_end or path[-1, 1] == m - 1
    assert {tuple(s) for s in np.diff(path, axis=0)} <= STEPS
    assert np.all((lo[path[:, 0]] <= path[:, 1]) & (path[:, 1] < hi[path[:, 0]]))


@st.composite
def wide_problem(draw):
    """Bands wide enough for the wavefront (rows of 48+ cells), with ragged edges."""
    n, m = draw(st.integers(5, 90)), draw(st.integers(50, 140))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    kind = draw(st.sampled_from(["normal", "ternary", "pass 1"]))
    d = draw(st.integers(1, 13))
    if kind == "normal":
        x, y = rng.normal(size=(n, d)), rng.normal(size=(m, d))
    else:  # ternary signs (many ties), and pass 1's features: signs beside weighted float values
        x, y = rng.integers(-1, 2, (n, d)).astype(float), rng.integers(-1, 2, (m, d)).astype(float)
        if kind == "pass 1":
            x, y = np.hstack([x, 2 * rng.normal(size=(n, 3))]), np.hstack([y, 2 * rng.normal(size=(m, 3))])
    metric = "l1" if kind != "normal" else draw(st.sampled_from(["sqeuclidean", "l1"]))
    band = draw(st.sampled_from(["full", "ragged", "monotone"]))
    if band == "full":
        lo, hi = full_band(n, m)
    else:
        lo, hi = sakoe_chiba(n, m, draw(st.integers(25, 140)))
        lo = np.maximum(lo - rng.integers(0, 3, n), 0)
        hi = np.minimum(hi + rng.integers(0, 3, n), m)
        if band == "monotone":  # what with_constraints gives the pipeline
            lo, hi = np.maximum.accumulate(lo), np.maximum.accumulate(hi)
    return x, y, lo, hi, metric, draw(st.booleans()), draw(st.booleans())


@settings(max_examples=60, deadline=None)
@given(wide_problem())
def test_wavefront_equals_the_row_major_kernel(problem):
    x, y, lo, hi, metric, open_begin, open_end = problem
    try:
        ref = row_major(dtw, x, y, lo, hi, metric, open_begin, open_end)
    except ConstraintError as e:
        with pytest.raises(ConstraintError, match=str(e)[:30]):
            dtw(x, y, lo, hi, metric, open_begin, open_end)
        return
    fast = dtw(x, y, lo, hi, metric, open_begin, open_end)
    assert fast.distance == ref.distance
    np.testing.assert_array_equal(fast.path, ref.path)
    cost = band_cost(x, y, lo, hi, metric)
    packed = dtw_cost(cost, lo, hi, len(y), open_begin, open_end)
    assert packed.distance == ref.distance
    np.testing.assert_array_equal(packed.path, ref.path)
    c = band_cost(x, y, *full_band(len(x), len(y)), metric).reshape(len(x), len(y))
    assert ref.distance == pytest.approx(brute_distance(c, lo, hi, open_begin, open_end), rel=1e-12)


def warped_pair(n: int, d: int, rng, stretch=(0.5, 1.6)):
    """A smooth random signal and a noisy, nonlinearly time-warped copy of it."""
    base = gaussian_filter1d(np.cumsum(rng.normal(size=(2 * n, d)), axis=0), 4, axis=0)
    rate = gaussian_filter1d(rng.uniform(*stretch, 2 * n), 20)
    t = np.cumsum(rate)
    t = t[t < 2 * n - 1]
    y = np.stack([np.interp(t, np.arange(2 * n), base[:, k]) for k in range(d)], 1)
    return base[:n] + 0.05 * rng.normal(size=(n, d)), y[: int(len(t) * n / (2 * n))]


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(300, 1500), st.sampled_from(["sqeuclidean", "l1", "signs"]),
       st.booleans())
def test_multires_finds_the_exact_path_on_warped_copies(seed, n, metric, open_ends):
    rng = np.random.default_rng(seed)
    x, y = warped_pair(n, 3, rng)
    if metric == "signs":  # pass 1's features: ternary signs of the derivative
        x, y = (np.sign(np.round(3 * np.gradient(a, axis=0) / np.std(np.gradient(a, axis=0)))) for a in (x, y))
        metric = "l1"
    lo, hi = sakoe_chiba(len(x), len(y), int(0.3 * max(len(x), len(y))))
    exact = dtw(x, y, lo, hi, metric, open_ends, open_ends)
    fast = dtw_multires(x, y, lo, hi, metric, open_ends, open_ends, exact_cells=5000)
    assert_valid_path(fast.path, lo, hi, len(x), len(y), open_ends, open_ends)
    assert fast.distance >= exact.distance  # a subset of the band can never do better
    assert fast.distance == pytest.approx(exact.distance, rel=1e-12)
    assert fast.cells < exact.cells


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(40, 400), st.integers(40, 400))
def test_multires_on_noise_is_a_valid_path_never_cheaper_than_exact(seed, n, m):
    """Unstructured inputs are the hard case for any coarse-to-fine search: the path must still
    be valid and no cheaper than the optimum (it may be dearer)."""
    rng = np.random.default_rng(seed)
    x, y = rng.normal(size=(n, 2)), rng.normal(size=(m, 2))
    lo, hi = sakoe_chiba(n, m, max(abs(n - m) + 2, int(0.3 * max(n, m))))
    exact = dtw(x, y, lo, hi)
    fast = dtw_multires(x, y, lo, hi, radius=2, exact_cells=100)
    assert_valid_path(fast.path, lo, hi, n, m)
    assert fast.distance >= exact.distance - 1e-9 * exact.distance
    c = ((x[fast.path[:, 0]] - y[fast.path[:, 1]]) ** 2).sum()
    assert fast.distance == pytest.approx(c, rel=1e-12)


def test_constraints_in_the_band_hold_exactly():
    rng = np.random.default_rng(3)
    x, y = warped_pair(2000, 3, rng)
    n, m = len(x), len(y)
    lo, hi = sakoe_chiba(n, m, int(0.3 * max(n, m)))
    free = dtw(x, y, lo, hi).path
    natural = int(free[free[:, 0] == 1000, 1].mean())
    pin = (1000, natural - 150, natural - 147)  # body row 1000 on hand columns far from its match
    lo, hi = with_constraints(lo, hi, [pin], m=m)
    exact = dtw(x, y, lo, hi)
    fast = dtw_multires(x, y, lo, hi, exact_cells=5000)
    cols = fast.path[fast.path[:, 0] == pin[0], 1]
    assert cols.min() >= pin[1] and cols.max() <= pin[2]
    assert_valid_path(fast.path, lo, hi, n, m)
    assert fast.distance == pytest.approx(exact.distance, rel=1e-12)


def test_dtw_auto_is_exact_dtw_below_the_threshold_and_multires_above():
    rng = np.random.default_rng(4)
    x, y = warped_pair(1500, 2, rng)
    lo, hi = sakoe_chiba(len(x), len(y), 400)
    exact = dtw(x, y, lo, hi)
    small = dtw_auto(x, y, lo, hi)
    assert small.distance == exact.distance and small.cells == exact.cells
    np.testing.assert_array_equal(small.path, exact.path)
    large = dtw_auto(x, y, lo, hi, max_cells=exact.cells // 10)
    assert large.cells < exact.cells
    assert large.distance == pytest.approx(exact.distance, rel=1e-12)


def test_infeasible_band_is_a_constraint_error():
    with pytest.raises(ConstraintError):
        dtw_multires(np.zeros(600), np.zeros(600), np.full(600, 10), np.full(600, 600), exact_cells=100)


def test_coarsen_averages_pairs_and_keeps_an_odd_last_frame():
    a = np.arange(10.0).reshape(5, 2)
    np.testing.assert_allclose(coarsen(a), [[1, 2], [5, 6], [8, 9]])
