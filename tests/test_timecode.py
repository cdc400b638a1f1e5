"""Timecode as a prior: pass 1 searches near the timecode line (a repeated gesture far from it
is not taken), pins outside the window still win, a window with no path falls back and says so.
Per-frame root timecode: read from FBX and USD, followed across a drop, carried into the output."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from handsplice.cli import main as cli_main
from handsplice.errors import OptionsError
from handsplice.motion import Motion
from handsplice.motion.bvh import read_bvh
from handsplice.motion.formats import read_clip, read_clips, write_motion
from handsplice.pipeline import parse_options, splice_motions, timecode_line

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))

needs_bpy = pytest.mark.skipif(importlib.util.find_spec("bpy") is None, reason="bpy (the fbx extra) is not installed")
BODY = "body_bandai_dataset-2_wave-right-hand_normal_001.bvh"
HAND = "hand_leap_jaanga_thumbelina.bvh"


def _frames(result) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in result.alignment["hand_frame_for_body_frame"]], float)


@pytest.fixture(scope="module")
def repeated(mocap_dir):
    """The hand take holds the gesture twice: a clean performance, then the same one with 4-degree
    joint noise. On motion alone DTW takes the clean one; the timecodes say the noisy one (with
    0.3 s of jam error)."""
    from pairs import make_pair

    pair = make_pair("cmu_13_26_wave", seed=0, hard=False)
    h = pair.hand
    rot = [j.first_channel + k for j in h.joints for k, c in enumerate(j.channels) if c.endswith("rotation")]
    noisy = h.data.copy()
    noisy[:, rot] += np.random.default_rng(1).normal(0.0, 4.0, (h.n_frames, len(rot)))
    hand = Motion(h.joints, h.frame_time, np.concatenate([h.data, noisy]), "twice")
    truth = pair.true_hand_frame + h.n_frames  # in the second copy
    drift = truth / h.fps - np.arange(pair.body.n_frames) / pair.body.fps
    starts = (3600.0, 3600.0 - float(np.median(drift)) + 0.3)
    return pair, hand, truth, starts


def test_prior_keeps_pass_1_near_the_timecode_line(repeated):
    pair, hand, truth, starts = repeated
    options = {"endpoints": "open"}
    ignored = splice_motions(pair.body, hand, options={**options, "timecode": "ignore"}, start_s=starts)
    prior = splice_motions(pair.body, hand, options=options, start_s=starts)
    err_ignored = np.abs(_frames(ignored) - truth) / hand.fps
    err_prior = np.abs(_frames(prior) - truth) / hand.fps
    assert np.nanmedian(err_ignored) > 10  # the other repetition, half the take away
    assert np.nanmedian(err_prior) < 0.03 and np.nanpercentile(err_prior, 95) < 0.1
    doc = prior.alignment["timecode"]
    assert doc["band"] == "timecode_window" and doc["window_s"] == 2.0 and "fallback_reason" not in doc
    lo, hi = prior.warps["both"].pass1.lo, prior.warps["both"].pass1.hi
    rate = prior.warps["both"].pass1.fps
    assert (hi - lo).max() <= 2 * 2.0 * rate + 2  # the window, not the automatic band


def test_a_pin_outside_the_window_is_still_honoured(repeated):
    pair, hand, truth, starts = repeated
    b = pair.body.n_frames // 2
    target = int(round(truth[b] - pair.hand.n_frames))  # the same moment in the first copy, 23 s off the line
    result = splice_motions(pair.body, hand, {"pairs": [{"body_frame": b, "hand_frame": target}]},
                            {"endpoints": "open"}, start_s=starts)
    assert _frames(result)[b] == pytest.approx(target, abs=1e-4)
    assert result.alignment["timecode"]["band"] == "timecode_window"


def test_a_window_with_no_path_falls_back_to_the_automatic_band_and_says_so(repeated):
    pair, hand, _, _ = repeated
    apart = (3600.0, 3600.0 + 1000.0)  # the hand take lies wholly outside the body's timecodes
    fallen = splice_motions(pair.body, hand, options={"endpoints": "open"}, start_s=apart)
    ignored = splice_motions(pair.body, hand, options={"endpoints": "open", "timecode": "ignore"}, start_s=apart)
    doc = fallen.alignment["timecode"]
    assert doc["band"] == "automatic" and "timecode window leaves no alignment path" in doc["fallback_reason"]
    assert doc["offset_s"] == pytest.approx(1000.0)
    np.testing.assert_array_equal(_frames(fallen), _frames(ignored))


def test_window_option_is_validated(mocap_dir, tmp_path):
    with pytest.raises(OptionsError) as e:
        parse_options({"timecode_window_s": -1})
    assert "timecode_window_s" in str(e.value)
    code = cli_main(["splice", str(mocap_dir / BODY), str(mocap_dir / HAND), "-o", str(tmp_path / "o.bvh"),
                     "--side", "right", "--timecode-window", "-1"])
    assert code == 2


def test_per_frame_timecode_beats_the_take_start_and_is_followed_across_a_drop(mocap_dir):
    """The hand recorder dropped 15 frames at hand frame 200: its timecode jumps there. trust
    follows the per-frame line (not the take starts, which disagree); the report names the jump."""
    body, hand = read_bvh(mocap_dir / BODY), read_bvh(mocap_dir / HAND)
    body_tc = 36000.0 + np.arange(body.n_frames) / body.fps
    hand_tc = 36000.0 - 1.0 + np.arange(hand.n_frames) / hand.fps
    hand_tc[200:] += 15 / hand.fps
    result = splice_motions(body, hand, options={"side": "right", "timecode": "trust"}, start_s=(0.0, 50.0),
                            frame_timecodes=(body_tc, hand_tc))
    doc = result.alignment["timecode"]
    assert doc["source"] == {"body": "per_frame", "hand": "per_frame"}
    assert doc["jumps"] == {"body": [], "hand": [200]} and doc["offset_s"] == pytest.approx(-1.0)
    got = _frames(result) / hand.fps
    expected = timecode_line(body_tc, hand_tc, hand.fps)
    inside = (expected >= 0) & (expected <= (hand.n_frames - 1) / hand.fps)
    np.testing.assert_allclose(got[inside], expected[inside], atol=1e-6)
    # before the drop a body frame meets the hand frame with its timecode; after it, 15 frames less on
    t = body_tc - hand_tc[0]
    before = t < 199 / hand.fps
    after = body_tc > hand_tc[200]
    np.testing.assert_allclose(got[before & inside], t[before & inside], atol=1e-6)
    np.testing.assert_allclose(got[after & inside], t[after & inside] - 15 / hand.fps, atol=1e-6)


@needs_bpy
def test_per_frame_timecode_round_trips_through_fbx_and_usd(mocap_dir, tmp_path):
    m = read_bvh(mocap_dir / BODY)
    tc = 10 * 3600 + 5 * 60 + 7 + np.arange(m.n_frames) / m.fps
    tc[100:] += 0.5  # a drop
    for name in ("c.fbx", "c.usda", "c.usd"):
        write_motion(m, tmp_path / name, start_s=12.0, timecode=tc)
    clips = read_clips([(tmp_path / n, None, n) for n in ("c.fbx", "c.usda", "c.usd")])  # Blender still imports it
    for c in clips:
        assert c.motion.n_frames == m.n_frames
        np.testing.assert_allclose(c.timecode, tc, atol=1e-6)
    write_motion(m, tmp_path / "plain.fbx", start_s=12.0)
    assert read_clip(tmp_path / "plain.fbx").timecode is None


@needs_bpy
def test_the_spliced_fbx_carries_the_bodys_per_frame_timecode(mocap_dir, tmp_path):
    m = read_bvh(mocap_dir / BODY)
    tc = 7200.0 + np.arange(m.n_frames) / m.fps
    write_motion(m, tmp_path / "body.fbx", timecode=tc)
    out = tmp_path / "out.fbx"
    assert cli_main(["splice", str(tmp_path / "body.fbx"), str(mocap_dir / HAND), "-o", str(out),
                     "--side", "right"]) == 0
    np.testing.assert_allclose(read_clip(out).timecode, tc, atol=1e-6)
