import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.spatial.transform import Rotation

from handsplice.align.dtw import (
    band_cost, band_offsets, dtw, dtw_cost, full_band, warm_up,
)
from handsplice.errors import ConstraintError

STEPS = {(1, 0), (0, 1), (1, 1)}


def local_cost(x, y, metric):
    x = np.asarray(x, float).reshape(len(x), -1)
    y = np.asarray(y, float).reshape(len(y), -1)
    c = np.empty((len(x), len(y)))
    for i in range(len(x)):
        for j in range(len(y)):
            e = x[i] - y[j]
            if metric == "sqeuclidean":
                c[i, j] = float(e @ e)
            elif metric == "l1":
                c[i, j] = float(np.abs(e).sum())
            else:
                c[i, j] = 2 * np.arccos(min(1.0, abs(float(x[i] @ y[j]))))
    return c


def brute_dtw(c, lo, hi, open_begin, open_end):
    """Full-matrix reference: minimum path cost with inf outside the band."""
    n, m = c.shape
    inside = np.zeros((n, m), bool)
    for i in range(n):
        inside[i, lo[i]:hi[i]] = True
    D = np.full((n, m), np.inf)
    for i in range(n):
        for j in range(m):
            if not inside[i, j]:
                continue
            preds = []
            if i == 0 and (j == 0 or open_begin):
                preds.append(0.0)  # a start
            if i > 0:
                preds.append(D[i - 1, j])
            if j > 0:
                preds.append(D[i, j - 1])
            if i > 0 and j > 0:
                preds.append(D[i - 1, j - 1])
            D[i, j] = c[i, j] + min(preds, default=np.inf)
    return D[n - 1].min() if open_end else D[n - 1, m - 1]


@st.composite
def banded_problem(draw):
    n = draw(st.integers(1, 7))
    m = draw(st.integers(1, 7))
    metric = draw(st.sampled_from(["sqeuclidean", "l1", "quat_angle"]))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    if metric == "quat_angle":
        x, y = Rotation.random(n, rng).as_quat(), Rotation.random(m, rng).as_quat()
    elif metric == "l1":  # pass 1's kind: ternary signs (ties), sometimes beside a float value
        d = draw(st.integers(1, 3))
        x, y = rng.integers(-1, 2, (n, d)) * 1.5, rng.integers(-1, 2, (m, d)) * 1.5
        if draw(st.booleans()):
            x, y = np.hstack([x, rng.normal(size=(n, 1))]), np.hstack([y, rng.normal(size=(m, 1))])
    else:
        d = draw(st.integers(1, 3))
        x, y = rng.normal(size=(n, d)), rng.normal(size=(m, d))
        if d == 1 and draw(st.booleans()):
            x, y = x[:, 0], y[:, 0]
    kind = draw(st.sampled_from(["random", "around_path", "full"]))
    if kind == "full":
        lo, hi = full_band(n, m)
    elif kind == "random":
        lo = rng.integers(0, m, n)
        hi = lo + 1 + rng.integers(0, m - lo)
    else:  # a random monotone path from (0, 0) to (n-1, m-1), widened: mostly feasible
        i = j = 0
        cols = [[0] for _ in range(n)]
        while (i, j) != (n - 1, m - 1):
            di, dj = [(1, 0), (0, 1), (1, 1)][rng.integers(3)]
            i, j = min(i + di, n - 1), min(j + dj, m - 1)
            cols[i].append(j)
        lo = np.array([max(0, min(c) - rng.integers(0, 2)) for c in cols])
        hi = np.array([min(m, max(c) + 1 + rng.integers(0, 2)) for c in cols])
    return x, y, lo.astype(np.int64), hi.astype(np.int64), metric, draw(st.booleans()), draw(st.booleans())


def check_path(path, lo, hi, n, m, open_begin, open_end):
    assert path.dtype == np.int64 and path.ndim == 2 and path.shape[1] == 2
    assert path[0, 0] == 0 and path[-1, 0] == n - 1
    if not open_begin:
        assert path[0, 1] == 0
    if not open_end:
        assert path[-1, 1] == m - 1
    assert {tuple(s) for s in np.diff(path, axis=0)} <= STEPS
    assert np.all((lo[path[:, 0]] <= path[:, 1]) & (path[:, 1] < hi[path[:, 0]]))


@settings(max_examples=300, deadline=None)
@given(banded_problem())
def test_distance_matches_brute_force_and_path_is_valid(problem):
    x, y, lo, hi, metric, open_begin, open_end = problem
    n, m = len(x), len(y)
    c = local_cost(x, y, metric)
    expected = brute_dtw(c, lo, hi, open_begin, open_end)

    def run():  # as the pipeline runs each metric: dtw() on features, or pass 2's packed costs
        if metric == "quat_angle":
            return dtw_cost(band_cost(x, y, lo, hi, metric), lo, hi, m, open_begin, open_end)
        return dtw(x, y, lo, hi, metric, open_begin, open_end)
    if not np.isfinite(expected):
        with pytest.raises(ConstraintError):
            run()
        return
    r = run()
    assert r.distance == pytest.approx(expected, rel=1e-9, abs=1e-12)
    check_path(r.path, lo, hi, n, m, open_begin, open_end)
    assert c[r.path[:, 0], r.path[:, 1]].sum() == pytest.approx(r.distance, rel=1e-9, abs=1e-12)
    assert r.cells == (hi - lo).sum()

    packed = band_cost(x, y, lo, hi, metric)
    inside = (lo[:, None] <= np.arange(m)) & (np.arange(m) < hi[:, None])
    np.testing.assert_allclose(packed, c[inside], rtol=1e-12, atol=1e-12)  # row after row
    r2 = dtw_cost(packed, lo, hi, m, open_begin, open_end)
    assert r2.distance == r.distance
    np.testing.assert_array_equal(r2.path, r.path)


def test_identical_sequences_align_on_the_diagonal():
    x = np.arange(6.0)
    r = dtw(x, x, *full_band(6, 6))
    assert r.distance == 0.0
    np.testing.assert_array_equal(r.path, np.stack([np.arange(6), np.arange(6)], 1))


def test_ties_prefer_the_diagonal():
    r = dtw(np.zeros(4), np.zeros(4), *full_band(4, 4))
    np.testing.assert_array_equal(r.path, [[0, 0], [1, 1], [2, 2], [3, 3]])


def test_repeated_hand_frames_are_absorbed_by_horizontal_steps():
    r = dtw([0.0, 1.0, 2.0, 3.0], [0.0, 0.0, 1.0, 2.0, 3.0, 3.0], *full_band(4, 6))
    assert r.distance == 0.0
    np.testing.assert_array_equal(r.path, [[0, 0], [0, 1], [1, 2], [2, 3], [3, 4], [3, 5]])


def test_open_ends_skip_hand_lead_in_and_lead_out():
    body = np.sin(np.linspace(0, 3, 30))
    hand = np.concatenate([np.full(7, 5.0), body, np.full(9, -5.0)])
    lo, hi = full_band(30, len(hand))
    r = dtw(body, hand, lo, hi, open_begin=True, open_end=True)
    assert r.distance == 0.0
    np.testing.assert_array_equal(r.path[:, 1], np.arange(7, 37))
    fixed = dtw(body, hand, lo, hi)
    assert fixed.distance > 0 and fixed.path[0, 1] == 0 and fixed.path[-1, 1] == len(hand) - 1


def test_quat_angle_is_the_rotation_angle_and_ignores_quaternion_sign():
    q = Rotation.from_euler("z", [[0.0], [0.3], [1.2]]).as_quat()
    c = band_cost(q, np.vstack([q[:1], -q[1:2]]), *full_band(3, 2), metric="quat_angle").reshape(3, 2)
    np.testing.assert_allclose(c, [[0.0, 0.3], [0.3, 0.0], [1.2, 0.9]], atol=1e-7)


def test_l1_on_weighted_ternary_signs():
    x = np.array([[1, -1, 0], [0, 1, 1]]) * np.array([2.0, 1.0, 0.5])
    y = np.array([[1, 1, 0], [0, 1, -1]]) * np.array([2.0, 1.0, 0.5])
    c = band_cost(x, y, *full_band(2, 2), metric="l1").reshape(2, 2)
    np.testing.assert_allclose(c, [[2.0, 2.0 + 2.0 + 0.5], [2.0 + 0.5, 1.0]])


def test_memory_is_proportional_to_the_band_not_the_grid():
    n = 200_000  # a dense n x n matrix would need 320 GB
    lo = np.maximum(np.arange(n) - 1, 0)
    hi = np.minimum(np.arange(n) + 2, n)
    x = np.sin(np.arange(n) / 50.0)
    r = dtw(x, x, lo, hi)
    assert r.distance == 0.0 and r.cells == (hi - lo).sum()
    np.testing.assert_array_equal(r.path[:, 0], r.path[:, 1])


def test_band_without_a_path_is_a_constraint_error():
    lo, hi = np.array([0, 3, 3]), np.array([1, 4, 5])
    with pytest.raises(ConstraintError, match="body row 1"):
        dtw(np.zeros(3), np.zeros(5), lo, hi)


def test_band_missing_the_fixed_corners_is_a_constraint_error():
    with pytest.raises(ConstraintError, match=r"fixed end \(2, 4\)"):
        dtw(np.zeros(3), np.zeros(5), np.zeros(3, np.int64), np.full(3, 4))
    with pytest.raises(ConstraintError, match=r"fixed start \(0, 0\)"):
        dtw(np.zeros(3), np.zeros(5), np.array([1, 1, 1]), np.full(3, 5))
    assert dtw(np.zeros(3), np.zeros(5), np.array([1, 1, 1]), np.full(3, 5), open_begin=True).distance == 0.0


def test_empty_band_row_is_a_constraint_error():
    with pytest.raises(ConstraintError, match="empty at body row 1"):
        dtw(np.zeros(3), np.zeros(5), np.array([0, 2, 2]), np.array([3, 2, 5]))


def test_infinite_cost_cells_are_forbidden():
    lo, hi = full_band(2, 2)
    cost = np.array([0.0, 1.0, 5.0, 0.0])  # packed rows [0, 1], [5, 0]
    assert dtw_cost(cost, lo, hi, 2).distance == 0.0
    with pytest.raises(ConstraintError):
        dtw_cost(np.array([0.0, 1.0, 5.0, np.inf]), lo, hi, 2)


def test_bad_arguments_are_rejected():
    lo, hi = full_band(3, 3)
    with pytest.raises(ValueError, match="metric"):
        dtw(np.zeros(3), np.zeros(3), lo, hi, metric="cosine")
    with pytest.raises(ValueError, match="metric"):  # pass 2's cost: band_cost, then dtw_cost
        dtw(np.zeros((3, 4)), np.zeros((3, 4)), lo, hi, metric="quat_angle")
    with pytest.raises(ValueError, match="quaternions"):
        band_cost(np.zeros((3, 3)), np.zeros((3, 3)), lo, hi, metric="quat_angle")
    with pytest.raises(ValueError, match="NaN"):
        dtw(np.array([0.0, np.nan, 1.0]), np.zeros(3), lo, hi)
    with pytest.raises(ValueError, match="one value per band cell"):
        dtw_cost(np.zeros(8), lo, hi, 3)
    with pytest.raises(ValueError, match="length n"):
        dtw(np.zeros(4), np.zeros(3), lo, hi)


def test_offsets_and_warm_up():
    np.testing.assert_array_equal(band_offsets(np.array([0, 1]), np.array([2, 4])), [0, 2, 5])
    warm_up()
