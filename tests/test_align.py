"""The aligner end to end on real clips with known warps (bench/pairs.py), and the constraints."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from handsplice.errors import ConstraintError
from handsplice.pipeline import splice_motions

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))


def _frames(result) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in result.alignment["hand_frame_for_body_frame"]])


@pytest.fixture(scope="module")
def pairs(mocap_dir):
    from pairs import make_pair

    return {"wave": make_pair("cmu_13_26_wave", seed=0), "jumps": make_pair("cmu_01_01_jumps", seed=1),
            "story": make_pair("cmu_138_35_story", seed=1)}


@pytest.fixture(scope="module")
def aligned(pairs):
    return {k: splice_motions(p.body, p.hand, options={"endpoints": "open"}) for k, p in pairs.items()}


@pytest.mark.parametrize("case", ["wave", "jumps", "story"])
def test_recovers_a_known_warp_in_motion_time(pairs, aligned, case):
    """Hard pairs (tempo 0.5-2x, holds, arm amplitude 0.6-1.5x, another capture frame and rig):
    the spliced hand shows the body's moment within a few body frames (60 fps)."""
    err = pairs[case].motion_time_error(_frames(aligned[case]))
    err = err[~np.isnan(err)]
    assert np.median(err) < 0.016 and np.percentile(err, 95) < 0.060, (np.median(err), np.percentile(err, 95))


def test_beats_pass1_alone_and_uniform_scaling(pairs, aligned):
    pair, result = pairs["wave"], aligned["wave"]
    ours = np.nanpercentile(pair.motion_time_error(_frames(result)), 95)
    t = np.arange(pair.body.n_frames) / pair.body.fps
    uniform = t / t[-1] * (pair.hand.n_frames - 1)
    assert ours < 0.2 * np.percentile(pair.motion_time_error(uniform), 95)


def test_warp_is_strictly_increasing_and_in_range(pairs, aligned):
    for case, result in aligned.items():
        frames = _frames(result)
        matched = frames[~np.isnan(frames)]
        assert np.all(np.diff(matched) > 0), case
        assert matched.min() >= 0 and matched.max() <= pairs[case].hand.n_frames - 1


def test_spliced_fingers_follow_the_hand_clip(pairs, aligned):
    from handsplice.motion.kinematics import local_rotations

    pair, result = pairs["wave"], aligned["wave"]
    rot = local_rotations(result.motion)
    got = rot[:, [result.motion.joint_index(n) for n in pair.finger_names]]
    angle = np.degrees(2 * np.arccos(np.clip(np.abs(np.sum(got * pair.true_fingers, axis=-1)), 0, 1)))
    assert np.median(angle) < 2.0
    assert np.ptp(result.motion.data[:, result.motion.joint_columns(result.motion.joint_index(pair.finger_names[0]))],
                  axis=0).max() > 1.0  # animated, not frozen


def test_fixed_endpoints_match_first_and_last_frames(pairs):
    pair = pairs["story"]
    result = splice_motions(pair.body, pair.hand, options={"endpoints": "fixed"})
    frames = _frames(result)
    assert frames[0] == 0.0 and frames[-1] == pytest.approx(pair.hand.n_frames - 1)


def test_open_end_leaves_body_frames_the_hand_never_shows_unmatched(pairs):
    """A hand take that starts late (its first second cut): the body's first frames are null."""
    from handsplice.motion import Motion

    pair = pairs["wave"]
    cut = int(round((pair.true_hand_frame[0] + 1.0 * pair.hand.fps)))
    hand = Motion(pair.hand.joints, pair.hand.frame_time, pair.hand.data[cut:], "late")
    result = splice_motions(pair.body, hand, options={"endpoints": "open"})
    frames = _frames(result)
    unmatched = np.flatnonzero(np.isnan(frames))
    assert len(unmatched) > 0 and unmatched[0] == 0
    first = int(np.argmax(pair.true_hand_frame >= cut))
    assert abs(len(unmatched) - first) <= 0.25 * pair.body.fps  # within a quarter second


def _read(frames: np.ndarray, body_frame: float) -> float:
    """The warp at a (fractional) body frame, read as the alignment is meant: linearly between frames."""
    return float(np.interp(body_frame, np.arange(len(frames)), frames))


def _honours(result, constraints, hand_fps, body_fps):
    frames = _frames(result)
    assert np.all(np.diff(frames[~np.isnan(frames)]) > 0)
    assert np.nanmin(frames) >= 0 and np.nanmax(frames) <= result.alignment["hand"]["frames"] - 1 + 1e-9
    last = result.alignment["hand"]["frames"] - 1
    for p in constraints.get("pairs", []):
        b = p["body_frame"] if "body_frame" in p else p["body_time"] * body_fps
        h = p["hand_frame"] if "hand_frame" in p else p["hand_time"] * hand_fps
        tol = p.get("tolerance", 0) + 1e-4
        if np.isnan(frames[int(np.floor(b))]) or np.isnan(frames[int(np.ceil(b))]):
            # a pin between body frames, where the warp enters or leaves the hand clip: the body
            # frame on the far side has no hand frame (null), so only a pin at the clip's end may be there
            assert h <= tol or h >= last - tol, (p, frames[int(np.floor(b))], frames[int(np.ceil(b))])
            continue
        assert abs(_read(frames, b) - h) <= tol, (p, _read(frames, b))
    for r in constraints.get("regions", []):
        (b0, b1), (h0, h1) = r["body"], r["hand"]
        tol = r.get("tolerance", 0) + 1e-4
        assert abs(frames[b0] - h0) <= tol and abs(frames[b1] - h1) <= tol, (r, frames[b0], frames[b1])
        inside = frames[b0:b1 + 1]
        assert inside.min() >= h0 - tol and inside.max() <= h1 + tol


def test_constraints_are_honoured_exactly(pairs):
    pair = pairs["story"]
    truth = pair.true_hand_frame
    nb = pair.body.n_frames
    constraints = {
        "pairs": [{"body_frame": 30, "hand_frame": int(truth[30]) + 40},  # deliberately off the truth
                  {"body_frame": nb // 2, "hand_frame": int(truth[nb // 2]), "tolerance": 3}],
        "regions": [{"body": [int(0.7 * nb), int(0.8 * nb)],
                     "hand": [int(truth[int(0.7 * nb)]), int(truth[int(0.8 * nb)])]}],
    }
    result = splice_motions(pair.body, pair.hand, constraints, {"endpoints": "open"})
    _honours(result, constraints, pair.hand.fps, pair.body.fps)


def test_constraint_given_in_seconds(pairs):
    pair = pairs["story"]
    constraints = {"pairs": [{"body_time": 1.0, "hand_time": 2.5}]}
    result = splice_motions(pair.body, pair.hand, constraints, {"endpoints": "open"})
    _honours(result, constraints, pair.hand.fps, pair.body.fps)


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_random_feasible_constraint_sets_are_honoured_exactly(pairs, data):
    """Any set of pairs (frames or fractional times, with tolerances) and regions a monotone warp
    could satisfy, each a couple of frames from the next, is satisfied, within tolerance, in the
    alignment as written."""
    pair = pairs["story"]
    nb, nh = pair.body.n_frames, pair.hand.n_frames
    k = data.draw(st.integers(1, 4))
    bodies = sorted(data.draw(st.lists(st.integers(0, nb // 3 - 1), min_size=k, max_size=k, unique=True)))
    bodies = [3 * b for b in bodies]  # frames apart, so fractional times never share a frame
    hands = sorted(data.draw(st.lists(st.integers(0, (nh - 1) // 2), min_size=k, max_size=k, unique=True)))
    hands = [2 * h for h in hands]
    constraints = {"pairs": [], "regions": []}
    for i, (b, h) in enumerate(zip(bodies, hands)):
        kind = data.draw(st.sampled_from(["frames", "times", "region"]))
        tolerance = data.draw(st.sampled_from([0, 0, 2, 5.5]))
        if kind == "frames":
            constraints["pairs"].append({"body_frame": b, "hand_frame": h, "tolerance": tolerance})
        elif kind == "times":
            bt = (b + data.draw(st.floats(0, 0.9))) / pair.body.fps
            constraints["pairs"].append({"body_time": bt, "hand_time": (h + data.draw(st.floats(0, 1))) / pair.hand.fps,
                                         "tolerance": tolerance})
        elif b + 2 < nb and (i + 1 == k or bodies[i + 1] > b + 2):
            constraints["regions"].append({"body": [b, b + 2], "hand": [h, min(h + 1, nh - 1)]})
    result = splice_motions(pair.body, pair.hand, constraints, {"endpoints": "open"})
    _honours(result, constraints, pair.hand.fps, pair.body.fps)


@pytest.mark.parametrize("constraints, fragment", [
    ({"pairs": [{"body_frame": 10, "hand_frame": 400}, {"body_frame": 100, "hand_frame": 50}]}, "pairs[0]"),
    ({"pairs": [{"body_frame": 100000, "hand_frame": 5}]}, "outside the clip"),
    ({"pairs": [{"body_frame": 5, "hand_frame": 10 ** 7}]}, "pairs[0]"),
    ({"pairs": [{"body_frame": 5}]}, "hand_frame"),
    ({"regions": [{"body": [50, 10], "hand": [0, 5]}]}, "regions"),
    ({"pears": []}, "pears"),
])
def test_bad_constraints_name_the_constraint(pairs, constraints, fragment):
    pair = pairs["story"]
    with pytest.raises(ConstraintError) as e:
        splice_motions(pair.body, pair.hand, constraints, {"endpoints": "open"})
    assert fragment in str(e.value)
    assert e.value.code == "constraint_invalid"


def test_per_side_warps(pairs):
    pair = pairs["jumps"]
    result = splice_motions(pair.body, pair.hand, options={"endpoints": "open", "per_side_warp": True})
    assert set(result.alignment["warps"]) == {"left", "right"}
    for side in ("left", "right"):
        frames = np.array(result.alignment["warps"][side]["hand_frame_for_body_frame"], dtype=float)
        err = pair.motion_time_error(frames)
        assert np.nanmedian(err) < 0.03


def test_one_side_only_leaves_the_other_hand_alone(pairs):
    pair = pairs["jumps"]
    result = splice_motions(pair.body, pair.hand, options={"endpoints": "open", "side": "left"})
    right = [j for j in range(len(pair.body.joints)) if pair.body.joints[j].name in ("RightFingerBase", "RThumb")]
    for j in right:
        cols = pair.body.joint_columns(j)
        assert np.array_equal(result.motion.data[:, cols], pair.body.data[:, cols])
    assert result.alignment["sides"] == ["left"]


@pytest.mark.parametrize("constraints, fragment", [
    # non-adjacent crossing: the middle pair's wide tolerance hides it from its neighbours
    ({"pairs": [{"body_frame": 10, "hand_frame": 300}, {"body_frame": 50, "hand_frame": 300, "tolerance": 250},
                {"body_frame": 90, "hand_frame": 100}]}, "crosses constraints.pairs[0]"),
    ({"pairs": [{"body_frame": 40, "hand_frame": 100}, {"body_frame": 40, "hand_frame": 300}]}, "same body frame"),
])
def test_contradictory_constraints_are_refused(pairs, constraints, fragment):
    pair = pairs["story"]
    with pytest.raises(ConstraintError) as e:
        splice_motions(pair.body, pair.hand, constraints, {"endpoints": "open"})
    assert fragment in str(e.value)


def test_joint_map_names_joints_the_guess_cannot(pairs):
    """A hand rig with names no convention knows: the explicit map says which joint is which (a
    map naming a joint that is not there is an error listing the joints seen)."""
    from handsplice.errors import JointRoleError
    from handsplice.motion import Joint, Motion

    pair = pairs["jumps"]
    rename = {"LeftForeArm": "seg_a", "LeftHand": "seg_b", "RightForeArm": "seg_c", "RightHand": "seg_d"}
    joints = [Joint(rename.get(j.name, j.name), j.parent, j.offset, j.channels, j.end_site, j.first_channel)
              for j in pair.hand.joints]
    hand = Motion(joints, pair.hand.frame_time, pair.hand.data, "renamed")
    with pytest.raises(JointRoleError) as e:
        splice_motions(pair.body, hand, options={"joint_map": {"hand": {"left": {"hand": "LeftHand"}}}})
    assert "seg_b" in str(e.value)
    joint_map = {"hand": {"left": {"forearm": "seg_a", "hand": "seg_b"}, "right": {"forearm": "seg_c", "hand": "seg_d"}}}
    result = splice_motions(pair.body, hand, options={"endpoints": "open", "joint_map": joint_map})
    err = pair.motion_time_error(_frames(result))
    assert np.nanmedian(err) < 0.016


def test_confidence_is_per_body_frame_and_flags_where_the_error_is(pairs, aligned):
    """`confidence`: one value in [0, 1] per body frame (null where unmatched); `low_confidence`:
    [first, last] stretches below 0.5. Over the three pairs, frames the aligner trusts least have
    larger errors than those it trusts most."""
    low_err, high_err = [], []
    for case, result in aligned.items():
        doc = result.alignment
        conf = np.array([np.nan if v is None else v for v in doc["confidence"]], float)
        frames = _frames(result)
        assert len(conf) == doc["body"]["frames"]
        assert np.array_equal(np.isnan(conf), np.isnan(frames))
        assert np.nanmin(conf) >= 0 and np.nanmax(conf) <= 1
        for first, last in doc["low_confidence"]:
            assert 0 <= first <= last < len(conf) and np.all(conf[first:last + 1] < 0.5)
        err = pairs[case].motion_time_error(frames)
        ok = ~np.isnan(err)
        order = np.argsort(conf[ok])
        tenth = max(1, len(order) // 10)
        low_err.append(err[ok][order[:tenth]])
        high_err.append(err[ok][order[-tenth:]])
    assert np.median(np.concatenate(low_err)) > 1.5 * np.median(np.concatenate(high_err))


@pytest.mark.parametrize("endpoints", ["fixed", "open"])
def test_a_take_whose_passes_both_weigh_nothing_somewhere_still_gets_a_whole_warp(mocap_dir, endpoints):
    """Bandai's dance (63 s) with ManipNet's cube hand (38 s): stretches where neither pass's
    matches weigh anything once made the fit 0/0, and the whole warp came back as hand frame 0."""
    from handsplice.pipeline import splice_files

    r = splice_files(mocap_dir / "body_bandai_dataset-1_dance-short_normal_001.bvh",
                     mocap_dir / "hand_manipnet_cube_med2_leftHand.bvh", options={"side": "left", "endpoints": endpoints})
    frames = np.array([np.nan if v is None else v for v in r.alignment["hand_frame_for_body_frame"]])
    matched = frames[~np.isnan(frames)]
    assert len(matched) > 0.5 * len(frames) and np.all(np.diff(matched) >= -1e-9)
    assert matched[-1] - matched[0] > 0.5 * (r.alignment["hand"]["frames"] - 1)  # it spans the clip, not one frame
    if endpoints == "fixed":
        assert frames[0] == 0 and frames[-1] == r.alignment["hand"]["frames"] - 1
