"""A clip aligned with itself, or with a copy resampled to another rate, is the identity: within
0.05 body frames everywhere, ends included, in both endpoint modes, whatever rounding the frame
time was stored with."""

from __future__ import annotations

import numpy as np
import pytest

from handsplice.motion import Joint, Motion
from handsplice.motion.bvh import read_bvh
from handsplice.motion.kinematics import euler_from_quat, local_rotations
from handsplice.pipeline import splice_motions
from handsplice.splice.rotations import slerp_sample

CLIPS = ["body_cmu_13_26_direct_traffic_wave.bvh", "body_cmu_01_01_playground_jumps.bvh"]


def _frames(result) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in result.alignment["hand_frame_for_body_frame"]], float)


def resampled(motion: Motion, fps: float, frame_time: float | None = None) -> Motion:
    """The same performance sampled at `fps` over the same span (rotations slerped, positions
    linear), stored with `frame_time` (a rounded one, as files have it)."""
    duration = (motion.n_frames - 1) / motion.fps
    n = int(round(duration * fps)) + 1
    at = np.arange(n) / fps * motion.fps  # source frame of each new frame
    q = slerp_sample(local_rotations(motion), at)
    src = np.arange(motion.n_frames)
    data = np.empty((n, motion.n_channels))
    for j, joint in enumerate(motion.joints):
        for c, ch in enumerate(joint.channels):
            if ch.endswith("position"):
                col = joint.first_channel + c
                data[:, col] = np.interp(at, src, motion.data[:, col])
        if joint.rotation_order:
            cols = [joint.column(f"{ax}rotation") for ax in joint.rotation_order]
            data[:, cols] = euler_from_quat(q[:, j], joint.rotation_order, None)
    joints = [Joint(j.name, j.parent, j.offset.copy(), list(j.channels),
                    None if j.end_site is None else j.end_site.copy(), j.first_channel) for j in motion.joints]
    return Motion(joints, frame_time or 1 / fps, data, f"{motion.name}_{fps:g}")


@pytest.fixture(scope="module")
def clips(mocap_dir):
    out = {}
    for name in CLIPS:
        m = read_bvh(mocap_dir / name)  # stored at .0083333 s: 120.0005 fps
        out[name] = Motion(m.joints, m.frame_time, m.data[1:602], m.name)  # 5 s (frame 0 is a capture glitch)
    return out


@pytest.mark.parametrize("endpoints", ["fixed", "open"])
@pytest.mark.parametrize("name", CLIPS)
def test_a_clip_aligned_with_itself_is_the_identity(clips, name, endpoints):
    body = clips[name]
    frames = _frames(splice_motions(body, body, options={"endpoints": endpoints}))
    assert not np.isnan(frames).any()
    assert np.abs(frames - np.arange(body.n_frames)).max() < 0.05


@pytest.mark.parametrize("endpoints", ["fixed", "open"])
@pytest.mark.parametrize("fps, frame_time", [(60.0, 0.0166667), (90.0, None), (30.0, 0.0333333)])
def test_a_copy_at_another_rate_aligns_as_the_identity(clips, fps, frame_time, endpoints):
    body = clips[CLIPS[0]]
    hand = resampled(body, fps, frame_time)
    frames = _frames(splice_motions(body, hand, options={"endpoints": endpoints}))
    assert not np.isnan(frames).any()
    body_in_hand_frames = np.arange(body.n_frames) / body.fps * hand.fps
    error_body_frames = np.abs(frames - body_in_hand_frames) / hand.fps * body.fps
    assert error_body_frames.max() < 0.05, (error_body_frames.argmax(), error_body_frames.max())
