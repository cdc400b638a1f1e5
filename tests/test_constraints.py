"""Constraints act locally and in the user's own units: a pin bends the warp near it and nowhere
else; regions and fractional times are not snapped to the search grids; pins outside the automatic
band widen it; refusals name the constraint in frames and seconds."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from handsplice.errors import ConstraintError
from handsplice.pipeline import splice_motions

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))


def _frames(result) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in result.alignment["hand_frame_for_body_frame"]], float)


@pytest.fixture(scope="module")
def wave(mocap_dir):
    from pairs import make_pair

    pair = make_pair("cmu_13_26_wave", seed=0)
    return pair, _frames(splice_motions(pair.body, pair.hand, options={"endpoints": "open"}))


def test_a_pin_agreeing_with_the_true_match_changes_nothing(wave):
    pair, free = wave
    b = int(0.4 * pair.body.n_frames)
    pinned = _frames(splice_motions(pair.body, pair.hand, {"pairs": [{"body_frame": b, "hand_time": free[b] / pair.hand.fps}]},
                                   {"endpoints": "open"}))
    assert pinned[b] == pytest.approx(free[b], abs=1e-4)
    assert np.nanmax(np.abs(pinned - free)) < 0.25  # hand frames: a quarter of a hand frame at most


def test_a_pin_off_the_match_bends_the_warp_near_it_and_nowhere_else(wave):
    """A deliberate accent 8 hand frames off the automatic match: the warp passes through it, and
    half a second away from it the error is what it was without the pin."""
    pair, free = wave
    nb = pair.body.n_frames
    agree, accent = int(0.3 * nb), int(0.65 * nb)
    truth = pair.true_hand_frame
    constraints = {"pairs": [{"body_frame": agree, "hand_frame": int(round(truth[agree]))},
                             {"body_frame": accent, "hand_frame": int(round(truth[accent])) + 8}]}
    pinned = _frames(splice_motions(pair.body, pair.hand, constraints, {"endpoints": "open"}))
    assert pinned[accent] == pytest.approx(int(round(truth[accent])) + 8, abs=1e-4)
    assert abs(pinned[accent] - free[accent]) > 4  # it did move the warp there
    far = np.abs(np.arange(nb) - accent) > 0.5 * pair.body.fps
    err_free = pair.motion_time_error(free)[far]
    err_pinned = pair.motion_time_error(pinned)[far]
    assert np.nanmedian(err_pinned) <= np.nanmedian(err_free) + 0.002  # seconds: equal within noise
    assert np.nanpercentile(err_pinned, 95) <= np.nanpercentile(err_free, 95) + 0.008


def test_a_steep_region_between_grid_samples_is_accepted_and_honoured(wave):
    """Body 80-82 -> hand 120-140 (5x tempo over two frames) sits between the 15 and 30 Hz grids'
    samples; it is as feasible as the equivalent pins, and honoured the same."""
    pair, _ = wave
    result = splice_motions(pair.body, pair.hand, {"regions": [{"body": [80, 82], "hand": [120, 140]}]},
                            {"endpoints": "open"})
    frames = _frames(result)
    assert frames[80] == pytest.approx(120, abs=1e-4) and frames[82] == pytest.approx(140, abs=1e-4)
    assert 120 <= frames[81] <= 140


def test_a_fractional_time_pin_lands_on_its_target(wave):
    pair, _ = wave
    bt, ht = 7.3391, 9.87654
    frames = _frames(splice_motions(pair.body, pair.hand, {"pairs": [{"body_time": bt, "hand_time": ht}]},
                                   {"endpoints": "open"}))
    read = np.interp(bt * pair.body.fps, np.arange(len(frames)), frames)
    assert read == pytest.approx(ht * pair.hand.fps, abs=1e-4)


def test_a_pin_outside_the_automatic_band_widens_it(wave):
    """With open ends, a pin far from the diagonal (where the Sakoe-Chiba band does not reach) is
    honoured, not refused."""
    pair, _ = wave
    nb, nh = pair.body.n_frames, pair.hand.n_frames
    options = {"endpoints": "open", "band_pass1": 0.05}
    result = splice_motions(pair.body, pair.hand, {"pairs": [{"body_frame": nb // 2, "hand_frame": nh - 40}]}, options)
    assert _frames(result)[nb // 2] == pytest.approx(nh - 40, abs=1e-4)


@pytest.mark.parametrize("constraints, fragments", [
    ({"pairs": [{"body_frame": 40, "hand_frame": 100}, {"body_frame": 40, "hand_frame": 100}]},
     ["pairs[1]", "same body frame", "frame 40"]),
    ({"pairs": [{"body_frame": 10, "hand_frame": 400}, {"body_frame": 100, "hand_frame": 50}]},
     ["pairs[1]", "crosses constraints.pairs[0]", "frame 10 (0.167 s)", "frame 400"]),
    ({"pairs": [{"body_time": 1.001, "hand_frame": 100}, {"body_time": 1.009, "hand_frame": 140}]},
     ["pairs[1]", "shares a body frame"]),
])
def test_refusals_speak_in_the_users_frames_and_seconds(wave, constraints, fragments):
    pair, _ = wave
    with pytest.raises(ConstraintError) as e:
        splice_motions(pair.body, pair.hand, constraints, {"endpoints": "open"})
    message = str(e.value)
    for fragment in fragments:
        assert fragment in message, message
    assert "column" not in message and "row" not in message


def test_fixed_ends_refuse_a_pin_before_the_start_in_frames(wave):
    pair, _ = wave
    with pytest.raises(ConstraintError) as e:
        splice_motions(pair.body, pair.hand, {"pairs": [{"body_frame": 0, "hand_frame": 30}]}, {"endpoints": "fixed"})
    assert "pairs[0]" in str(e.value) and "fixed start" in str(e.value)
