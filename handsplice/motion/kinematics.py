"""Channels <-> rotations, and forward kinematics, vectorised over frames.

Quaternions are scipy's (x, y, z, w). BVH rotation channels compose in file order as intrinsic
rotations: 'Zrotation Xrotation Yrotation' means R = Rz @ Rx @ Ry, scipy's from_euler('ZXY')."""

from __future__ import annotations

import warnings

import numpy as np
from scipy.spatial.transform import Rotation

from handsplice.motion.skeleton import POSITION_CHANNELS, ROTATION_CHANNELS, Joint, Motion, joint_depths

_IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])


def rotation_columns(joint: Joint) -> list[int]:
    """Columns of the joint's rotation channels, in file order (matching joint.rotation_order)."""
    return [joint.first_channel + k for k, c in enumerate(joint.channels) if c in ROTATION_CHANNELS]


def local_rotations(motion: Motion, joints=None) -> np.ndarray:
    """(F, J, 4) each joint's rotation relative to its parent; identity without rotation channels
    (and for joints outside `joints`, when given)."""
    q = np.tile(_IDENTITY, (motion.n_frames, len(motion.joints), 1))
    for i in range(len(motion.joints)) if joints is None else joints:
        order = motion.joints[i].rotation_order
        if order and motion.n_frames:
            q[:, i] = Rotation.from_euler(order, motion.data[:, rotation_columns(motion.joints[i])],
                                          degrees=True).as_quat()
    return q


def local_translations(motion: Motion) -> np.ndarray:
    """(F, J, 3) the offset, each component replaced by its position channel when the joint has one."""
    t = np.tile(np.stack([j.offset for j in motion.joints]), (motion.n_frames, 1, 1)).astype(np.float64)
    for i, j in enumerate(motion.joints):
        for axis, name in enumerate(POSITION_CHANNELS):
            col = j.column(name)
            if col is not None:
                t[:, i, axis] = motion.data[:, col]
    return t


def _parents_first(motion: Motion) -> list[int]:
    depth = joint_depths([j.parent for j in motion.joints])
    return sorted(range(len(motion.joints)), key=depth.__getitem__)


def with_ancestors(motion: Motion, joints) -> set[int]:
    out = set()
    for j in joints:
        while j >= 0 and j not in out:
            out.add(j)
            j = motion.joints[j].parent
    return out


def forward_kinematics(motion: Motion, local_rot: np.ndarray | None = None, joints=None
                       ) -> tuple[np.ndarray, np.ndarray]:
    """-> global positions (F, J, 3) and global rotations (F, J, 4) in the file's world frame.

    `local_rot` (F, J, 4) replaces the rotations from the channels (e.g. spliced or resampled).
    `joints`: only these (and their ancestors) are computed, the rest stay zero; long takes
    need the arms, not the legs."""
    needed = None if joints is None else with_ancestors(motion, joints)
    if local_rot is None:
        local_rot = local_rotations(motion, None if needed is None else sorted(needed))
    trans = local_translations(motion)
    f, n = local_rot.shape[:2]
    pos = np.zeros((f, n, 3))
    rot = np.zeros((f, n, 4))
    if f == 0:
        return pos, rot
    for i in _parents_first(motion):
        if needed is not None and i not in needed:
            continue
        p = motion.joints[i].parent
        local = Rotation.from_quat(local_rot[:, i])
        if p < 0:
            pos[:, i] = trans[:, i]
            rot[:, i] = local.as_quat()
        else:
            parent = Rotation.from_quat(rot[:, p])
            pos[:, i] = pos[:, p] + parent.apply(trans[:, i])
            rot[:, i] = (parent * local).as_quat()
    return pos, rot


def end_site_positions(motion: Motion, global_pos: np.ndarray, global_rot: np.ndarray
                       ) -> dict[int, np.ndarray]:
    """{joint index: (F, 3)} world position of each joint's End Site."""
    return {
        i: global_pos[:, i] + Rotation.from_quat(global_rot[:, i]).apply(j.end_site)
        for i, j in enumerate(motion.joints)
        if j.end_site is not None and global_pos.shape[0]
    }


def euler_from_quat(q: np.ndarray, order: str, reference_deg: np.ndarray | None = None) -> np.ndarray:
    """(F, 4) quaternions -> (F, 3) Euler degrees in channel `order` (e.g. 'ZXY'), for writing
    rotations back into channels without the ±180° jumps a plain conversion produces.

    Every Tait-Bryan rotation has two Euler triples, (a, b, c) and (a+180, 180-b, c+180), each
    defined up to multiples of 360. With `reference_deg` (F, 3) we pick, per frame, the triple
    nearest to it; without, the triple nearest to the previous frame's (frame 0 as scipy gives it)."""
    order = order.upper()
    if len(order) != 3 or len(set(order)) != 3 or set(order) - set("XYZ"):
        raise ValueError(f"euler_from_quat needs three distinct axes, got {order!r}")
    q = np.asarray(q, dtype=np.float64).reshape(-1, 4)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # gimbal lock: scipy still returns a valid triple
        base = Rotation.from_quat(q).as_euler(order, degrees=True)
    alt = base + np.array([180.0, 0.0, 180.0])
    alt[:, 1] = 180.0 - base[:, 1]
    if reference_deg is not None:
        ref = np.broadcast_to(np.asarray(reference_deg, dtype=np.float64), base.shape)
        a, b = _nearest(base, ref), _nearest(alt, ref)
        use_alt = _dist(b, ref) < _dist(a, ref)
        return np.where(use_alt[:, None], b, a)
    if len(base) < 2:
        return base
    # Switching family between frames t-1 and t is better exactly when base[t] is nearer to
    # alt[t-1] than to base[t-1] (the two families are mirror images, so this holds whatever
    # family frame t-1 ended up in); the family of frame t is the parity of switches so far.
    flips = _dist(_wrap(base[1:] - alt[:-1]), 0) < _dist(_wrap(base[1:] - base[:-1]), 0)
    use_alt = np.concatenate(([False], np.cumsum(flips) % 2 == 1))
    out = np.where(use_alt[:, None], alt, base)
    return np.unwrap(out, period=360.0, axis=0)


def set_joint_rotations(motion: Motion, index: int, q: np.ndarray) -> None:
    """Write (F, 4) rotations into joint `index`'s three rotation channels, in place, choosing the
    Euler triples nearest to the values already there (so untouched frames keep their numbers)."""
    j = motion.joints[index]
    cols = rotation_columns(j)
    motion.data[:, cols] = euler_from_quat(q, j.rotation_order, motion.data[:, cols])


def _wrap(d: np.ndarray) -> np.ndarray:
    return (d + 180.0) % 360.0 - 180.0


def _nearest(angles: np.ndarray, ref: np.ndarray) -> np.ndarray:
    return ref + _wrap(angles - ref)


def _dist(d: np.ndarray, ref) -> np.ndarray:
    return np.sum((d - ref) ** 2, axis=-1)
