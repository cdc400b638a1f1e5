
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from handsplice.motion.bvh import parse_bvh, read_bvh
from handsplice.motion.kinematics import (end_site_positions, euler_from_quat, forward_kinematics,
                                          local_rotations, local_translations, rotation_columns,
                                          set_joint_rotations)



def chain(root_channels: str, mid_channels: str, rows: list[list[float]]):
    """Root at the origin -> Mid at (1,0,0) -> Tip at (0,1,0), End Site (0,0,1) below Tip."""
    data = "\n".join(" ".join(str(v) for v in r) for r in rows)
    nr, nm = len(root_channels.split()), len(mid_channels.split())
    return parse_bvh(f"""HIERARCHY
ROOT Root
{{
OFFSET 0 0 0
CHANNELS {nr} {root_channels}
JOINT Mid
{{
OFFSET 1 0 0
CHANNELS {nm} {mid_channels}
JOINT Tip
{{
OFFSET 0 1 0
End Site
{{
OFFSET 0 0 1
}}
}}
}}
}}
MOTION
Frames: {len(rows)}
Frame Time: 0.01
{data}
""")


def test_rest_pose_is_the_offsets():
    m = chain("Zrotation Xrotation Yrotation", "Zrotation Xrotation Yrotation", [[0] * 6])
    pos, rot = forward_kinematics(m)
    np.testing.assert_allclose(pos[0], [[0, 0, 0], [1, 0, 0], [1, 1, 0]], atol=1e-12)
    np.testing.assert_allclose(np.abs(rot[0, :, 3]), 1)
    np.testing.assert_allclose(end_site_positions(m, pos, rot)[2][0], [1, 1, 1], atol=1e-12)


def test_root_rotation_carries_the_chain():
    # Rz(90): x -> y, y -> -x.
    m = chain("Zrotation Xrotation Yrotation", "Zrotation Xrotation Yrotation", [[90, 0, 0, 0, 0, 0]])
    pos, _ = forward_kinematics(m)
    np.testing.assert_allclose(pos[0], [[0, 0, 0], [0, 1, 0], [-1, 1, 0]], atol=1e-12)


@pytest.mark.parametrize("channels, expected_tip", [
    # R = Rz(90) Rx(90): Rx takes (0,1,0) to (0,0,1), Rz keeps it.
    ("Zrotation Xrotation", [1, 0, 1]),
    # R = Rx(90) Rz(90): Rz takes (0,1,0) to (-1,0,0), Rx keeps it.
    ("Xrotation Zrotation", [0, 0, 0]),
])
def test_channel_order_is_the_composition_order(channels, expected_tip):
    m = chain("Yrotation", channels, [[0, 90, 90]])
    pos, _ = forward_kinematics(m)
    np.testing.assert_allclose(pos[0, 2], expected_tip, atol=1e-12)


def test_three_axis_order_zxy_with_end_site():
    # Mid R = Rz(90) Rx(90) Ry(90). Tip offset (0,1,0): Ry keeps it, Rx -> (0,0,1), Rz keeps it.
    # End Site (0,0,1) from Tip (identity local): Ry -> (1,0,0), Rx keeps, Rz -> (0,1,0).
    m = chain("Yrotation", "Zrotation Xrotation Yrotation", [[0, 90, 90, 90]])
    pos, rot = forward_kinematics(m)
    np.testing.assert_allclose(pos[0, 2], [1, 0, 1], atol=1e-12)
    np.testing.assert_allclose(end_site_positions(m, pos, rot)[2][0], [1, 1, 1], atol=1e-12)


def test_position_channels_on_root_and_non_root_joint():
    m = chain("Xposition Yposition Zposition Zrotation", "Yposition Xrotation", [[10, 0, 0, 90, 5, 0]])
    t = local_translations(m)
    np.testing.assert_allclose(t[0, 1], [1, 5, 0])  # Yposition replaces the offset's y only
    pos, _ = forward_kinematics(m)
    # Root at (10,0,0), Rz(90) maps Mid's (1,5,0) to (-5,1,0).
    np.testing.assert_allclose(pos[0, 1], [5, 1, 0], atol=1e-12)
    np.testing.assert_allclose(pos[0, 2], [4, 1, 0], atol=1e-12)


def test_joint_without_rotation_channels_is_identity():
    m = chain("Xposition Yposition Zposition", "Yrotation", [[1, 2, 3, 30], [0, 0, 0, 0]])
    q = local_rotations(m)
    np.testing.assert_allclose(q[:, 0], [[0, 0, 0, 1]] * 2)
    np.testing.assert_allclose(q[:, 2], [[0, 0, 0, 1]] * 2)
    np.testing.assert_allclose(Rotation.from_quat(q[0, 1]).magnitude(), np.radians(30))


def test_local_rot_override():
    m = chain("Yrotation", "Yrotation", [[0, 0]])
    q = local_rotations(m)
    q[0, 0] = Rotation.from_euler("Z", 90, degrees=True).as_quat()
    pos, _ = forward_kinematics(m, local_rot=q)
    np.testing.assert_allclose(pos[0, 2], [-1, 1, 0], atol=1e-12)


ORDERS = ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"]


@settings(max_examples=50, deadline=None)
@given(st.sampled_from(ORDERS),
       st.lists(st.tuples(st.floats(-179, 179), st.floats(-89, 89), st.floats(-179, 179)), min_size=1, max_size=5))
def test_euler_quat_euler_round_trip(order, angles):
    e = np.array(angles)
    q = Rotation.from_euler(order, e, degrees=True).as_quat()
    back = euler_from_quat(q, order, reference_deg=e)
    np.testing.assert_allclose(back, e, atol=1e-6)
    same = Rotation.from_euler(order, euler_from_quat(q, order), degrees=True)
    assert np.all((same.inv() * Rotation.from_quat(q)).magnitude() < 1e-9)


@pytest.mark.parametrize("order", ORDERS)
def test_euler_is_continuous_through_wrap_and_gimbal_regions(order):
    t = np.linspace(0, 1, 400)
    # Spins past ±180 on the first axis while the middle axis sweeps past 90° (the canonical
    # range flips family there).
    rot = Rotation.from_euler(order, np.stack([720 * t, 170 * np.sin(np.pi * t), 30 * t], 1), degrees=True)
    e = euler_from_quat(rot.as_quat(), order)
    assert np.abs(np.diff(e, axis=0)).max() < 20
    back = Rotation.from_euler(order, e, degrees=True)
    assert (back.inv() * rot).magnitude().max() < 1e-9


def test_reference_picks_the_equivalent_triple_nearest_to_it():
    e = np.array([[30.0, 60.0, -20.0]])
    q = Rotation.from_euler("ZXY", e, degrees=True).as_quat()
    alt = np.array([[30 + 180 + 360, 180 - 60, -20 + 180 - 720]])
    np.testing.assert_allclose(euler_from_quat(q, "ZXY", alt + 1), alt, atol=1e-9)
    np.testing.assert_allclose(euler_from_quat(q, "ZXY", e + 720), e + 720, atol=1e-9)


def test_euler_rejects_non_three_axis_orders():
    with pytest.raises(ValueError):
        euler_from_quat(np.array([[0, 0, 0, 1.0]]), "ZX")


def test_set_joint_rotations_keeps_unchanged_frames_bit_for_bit(mocap_dir):
    m = read_bvh(mocap_dir / "body_cmu_13_26_direct_traffic_wave.bvh")
    i = m.joint_index("LThumb")
    before = m.data.copy()
    set_joint_rotations(m, i, local_rotations(m)[:, i])
    cols = rotation_columns(m.joints[i])
    np.testing.assert_allclose(m.data[:, cols], before[:, cols], atol=1e-9)
    other = [c for c in range(m.n_channels) if c not in cols]
    np.testing.assert_array_equal(m.data[:, other], before[:, other])


@pytest.mark.parametrize("name", ["body_cmu_13_26_direct_traffic_wave.bvh",
                                  "body_bandai_dataset-1_dance-short_normal_001.bvh",
                                  "hand_manipnet_mug1_leftHand.bvh"])
def test_real_clip_bone_lengths_stay_constant(mocap_dir, name):
    m = read_bvh(mocap_dir / name)
    pos, rot = forward_kinematics(m)
    trans = local_translations(m)
    for i, j in enumerate(m.joints):
        if j.parent >= 0:
            length = np.linalg.norm(pos[:, i] - pos[:, j.parent], axis=1)
            np.testing.assert_allclose(length, np.linalg.norm(trans[:, i], axis=1), atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(rot, axis=2), 1, atol=1e-9)


def test_bandai_position_channels_equal_offsets_below_hips(mocap_dir):
    m = read_bvh(mocap_dir / "body_bandai_dataset-1_dance-short_normal_001.bvh")
    t = local_translations(m)
    hips = m.joint_index("Hips")
    for i, j in enumerate(m.joints):
        if i not in (0, hips):
            np.testing.assert_allclose(t[:, i], np.broadcast_to(j.offset, t[:, i].shape), atol=1e-3)
