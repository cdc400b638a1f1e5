"""Per-frame joint transforms <-> the BVH-like channel model, shared by the FBX and USD readers
and writers (formats that store transforms, not Euler channels)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from handsplice.motion.skeleton import POSITION_CHANNELS, ROTATION_CHANNELS, Joint, Motion

DEFAULT_ORDER = "ZXY"
_AGREE_DEG = 1e-3  # stored Euler channels are taken when they are the stored rotation (float32 both)
_MOVES = 1e-6  # a translation that varies by more than this (relative to the offset's size) is animated


def motion_from_transforms(names, parents, offsets, rot, trans, frame_time, layouts=None, end_sites=None,
                           name="clip", euler=None) -> Motion:
    """A Motion from per-frame local rotations (F, J, 4 xyzw) and translations (F, J, 3).

    `layouts`: each joint's channel names (as written by handsplice); else ZXY rotations on every
    joint and positions where the translation moves (always on the root). Euler channels are
    decoded continuously over time (frame 0 the plain triple); `euler` (F, rotation channels of
    the layouts, as written by handsplice) gives the file's own triples back on every frame
    where they are still the rotation (a wrap at ±180°, the other triple of a rotation, angles
    near gimbal lock: what rotations alone cannot tell or only coarsely)."""
    n = len(names)
    columns, joints = [], []
    for k in range(n):
        if layouts is not None:
            channels = list(layouts[k])
        else:
            t = trans[:, k]
            moves = t.size and np.abs(t - offsets[k]).max() > _MOVES * max(1.0, float(np.abs(offsets[k]).max()))
            channels = (list(POSITION_CHANNELS) if parents[k] < 0 or moves else []) + \
                [f"{a}rotation" for a in DEFAULT_ORDER]
        first = sum(len(c) for c in columns)
        columns.append(channels)
        end = end_sites[k] if end_sites is not None else None
        joints.append(Joint(names[k], parents[k], np.asarray(offsets[k], dtype=np.float64), channels,
                            None if end is None else np.asarray(end, dtype=np.float64), first))
    data = np.zeros((rot.shape[0], sum(len(c) for c in columns)))
    stored = 0
    for k, j in enumerate(joints):
        order = j.rotation_order
        if order:
            angles = euler_decode(rot[:, k], order)
            if euler is not None:
                own = euler[:, stored:stored + len(order)]
                stored += len(order)
                off = (Rotation.from_euler(order, own, degrees=True).inv() * Rotation.from_quat(rot[:, k])).magnitude()
                angles = np.where((np.degrees(off) <= _AGREE_DEG)[:, None], own, angles)
            cols = [j.first_channel + i for i, c in enumerate(j.channels) if c in ROTATION_CHANNELS]
            data[:, cols] = angles
        for axis, channel in enumerate(POSITION_CHANNELS):
            col = j.column(channel)
            if col is not None:
                data[:, col] = trans[:, k, axis]
    return Motion(joints, frame_time, data, name)


def euler_decode(q: np.ndarray, order: str) -> np.ndarray:
    """(F, 4) -> (F, len(order)) Euler degrees, continuous over time (no ±180° flips)."""
    from handsplice.splice.rotations import euler_channels

    return euler_channels(np.asarray(q, dtype=np.float64), order)


def rest_positions(motion: Motion) -> np.ndarray:
    """(J, 3) each joint's rest position in the clip's frame (the sum of offsets down the tree)."""
    world = np.zeros((len(motion.joints), 3))
    for k, j in enumerate(motion.joints):
        world[k] = j.offset + (world[j.parent] if j.parent >= 0 else 0.0)
    return world
