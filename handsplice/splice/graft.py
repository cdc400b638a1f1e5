"""Grafting: copy a hand clip's finger hierarchy under a body hand that has none.

The grafted joints keep the hand clip's structure, rotation channels and channel order; offsets
and End Sites are scaled to the body's hand. The constant rest alignment A (hand-clip wrist
frame -> body hand frame, see palm.py) is baked into the finger roots: their offsets become
A @ offset and their rotations A @ R(t), so everything below a root is the hand clip's own
numbers. A mirrored hand clip is reflected first (offsets S @ o, rotations S R S)."""

from __future__ import annotations

import numpy as np

from handsplice.motion.skeleton import ROTATION_CHANNELS, Joint, Motion
from handsplice.splice.rotations import euler_channels, premultiply

DEFAULT_ORDER = ("Zrotation", "Xrotation", "Yrotation")


def graft_fingers(body: Motion, body_hand: int, hand: Motion, wrist: int, local: np.ndarray,
                  align: np.ndarray, scale: float, reflection: np.ndarray | None = None,
                  start_frame: int = 0, prefix: str | None = None) -> Motion:
    """A new Motion: `body` with `hand`'s joints below `wrist` attached under `body_hand`, named
    f"{prefix}_{name}" (prefix: body_hand's name) so the two sides never collide.

    local: (F_body, J_hand, 4) the hand clip's local rotations already sampled at the body's
    frames (and reflected, S R S, when `reflection` is given: it is applied here to the offsets). New columns go where the joints go in depth-first order; every other column is the
    body's, copied bit for bit. Joints whose rotation is the clip's own start their Euler angles in
    the clip's numbers at `start_frame`."""
    sub = hand.descendants(wrist)
    if not sub:
        return body.copy()
    out = body.copy()
    insert_at = max([body_hand] + body.descendants(body_hand)) + 1
    col = max(body.joints[i].first_channel + len(body.joints[i].channels)
              for i in [body_hand] + body.descendants(body_hand))
    taken = {j.name for j in body.joints}
    new_index = {hj: insert_at + k for k, hj in enumerate(sub)}
    s = np.eye(3) if reflection is None else reflection
    new_joints: list[Joint] = []
    columns: list[np.ndarray] = []
    n_cols = 0
    for hj in sub:
        src = hand.joints[hj]
        is_root = src.parent == wrist
        m = scale * (align @ s if is_root else s)
        rot_channels = [c for c in src.channels if c in ROTATION_CHANNELS]
        # a new joint holds the whole rotation (the alignment and reflection turn a hinge's axis):
        # a source with fewer than three rotation channels gets the missing axes after its own
        rot_channels += [c for c in DEFAULT_ORDER if c not in rot_channels]
        order = "".join(c[0] for c in rot_channels)
        q = local[:, hj]
        start = None
        if is_root:
            q = premultiply(align, q)
        elif reflection is None and src.rotation_order == order:
            start = _angles_at(hand, hj, start_frame)
        columns.append(euler_channels(q, order, start))
        name = _unique(f"{prefix or body.joints[body_hand].name}_{src.name}", taken)
        parent = body_hand if is_root else new_index[src.parent]
        new_joints.append(Joint(name, parent, m @ src.offset, rot_channels,
                                None if src.end_site is None else m @ src.end_site, col + n_cols))
        n_cols += 3

    shift = len(sub)
    for j in out.joints:
        if j.parent >= insert_at:
            j.parent += shift
        if j.first_channel >= col:
            j.first_channel += n_cols
    out.joints[body_hand].end_site = None  # its fingers now say where the hand ends
    joints = out.joints[:insert_at] + new_joints + out.joints[insert_at:]
    data = np.concatenate([body.data[:, :col], *columns, body.data[:, col:]], axis=1)
    return Motion(joints, body.frame_time, data, body.name)


def _angles_at(hand: Motion, joint: int, frame: int) -> np.ndarray | None:
    j = hand.joints[joint]
    cols = [j.first_channel + k for k, c in enumerate(j.channels) if c in ROTATION_CHANNELS]
    return hand.data[frame, cols] if hand.n_frames else None


def _unique(name: str, taken: set[str]) -> str:
    base, k = name, 2
    while name in taken:
        name, k = f"{base}_{k}", k + 1
    taken.add(name)
    return name
