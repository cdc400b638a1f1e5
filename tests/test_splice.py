"""Splice: sampling, mapping with rest-pose correction, grafting, wrist modes, invariants."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation, Slerp

from handsplice.errors import HandspliceError, OptionsError
from handsplice.motion.bvh import BVHWarning, format_bvh, parse_bvh, read_bvh
from handsplice.motion.kinematics import forward_kinematics, local_rotations, rotation_columns
from handsplice.motion.roles import find_arm
from handsplice.motion.skeleton import Motion
from handsplice.splice import slerp_sample, splice_hand
from handsplice.splice.palm import body_palm_frame, hand_clip_palm_frame

MOCAP = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "mocap"
BANDAI_WAVE = "body_bandai_dataset-2_wave-right-hand_normal_001.bvh"
BANDAI_DANCE = "body_bandai_dataset-1_dance-short_normal_001.bvh"
CMU_WAVE = "body_cmu_13_26_direct_traffic_wave.bvh"
MANIP = {"left": "hand_manipnet_mug1_leftHand.bvh", "right": "hand_manipnet_mug1_rightHand.bvh"}
LEAP = "hand_leap_jaanga_thumbelina.bvh"


@pytest.fixture(scope="module")
def clip():
    if not MOCAP.is_dir():
        pytest.skip(f"real mocap clips not found at {MOCAP} (shared/data/mocap beside the repo)")
    cache: dict[str, Motion] = {}

    def load(name: str, frames: int | None = None) -> Motion:
        if name not in cache:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", BVHWarning)  # Leap files: one row more than declared
                cache[name] = read_bvh(MOCAP / name)
        m = cache[name].copy()
        if frames is not None:
            m.data = m.data[:frames].copy()
        return m

    return load


def _columns(m: Motion, names: set[str] | None = None) -> dict[tuple[str, str], np.ndarray]:
    """{(joint, channel): column} for joints not in `names` (None: all)."""
    return {(j.name, c): m.data[:, j.first_channel + k]
            for j in m.joints if names is None or j.name not in names
            for k, c in enumerate(j.channels)}


def _hand_channels(m: Motion, arm, wrist: bool) -> set[str]:
    names = {m.joints[i].name for i in arm.fingers}
    return names | ({m.joints[arm.hand].name} if wrist else set())


def _angle_deg(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    return np.degrees((Rotation.from_quat(qa).inv() * Rotation.from_quat(qb)).magnitude())


def _spliced_both(body: Motion, hands: dict[str, Motion], frames: dict[str, np.ndarray], wrist="body") -> Motion:
    out = None
    for side, hand in hands.items():
        out = splice_hand(body, hand, find_arm(body, side), find_arm(hand, side), frames[side], wrist=wrist, out=out)
    return out


@pytest.fixture(scope="module")
def bandai_fingers(clip):
    """A Bandai body with ManipNet fingers grafted on both hands: a full body with detailed fingers."""
    body = clip(BANDAI_WAVE)
    hands = {s: clip(MANIP[s], 1200) for s in ("left", "right")}
    frames = {s: np.linspace(0.0, 1100.0, body.n_frames) for s in hands}
    return _spliced_both(body, hands, frames)


def _zero_fingers(m: Motion) -> Motion:
    out = m.copy()
    for side in ("left", "right"):
        for i in find_arm(m, side).fingers:
            out.data[:, rotation_columns(out.joints[i])] = 0.0
    return out


# ---------------------------------------------------------------- sampling


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(2, 12))
def test_slerp_sample_matches_scipy_slerp(seed, n):
    rng = np.random.default_rng(seed)
    q = Rotation.random(n, random_state=seed).as_quat()
    q[rng.random(n) < 0.5] *= -1.0  # the sign of a stored quaternion must not matter
    t = np.sort(rng.uniform(0, n - 1, 25))
    got = slerp_sample(q[:, None, :], t)[:, 0]
    want = Slerp(np.arange(n), Rotation.from_quat(q))(t).as_quat()
    assert _angle_deg(got, want).max() < 1e-6


def test_slerp_sample_half_frames_lie_halfway_and_integer_frames_are_exact():
    q = Rotation.random(30, random_state=3).as_quat()[:, None, :]
    half = slerp_sample(q, np.arange(29) + 0.5)[:, 0]
    to_prev, to_next = _angle_deg(half, q[:-1, 0]), _angle_deg(half, q[1:, 0])
    between = _angle_deg(q[:-1, 0], q[1:, 0])
    assert np.allclose(to_prev, to_next, atol=1e-6)
    assert np.allclose(to_prev + to_next, between, atol=1e-6)
    assert np.array_equal(slerp_sample(q, np.arange(30.0))[:, 0], q[:, 0] / np.linalg.norm(q[:, 0], axis=1, keepdims=True))
    clamped = slerp_sample(q, np.array([-5.0, 100.0]))[:, 0]
    assert _angle_deg(clamped, q[[0, -1], 0]).max() < 1e-9


# ---------------------------------------------------------------- grafting


def test_graft_on_bandai_from_manipnet(clip):
    body = clip(BANDAI_DANCE)
    hand = clip(MANIP["left"], 2000)
    arm, harm = find_arm(body, "left"), find_arm(hand, "left")
    frames = np.linspace(0.0, 1999.0, body.n_frames)
    out = splice_hand(body, hand, arm, harm, frames)

    assert len(out.joints) == len(body.joints) + len(harm.fingers)  # 22 + 16
    assert out.n_frames == body.n_frames and out.frame_time == body.frame_time
    assert out.n_channels == body.n_channels + 3 * len(harm.fingers)
    # columns follow the joints in depth-first order, first_channel recomputed
    assert [j.first_channel for j in out.joints] == list(np.cumsum([0] + [len(j.channels) for j in out.joints[:-1]]))
    # the body's own channels, bit for bit
    before, after = _columns(body), _columns(out)
    assert all(np.array_equal(before[k].view(np.int64), after[k].view(np.int64)) for k in before)

    pos, _ = forward_kinematics(out)
    h, fa = out.joint_index("Hand_L"), out.joint_index("LowerArm_L")
    forearm = pos[:, h] - pos[:, fa]
    forearm_len = np.linalg.norm(forearm, axis=1)
    for finger in ("INDEX", "MIDDLE", "RING", "PINKY"):
        tip = pos[:, out.joint_index(f"Hand_L_{finger}_DIP_FE")] - pos[:, h]
        dist = np.linalg.norm(tip, axis=1)
        # a fingertip lies within about a hand length of the wrist (hand ~0.74 forearm) ...
        assert np.all(dist < 1.0 * forearm_len) and np.all(dist > 0.3 * forearm_len)
        # ... and points away from the forearm, not back into it
        cos = np.sum(tip * forearm, axis=1) / (dist * forearm_len)
        assert cos.mean() > 0.7 and np.percentile(cos, 5) > 0.2
    # fingers are animated
    grafted = [i for i, j in enumerate(out.joints) if j.name.startswith("Hand_L_")]
    assert len(grafted) == 16
    assert all(out.data[:, out.joint_columns(i)].std(axis=0).max() > 1.0 for i in grafted)


def test_graft_puts_palm_and_thumb_on_the_anatomical_sides(clip):
    """ManipNet's hands are written in a left-handed frame: grafted as they are, the thumb would
    sit on the little-finger side. After the fix, in the body's palm frame, the index knuckle is
    on the thumb side, the pinky on the other, and the fingers curl towards the palm."""
    body = clip(BANDAI_WAVE)
    for side in ("left", "right"):
        hand = clip(MANIP[side], 1200)
        arm, harm = find_arm(body, side), find_arm(hand, side)
        assert hand_clip_palm_frame(hand, harm.hand, harm.finger_chains, side).mirrored
        out = splice_hand(body, hand, arm, harm, np.linspace(0, 1199, body.n_frames))
        basis = body_palm_frame(body, arm.forearm, arm.hand, arm.finger_chains, side).basis
        d, n = basis[:, 0], basis[:, 1]
        radial = (1.0 if side == "left" else -1.0) * np.cross(n, d)  # thumb side of a `side` hand
        pos, rot = forward_kinematics(out)
        h = out.joint_index(body.joints[arm.hand].name)
        prefix = body.joints[arm.hand].name + "_"

        def local(name):
            i = out.joint_index(prefix + name)
            return Rotation.from_quat(rot[:, h]).inv().apply(pos[:, i] - pos[:, h]).mean(axis=0)

        assert local("INDEX_MCP") @ radial > 0 > local("PINKY_MCP") @ radial
        assert local("THUMB_IP_FE") @ radial > 0
        curl = {f: (local(f + "_DIP_FE") - local(f + "_MCP")) @ n for f in ("INDEX", "MIDDLE", "RING", "PINKY")}
        assert curl["INDEX"] > 0 and curl["MIDDLE"] > 0 and sum(curl.values()) > 0  # towards the palm
        assert all(local(f + "_MCP") @ d > 0 for f in curl)  # (this pinky holds the mug straight)


def test_graft_on_coarse_cmu_hand_keeps_the_coarse_joints(clip):
    body = clip(CMU_WAVE, 600)
    hand = clip(LEAP)
    arm, harm = find_arm(body, "right"), find_arm(hand, "right")
    out = splice_hand(body, hand, arm, harm, np.linspace(0, hand.n_frames - 1, body.n_frames))
    assert len(out.joints) == len(body.joints) + len(harm.fingers)
    before, after = _columns(body), _columns(out)
    assert all(np.array_equal(before[k], after[k]) for k in before)  # RightFingerBase, RThumb included
    new = [j for j in out.joints if j.name.startswith("RightHand_r")]
    assert len(new) == 15
    # they hang from RightFingerBase, the CMU palm joint (on the wrist, carrying the palm's rotation)
    roots = [j for j in new if not out.joints[j.parent].name.startswith("RightHand_r")]
    assert {out.joints[j.parent].name for j in roots} == {"RightFingerBase"} and len(roots) == 5
    assert [j.first_channel for j in out.joints] == list(np.cumsum([0] + [len(j.channels) for j in out.joints[:-1]]))
    back = parse_bvh(format_bvh(out))
    assert [j.name for j in back.joints] == [j.name for j in out.joints]
    assert np.abs(back.data - out.data).max() < 1e-6


def test_coarse_cmu_hand_from_the_same_coarse_rig_is_mapped(clip):
    """A coarse hand fed by the same coarse rig is mapped by name, not grafted."""
    full = clip(CMU_WAVE, 600)
    body = _zero_fingers(full)
    frames = np.arange(body.n_frames, dtype=np.float64)
    out = _spliced_both(body, {"left": full, "right": full}, {"left": frames, "right": frames})
    assert [j.name for j in out.joints] == [j.name for j in body.joints]
    fingers = [i for s in ("left", "right") for i in find_arm(full, s).fingers]
    assert {full.joints[i].name for i in fingers} >= {"LeftFingerBase", "LThumb", "RightHandIndex1"}
    assert _angle_deg(local_rotations(full)[:, fingers], local_rotations(out)[:, fingers]).max() < 1e-6


def test_graft_scale_follows_the_body_hand(clip):
    """Bandai hands end in a zero-length End Site: the palm is sized from the forearm."""
    body = clip(BANDAI_WAVE)
    hand = clip(MANIP["right"], 300)
    arm, harm = find_arm(body, "right"), find_arm(hand, "right")
    out = splice_hand(body, hand, arm, harm, np.linspace(0, 299, body.n_frames))
    forearm = np.linalg.norm(body.joints[arm.hand].offset)
    knuckles = np.mean([out.joints[out.joint_index(f"Hand_R_{f}_MCP")].offset
                        for f in ("INDEX", "MIDDLE", "RING", "PINKY")], axis=0)
    assert np.linalg.norm(knuckles) == pytest.approx(0.41 * forearm, rel=1e-6)
    assert out.joints[out.joint_index("Hand_R")].end_site is None


def test_explicit_alignment_replaces_the_palm_frames(clip):
    body = clip(BANDAI_WAVE)
    hand = clip(MANIP["left"], 300)
    arm, harm = find_arm(body, "left"), find_arm(hand, "left")
    frames = np.linspace(0, 299, body.n_frames)
    turn = Rotation.from_euler("ZYX", [30.0, -20.0, 10.0], degrees=True).as_matrix()
    out = splice_hand(body, hand, arm, harm, frames, align=turn)
    s = hand_clip_palm_frame(hand, harm.hand, harm.finger_chains, "left").reflection
    scale = 0.41 * np.linalg.norm(body.joints[arm.hand].offset) / hand_clip_palm_frame(
        hand, harm.hand, harm.finger_chains, "left").length
    got = out.joints[out.joint_index("Hand_L_INDEX_MCP")].offset
    assert np.allclose(got, scale * turn @ s @ hand.joints[hand.joint_index("INDEX_MCP")].offset)
    with pytest.raises(OptionsError):
        splice_hand(body, hand, arm, harm, frames, align=np.diag([1.0, 1.0, -1.0]))


# ---------------------------------------------------------------- mapping


def test_identity_warp_recovers_zeroed_fingers(bandai_fingers):
    full = bandai_fingers
    body = _zero_fingers(full)
    frames = np.arange(body.n_frames, dtype=np.float64)
    out = _spliced_both(body, {"left": full, "right": full}, {"left": frames, "right": frames})
    fingers = [i for s in ("left", "right") for i in find_arm(full, s).fingers]
    err = _angle_deg(local_rotations(full)[:, fingers], local_rotations(out)[:, fingers])
    assert err.max() < 1e-6
    assert np.abs(out.data - full.data).max() < 1e-9  # same numbers, not just the same rotations


def test_shift_warp_reproduces_shifted_rotations(bandai_fingers):
    full = bandai_fingers
    body = _zero_fingers(full)
    shift = 7
    frames = np.minimum(np.arange(body.n_frames) + shift, body.n_frames - 1).astype(np.float64)
    arm = find_arm(full, "left")
    out = splice_hand(body, full, find_arm(body, "left"), arm, frames)
    q_full, q_out = local_rotations(full)[:, arm.fingers], local_rotations(out)[:, arm.fingers]
    assert _angle_deg(q_out[:-shift], q_full[shift:]).max() < 1e-6
    assert _angle_deg(q_out[:-shift], q_full[:-shift]).max() > 1.0  # it really moved


def test_half_frame_warp_lies_between_neighbours(bandai_fingers):
    full = bandai_fingers
    body = _zero_fingers(full)
    frames = np.minimum(np.arange(body.n_frames) + 0.5, body.n_frames - 1.0)
    arm = find_arm(full, "right")
    out = splice_hand(body, full, find_arm(body, "right"), arm, frames)
    q, got = local_rotations(full)[:, arm.fingers], local_rotations(out)[:-1, arm.fingers]
    a, b = _angle_deg(got, q[:-1]), _angle_deg(got, q[1:])
    assert np.allclose(a, b, atol=1e-6) and np.allclose(a + b, _angle_deg(q[:-1], q[1:]), atol=1e-6)


def _other_rig(full: Motion, seed: int) -> Motion:
    """`full` with HumanIK finger names and different rest bone directions: every finger offset
    and End Site turned by its own random rotation (rotations zeroed)."""
    rng = np.random.default_rng(seed)
    out = _zero_fingers(full)
    rename = {"THUMB_CMC_AA": "Thumb1", "THUMB_MCP_FE": "Thumb2", "THUMB_IP_FE": "Thumb3"}
    for f, key in (("INDEX", "Index"), ("MIDDLE", "Middle"), ("RING", "Ring"), ("PINKY", "Pinky")):
        rename.update({f"{f}_MCP": f"{key}1", f"{f}_PIP_FE": f"{key}2", f"{f}_DIP_FE": f"{key}3"})
    for j in out.joints:
        for side, prefix in (("Hand_L_", "LeftHand"), ("Hand_R_", "RightHand")):
            if j.name.startswith(side):
                short = j.name[len(side):]
                j.name = prefix + rename.get(short, "Extra" + short)
                turn = Rotation.from_rotvec(rng.normal(0, 0.35, 3)).as_matrix()
                j.offset = turn @ j.offset
                if j.end_site is not None:
                    j.end_site = turn @ (j.end_site + 0.2)
    return Motion(out.joints, out.frame_time, out.data, out.name)


def _bone_dirs_in_palm(m: Motion, arm, frame) -> dict[tuple[str, int], np.ndarray]:
    """{(finger, segment): (F, 3)} direction of each finger bone in the palm frame's axes."""
    from handsplice.motion.roles import finger_label

    pos, rot = forward_kinematics(m)
    to_hand = Rotation.from_quat(rot[:, arm.hand]).inv()
    out = {}
    for label, chain in arm.finger_chains.items():
        for a, b in zip(chain, chain[1:]):
            fl = finger_label(m.joints[a].name)
            v = to_hand.apply(pos[:, b] - pos[:, a]) @ frame.basis
            out[(label, fl[1])] = v / np.linalg.norm(v, axis=1, keepdims=True)
    return out


def test_mapping_corrects_for_different_rest_poses(bandai_fingers):
    full = bandai_fingers
    body = _other_rig(full, seed=5)
    frames = np.arange(body.n_frames, dtype=np.float64)
    out = _spliced_both(body, {"left": full, "right": full}, {"left": frames, "right": frames})
    for side in ("left", "right"):
        b_arm, h_arm = find_arm(out, side), find_arm(full, side)
        b_frame = body_palm_frame(out, b_arm.forearm, b_arm.hand, b_arm.finger_chains, side)
        h_frame = hand_clip_palm_frame(full, h_arm.hand, h_arm.finger_chains, side)
        got, want = _bone_dirs_in_palm(out, b_arm, b_frame), _bone_dirs_in_palm(full, h_arm, h_frame)
        shared = [k for k in got if k in want]
        assert len(shared) >= 10
        for k in shared:
            err = np.degrees(np.arccos(np.clip(np.sum(got[k] * want[k], axis=1), -1, 1)))
            assert err.max() < 1e-4, (side, k, err.max())
        # the unmatched body joint (ExtraTHUMB_CMC_FE) keeps its channels
        extra = out.joints[out.joint_index(("LeftHand" if side == "left" else "RightHand") + "ExtraTHUMB_CMC_FE")]
        assert np.all(out.data[:, rotation_columns(extra)] == 0.0)


def test_mapping_a_mirrored_hand_clip_onto_another_rig(bandai_fingers, clip):
    """ManipNet (left-handed frame, its own names) onto HumanIK-named fingers with other rest
    directions: every mapped bone points, in the palm frame, where the reflected clip's does."""
    body = _other_rig(bandai_fingers, seed=9)
    hand = clip(MANIP["left"], body.n_frames)
    b_arm, h_arm = find_arm(body, "left"), find_arm(hand, "left")
    out = splice_hand(body, hand, b_arm, h_arm, np.arange(body.n_frames, dtype=np.float64))
    b_frame = body_palm_frame(out, b_arm.forearm, b_arm.hand, b_arm.finger_chains, "left")
    h_frame = hand_clip_palm_frame(hand, h_arm.hand, h_arm.finger_chains, "left")
    assert h_frame.mirrored
    got, want = _bone_dirs_in_palm(out, b_arm, b_frame), _bone_dirs_in_palm(hand, h_arm, h_frame)
    shared = [k for k in got if k in want]
    assert len(shared) >= 10
    for k in shared:
        w = want[k] * np.array([1.0, 1.0, -1.0])  # the reflection flips the knuckle-line axis
        err = np.degrees(np.arccos(np.clip(np.sum(got[k] * w, axis=1), -1, 1)))
        assert err.max() < 1e-4, (k, err.max())


# ---------------------------------------------------------------- invariants


def test_output_round_trips_and_keeps_non_hand_channels(clip):
    body = clip(BANDAI_WAVE)
    hands = {s: clip(MANIP[s], 800) for s in ("left", "right")}
    frames = {s: np.linspace(10.0, 790.0, body.n_frames) for s in hands}
    out = _spliced_both(body, hands, frames)
    back = parse_bvh(format_bvh(out))
    assert back.n_frames == body.n_frames and back.frame_time == pytest.approx(body.frame_time, abs=1e-12)
    assert [j.name for j in back.joints] == [j.name for j in out.joints]
    assert np.abs(back.data - out.data).max() < 1e-6
    before, after = _columns(body), _columns(out)
    assert all(np.array_equal(before[k].view(np.int64), after[k].view(np.int64)) for k in before)


def test_written_euler_angles_are_continuous(clip):
    """ManipNet's MCP channels wrap at ±180°; the spliced ones must not."""
    body = clip(BANDAI_DANCE, 900)
    hand = clip(MANIP["left"], 1800)
    harm = find_arm(hand, "left")
    src_jump = max(np.abs(np.diff(hand.data[:, rotation_columns(hand.joints[i])], axis=0)).max() for i in harm.fingers)
    assert src_jump > 300  # the source does flip
    out = splice_hand(body, hand, find_arm(body, "left"), harm, np.linspace(0, 1799, body.n_frames))
    q = local_rotations(out)
    for i in [i for i, j in enumerate(out.joints) if j.name.startswith("Hand_L_")]:
        step = np.abs(np.diff(out.data[:, rotation_columns(out.joints[i])], axis=0)).max(axis=1)
        rot_step = _angle_deg(q[:-1, i], q[1:, i])
        assert np.all(step < 3.0 * rot_step + 1.0), out.joints[i].name


def test_out_chains_both_sides_without_touching_the_first(clip):
    body = clip(BANDAI_WAVE)
    left, right = clip(MANIP["left"], 600), clip(MANIP["right"], 600)
    frames = np.linspace(0, 599, body.n_frames)
    one = splice_hand(body, left, find_arm(body, "left"), find_arm(left, "left"), frames)
    both = splice_hand(body, right, find_arm(body, "right"), find_arm(right, "right"), frames, out=one)
    assert len(both.joints) == len(body.joints) + 32
    first = _columns(one)
    assert all(np.array_equal(first[k], _columns(both)[k]) for k in first)


# ---------------------------------------------------------------- wrist


def _wrist_case(full: Motion, side: str):
    """Hand clip = the full body with its wrist turned by a slow wobble; body = the full body."""
    hand = full.copy()
    arm = find_arm(hand, side)
    t = np.linspace(0, 4 * np.pi, hand.n_frames)
    wobble = Rotation.from_rotvec(np.stack([0.4 * np.sin(t), 0.3 * np.cos(t), 0.2 * np.sin(2 * t)], axis=1))
    j = hand.joints[arm.hand]
    q = (Rotation.from_quat(local_rotations(hand)[:, arm.hand]) * wobble).as_quat()
    hand.data[:, rotation_columns(j)] = Rotation.from_quat(q).as_euler(j.rotation_order, degrees=True)
    return hand, arm


@pytest.mark.parametrize("mode", ["body", "hand", "blend"])
def test_wrist_modes(bandai_fingers, mode):
    full = bandai_fingers
    hand, arm = _wrist_case(full, "left")
    frames = np.arange(full.n_frames, dtype=np.float64)
    out = splice_hand(full, hand, find_arm(full, "left"), arm, frames, wrist=mode)
    q_body = local_rotations(full)[:, arm.hand]
    q_hand = local_rotations(hand)[:, arm.hand]
    q_out = local_rotations(out)[:, arm.hand]
    w = full.joints[arm.hand]
    if mode == "body":
        assert np.array_equal(out.data[:, full.joint_columns(arm.hand)], full.data[:, full.joint_columns(arm.hand)])
    elif mode == "hand":
        assert _angle_deg(q_out, q_hand).max() < 1e-6
    else:
        a, b = _angle_deg(q_out, q_body), _angle_deg(q_out, q_hand)
        assert np.allclose(a, b, atol=1e-6) and np.allclose(a + b, _angle_deg(q_body, q_hand), atol=1e-6)
    # position channels of the wrist and everything off the hand stay as they were
    keep = _hand_channels(full, arm, wrist=True)
    before, after = _columns(full, keep), _columns(out, keep)
    assert all(np.array_equal(before[k], after[k]) for k in before)
    pos_cols = [w.first_channel + k for k, c in enumerate(w.channels) if c.endswith("position")]
    assert np.array_equal(out.data[:, pos_cols], full.data[:, pos_cols])


def test_wrist_from_hand_clip_without_forearm_is_a_clear_error(clip):
    body = clip(BANDAI_WAVE)
    hand = clip(MANIP["left"], 200)
    with pytest.raises(OptionsError) as e:
        splice_hand(body, hand, find_arm(body, "left"), find_arm(hand, "left"), np.zeros(body.n_frames), wrist="hand")
    assert e.value.code == "wrist_needs_forearm"


def test_wrist_from_leap_forearm_moves_only_the_wrist_rotation(clip):
    body = clip(BANDAI_WAVE)
    hand = clip(LEAP)
    arm, harm = find_arm(body, "right"), find_arm(hand, "right")
    frames = np.linspace(0, hand.n_frames - 1, body.n_frames)
    out = splice_hand(body, hand, arm, harm, frames, wrist="hand")
    w = out.joints[out.joint_index("Hand_R")]
    rot = rotation_columns(w)
    assert not np.allclose(out.data[:, rot], body.data[:, rot])
    assert np.all(np.abs(np.diff(out.data[:, rot], axis=0)) < 90)
    keep = _hand_channels(body, arm, wrist=True)
    before, after = _columns(body, keep), _columns(out, keep)
    assert all(np.array_equal(before[k], after[k]) for k in before)


# ---------------------------------------------------------------- bad input


def test_bad_arguments_raise_typed_errors(clip):
    body = clip(BANDAI_WAVE)
    hand = clip(MANIP["left"], 100)
    arm, harm = find_arm(body, "left"), find_arm(hand, "left")
    with pytest.raises(OptionsError):
        splice_hand(body, hand, arm, harm, np.zeros(body.n_frames), wrist="both")
    with pytest.raises(HandspliceError, match="one per body frame"):
        splice_hand(body, hand, arm, harm, np.zeros(body.n_frames - 1))
    frames = np.zeros(body.n_frames)
    frames[3] = np.nan
    with pytest.raises(HandspliceError, match="NaN"):
        splice_hand(body, hand, arm, harm, frames)


# ---------------------------------------------------------------- joints with one or two rotation channels


@settings(max_examples=100, deadline=None)
@given(order=st.sampled_from(["X", "Y", "Z", "ZX", "XY", "YZ", "XZ"]),
       first=st.floats(-179, 179), second=st.floats(-89, 89), frames=st.integers(1, 5))
def test_fewer_axes_hold_exactly_what_their_channels_can(order, first, second, frames):
    """A rotation made of the joint's own axes comes back exactly, also across frames that wrap."""
    from handsplice.splice.rotations import euler_channels

    angles = np.array([first, second][: len(order)])
    track = angles + np.arange(frames)[:, None] * np.array([100.0, 0.0][: len(order)])  # crosses ±180
    q = Rotation.from_euler(order, track, degrees=True).as_quat().reshape(frames, 4)
    out = euler_channels(q, order, start=track[0])
    assert out.shape == (frames, len(order))
    np.testing.assert_allclose(out, track, atol=1e-6)


def _fewer_channels(m: Motion, keep: dict[str, list[str]]) -> Motion:
    """m with only the channels `keep` names for those joints (columns dropped, offsets renumbered)."""
    m = m.copy()
    cols, first = [], 0
    for j in m.joints:
        kept = [c for c in j.channels if c in keep.get(j.name, j.channels)]
        cols += [j.first_channel + j.channels.index(c) for c in kept]
        j.channels, j.first_channel = kept, first
        first += len(kept)
    m.data = m.data[:, cols]
    return parse_bvh(format_bvh(m))  # as a file would hold it


def test_hinge_fingers_in_the_hand_clip_are_grafted_whole(clip):
    """Hand-clip finger joints with one, two or no rotation channels (ValueError before): the
    grafted joints get three channels and carry exactly the hinge's rotation."""
    hand = clip(MANIP["left"], 300)
    names = [j.name for j in hand.joints]
    keep = {n: ["Xrotation"] for n in names if n.startswith("INDEX")}
    keep.update({n: ["Zrotation", "Xrotation"] for n in names if n.startswith("MIDDLE")})
    keep.update({n: [] for n in names if n.startswith("PINKY")})
    hinge = _fewer_channels(hand, keep)
    body = clip(BANDAI_WAVE)
    frames = np.linspace(0.0, 299.0, body.n_frames)
    out = splice_hand(body, hinge, find_arm(body, "left"), find_arm(hinge, "left"), frames)
    assert np.isfinite(out.data).all()
    pip = out.joints[out.joint_index("Hand_L_INDEX_PIP_FE")]
    assert len(pip.channels) == 3 and pip.channels[0] == "Xrotation"
    source = slerp_sample(Rotation.from_euler("X", hinge.data[:, rotation_columns(
        hinge.joints[hinge.joint_index("INDEX_PIP_FE")])], degrees=True).as_quat()[:, None], frames)[:, 0]
    written = Rotation.from_euler(pip.rotation_order, out.data[:, rotation_columns(pip)], degrees=True)
    assert np.degrees((written * Rotation.from_quat(source).inv()).magnitude()).max() < 1e-6


def test_hinge_fingers_on_the_body_get_the_part_they_can_hold(clip):
    """Body finger joints with a single rotation channel (mapping, not grafting): finite, and the
    written angle follows the hand clip's bend about that axis."""
    body = clip(CMU_WAVE, 400)
    keep = {j.name: ["Zrotation"] for j in body.joints if "Thumb" in j.name or "FingerBase" in j.name}
    hinge_body = _fewer_channels(body, keep)
    hand = clip(CMU_WAVE, 400)  # the same rig's fingers: mapped joint to joint
    frames = np.arange(400, dtype=float)
    arm = find_arm(hinge_body, "left")
    out = splice_hand(hinge_body, hand, arm, find_arm(hand, "left"), frames)
    assert np.isfinite(out.data).all() and out.n_channels == hinge_body.n_channels
    j = out.joints[out.joint_index("LThumb")]
    assert j.channels == ["Zrotation"]
    assert out.data[:, rotation_columns(j)].std() > 0.1  # animated from the hand clip
