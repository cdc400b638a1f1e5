"""From DTW path to warp: smooth, strictly increasing, and exactly through every constraint."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings, strategies as st

from handsplice.align.warp import confident_fit, path_to_columns, smooth_monotone, through_knots


def test_path_to_columns_takes_the_midpoint_of_a_row():
    path = np.array([[0, 0], [1, 1], [1, 2], [1, 3], [2, 4]])
    assert path_to_columns(path, 3).tolist() == [0.0, 2.0, 4.0]


@given(st.lists(st.floats(0, 5), min_size=3, max_size=200), st.floats(0, 5))
def test_smooth_monotone_is_strictly_increasing(steps, sigma):
    columns = np.cumsum(steps)  # a staircase, possibly with long flats (a hold)
    out = smooth_monotone(columns, sigma)
    assert np.all(np.diff(out) > 0)


@settings(max_examples=200)
@given(st.data())
def test_through_knots_hits_every_knot_and_stays_increasing(data):
    n = data.draw(st.integers(10, 300))
    warp = np.cumsum(np.asarray(data.draw(st.lists(st.floats(0.05, 3), min_size=n, max_size=n))))
    k = data.draw(st.integers(1, 5))
    rows = sorted(data.draw(st.lists(st.integers(0, n - 1), min_size=k, max_size=k, unique=True)))
    centres = sorted(data.draw(st.lists(st.floats(0, float(warp[-1]) + 10), min_size=k, max_size=k, unique=True)))
    tolerances = data.draw(st.lists(st.sampled_from([0.0, 0.5, 3.0]), min_size=k, max_size=k))
    knots = [(float(r), c - t, c + t) for r, c, t in zip(rows, centres, tolerances)]
    out = through_knots(warp, knots)
    for r, lo, hi in knots:
        assert lo - 1e-9 <= out[int(r)] <= hi + 1e-9
    assert np.all(np.diff(out) >= -1e-9)


def test_confident_fit_follows_confident_rows_and_bridges_weak_ones():
    rows = np.arange(200, dtype=float)
    truth = 1.5 * rows + 10
    columns = truth.copy()
    columns[80:120] = 500.0  # a stretch matched to the wrong place, with no confidence
    confidence = np.ones(200)
    confidence[80:120] = 0.0
    fit = confident_fit(columns, confidence, stiffness=100.0)
    assert np.max(np.abs(fit - truth)) < 1.0


def test_confident_fit_takes_the_mean_tempo_far_from_any_match():
    rows = np.arange(300, dtype=float)
    columns = 2.0 * rows
    confidence = np.zeros(300)
    confidence[250:] = 1.0  # only the end is known
    fit = confident_fit(columns + np.where(rows < 250, 900.0, 0.0), confidence, 10.0, tempo=2.0,
                        tempo_weight=np.where(confidence > 0, 0.0, 5.0))
    assert abs(fit[0] - 0.0) < 5.0
