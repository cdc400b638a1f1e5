"""From DTW path to warp: smooth, strictly increasing, and exactly within every bound of the fit
(pins, tolerances, fixed ends), with a pin's effect dying out near it."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings, strategies as st

from handsplice.align.warp import MIN_SLOPE, Bound, confident_fit, interpolation, path_to_columns


def test_path_to_columns_takes_the_midpoint_of_a_row():
    path = np.array([[0, 0], [1, 1], [1, 2], [1, 3], [2, 4]])
    assert path_to_columns(path, 3).tolist() == [0.0, 2.0, 4.0]


def _read(fit, position):
    rows, weights = interpolation(position, len(fit))
    return float(weights @ fit[rows])


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_every_feasible_bound_set_is_honoured_and_the_fit_stays_increasing(data):
    """Random monotone warps (with holds), random feasible bounds at fractional rows."""
    n = data.draw(st.integers(8, 400))
    steps = np.asarray(data.draw(st.lists(st.floats(0.0, 3.0), min_size=n, max_size=n)))
    columns = np.cumsum(steps) + data.draw(st.floats(-5, 5))
    confidence = np.asarray(data.draw(st.lists(st.floats(0.0, 5.0), min_size=n, max_size=n)))
    k = data.draw(st.integers(1, 6))
    gaps = data.draw(st.lists(st.floats(2.0, max(2.0, n / k)), min_size=k, max_size=k))  # no two share a row
    positions = [p for p in np.cumsum(gaps) - gaps[0] + data.draw(st.floats(0, 1)) if p <= n - 1] or [0.0]
    k = len(positions)
    # feasible: centres increase (by more than the minimum slope needs: a user pins frames apart)
    centres, value = [], data.draw(st.floats(-10, 10))
    for i, p in enumerate(positions):
        gap = p - positions[i - 1] if i else 0.0
        value += 0.01 * (gap + 2) + data.draw(st.floats(0, 200))
        centres.append(value)
    tolerances = data.draw(st.lists(st.sampled_from([0.0, 0.0, 0.5, 3.0]), min_size=k, max_size=k))
    bounds = [Bound(*interpolation(p, n), c - t, c + t) for p, c, t in zip(positions, centres, tolerances)]
    fit = confident_fit(columns, confidence, stiffness=data.draw(st.sampled_from([1.0, 100.0, 5e4])),
                        robust_iterations=data.draw(st.integers(0, 3)), bounds=bounds)
    for p, c, t in zip(positions, centres, tolerances):
        assert c - t - 1e-5 <= _read(fit, p) <= c + t + 1e-5, (p, c, t, _read(fit, p))
    assert np.all(np.diff(fit) >= MIN_SLOPE - 1e-6)


def test_the_identity_stays_the_identity():
    rows = np.arange(500, dtype=float)
    fit = confident_fit(rows, np.random.default_rng(0).random(500), 5e4, robust_iterations=3,
                        bounds=[Bound(*interpolation(0, 500), 0, 0), Bound(*interpolation(499, 500), 499, 499)])
    assert np.abs(fit - rows).max() < 1e-6


def test_a_pin_off_the_data_bends_the_fit_only_near_it():
    rows = np.arange(2000, dtype=float)
    truth = 1.3 * rows + 5
    pin = Bound(*interpolation(1000.4, 2000), 1.3 * 1000.4 + 5 + 8, 1.3 * 1000.4 + 5 + 8)
    fit = confident_fit(truth, np.ones(2000), 4.8e4, robust_iterations=3, bounds=[pin])
    assert abs(_read(fit, 1000.4) - (1.3 * 1000.4 + 13)) < 1e-6
    far = np.abs(rows - 1000) > 60  # half a second at 120 Hz
    assert np.abs(fit - truth)[far].max() < 0.01


def test_a_tolerance_left_slack_is_not_forced_to_its_limit():
    rows = np.arange(300, dtype=float)
    fit = confident_fit(2 * rows, np.ones(300), 100.0,
                        bounds=[Bound(*interpolation(100, 300), 150, 260), Bound(*interpolation(150, 300), 0, 290)])
    assert abs(fit[100] - 200) < 1e-3  # inside its range: the data decides
    assert abs(fit[150] - 290) < 1e-6  # the data wants 300: held at the limit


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
