"""Palm frames: the constant rotation that relates one rig's hand frame to another's.

Every BVH rig has its own joint frames (CMU's hand is world-aligned in a T-pose, Bandai's bones
run along local X, ManipNet's hand-only rig is written in a left-handed frame). To put one rig's
fingers on another's hand we need, for each hand joint, an orthonormal *palm frame* in that
joint's rest coordinates: d = towards the knuckles, n = out of the palm, d x n. Then
A = B @ H.T maps hand-clip wrist coordinates to body hand coordinates.

Where the fingers are (a hand clip, a body with fingers), the frame comes from rest geometry:
d points at the knuckles' centroid, the palm normal is perpendicular to d and to the knuckle line
(index side minus little-finger side), with the sign a left or a right hand has in a right-handed
frame. A hand clip's fingers also say which side the palm is on (fingers curl towards it): when
that disagrees with the side rule, the clip is mirrored (ManipNet's are) and is reflected back.
A body hand without fingers gives d from its End Site (else it continues the forearm), and the
palm normal from the elbow: in the neutral posture rigs use (palms down in a T-pose, palms to
the thighs with the arms hanging) the palm faces along the elbow's flexion axis, and averaged
over the clip that axis, seen from the hand joint, falls close to one of its local axes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from handsplice.errors import JointRoleError
from handsplice.motion.kinematics import local_rotations, rotation_columns
from handsplice.motion.skeleton import Motion

LONG_FINGERS = ("index", "middle", "ring", "pinky")  # radial to ulnar
PALM_PER_FOREARM = 0.41  # wrist to knuckle centroid / elbow to wrist (Drillis & Contini 0.108/0.146 hand/forearm of stature, palm ~0.56 of the hand)
_SNAP_DEG = 30.0  # snap an estimated palm normal onto a joint axis this close to it


@dataclass
class PalmFrame:
    basis: np.ndarray  # (3, 3) columns d, n, d x n in the hand joint's rest frame
    length: float  # wrist to knuckles, file units
    mirrored: bool = False  # the clip's geometry is a mirror image of a `side` hand
    reflection: np.ndarray | None = None  # (3, 3) S that makes it a proper `side` hand, when mirrored


def side_sign(side: str) -> float:
    return 1.0 if side.lower().startswith("l") else -1.0


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-12 else v * 0.0


def rest_position(motion: Motion, joint: int, ancestor: int) -> np.ndarray:
    """Position of `joint` in `ancestor`'s frame with every rotation at zero (BVH rest)."""
    p = np.zeros(3)
    while joint != ancestor:
        if joint < 0:
            raise ValueError(f"{motion.joints[ancestor].name} is not an ancestor")
        p = p + motion.joints[joint].offset
        joint = motion.joints[joint].parent
    return p


def chain_tip(motion: Motion, chain: list[int], hand: int) -> np.ndarray:
    """Rest position of a finger chain's far end (its End Site if it has one)."""
    last = motion.joints[chain[-1]]
    tip = rest_position(motion, chain[-1], hand)
    return tip + last.end_site if last.end_site is not None else tip


def knuckle(motion: Motion, chain: list[int], hand: int) -> np.ndarray | None:
    """First point of a finger chain away from the wrist (CMU's FingerBase sits on the wrist)."""
    points = [rest_position(motion, j, hand) for j in chain] + [chain_tip(motion, chain, hand)]
    scale = max(float(np.linalg.norm(p)) for p in points)
    for p in points:
        if np.linalg.norm(p) > 1e-3 * scale:
            return p
    return None


def _frame(d: np.ndarray, n: np.ndarray) -> np.ndarray:
    d = _unit(d)
    n = _unit(n - d * float(d @ n))
    return np.column_stack([d, n, np.cross(d, n)])


def _long_knuckles(motion: Motion, chains: dict[str, list[int]], hand: int,
                   radial_only: bool = False) -> list[np.ndarray]:
    """Knuckles of the long fingers, index side first; with radial_only False, other non-thumb
    chains (a coarse hand's single finger block) follow."""
    labels = [x for x in LONG_FINGERS if x in chains]
    if not radial_only:
        labels += sorted(x for x in chains if x not in LONG_FINGERS and x != "thumb")
    out = []
    for label in labels:
        if chains.get(label):
            k = knuckle(motion, chains[label], hand)
            if k is not None:
                out.append(k)
    return out


def finger_palm_frame(motion: Motion, hand: int, chains: dict[str, list[int]], side: str) -> PalmFrame | None:
    """Palm frame from the fingers' rest geometry (None without a long finger and one more point)."""
    knuckles = _long_knuckles(motion, chains, hand)
    if not knuckles:
        return None
    d = _unit(np.mean(knuckles, axis=0))
    ordered = _long_knuckles(motion, chains, hand, radial_only=True)
    if len(ordered) >= 2:
        radial = ordered[0] - ordered[-1]
    elif chains.get("thumb"):
        radial = chain_tip(motion, chains["thumb"], hand)  # the thumb is on the index side
    else:
        return None
    radial = radial - d * float(d @ radial)
    if np.linalg.norm(radial) < 1e-6 * np.linalg.norm(knuckles[0]):
        return None
    n = side_sign(side) * np.cross(d, _unit(radial))
    return PalmFrame(_frame(d, n), float(np.linalg.norm(np.mean(knuckles, axis=0))))


def curl_direction(motion: Motion, hand: int, chains: dict[str, list[int]], n: np.ndarray,
                   max_frames: int = 400) -> float:
    """Mean (fingertip - knuckle) along n over the clip, as a fraction of finger length: > 0 when
    the long fingers curl towards n. Used to tell a mirrored hand clip from a proper one."""
    frames = np.unique(np.linspace(0, motion.n_frames - 1, min(max_frames, motion.n_frames)).astype(int))
    sub = Motion(motion.joints, motion.frame_time, motion.data[frames])
    q = local_rotations(sub)
    total, length = 0.0, 0.0
    for label in LONG_FINGERS:
        chain = chains.get(label)
        if not chain:
            continue
        k = knuckle(motion, chain, hand)
        if k is None:
            continue
        tip = _chain_tip_in_hand(motion, chain, hand, q)
        total += float(np.mean((tip - k) @ n))
        length += float(np.linalg.norm(chain_tip(motion, chain, hand) - k))
    return total / length if length > 0 else 0.0


def _chain_tip_in_hand(motion: Motion, chain: list[int], hand: int, q: np.ndarray) -> np.ndarray:
    """(F, 3) fingertip positions in the hand's frame, frames of `q`."""
    path = []
    j = chain[-1]
    while j != hand:
        path.append(j)
        j = motion.joints[j].parent
    path.reverse()
    rot = Rotation.identity(q.shape[0])
    pos = np.zeros((q.shape[0], 3))
    for j in path:
        pos = pos + rot.apply(motion.joints[j].offset)
        rot = rot * Rotation.from_quat(q[:, j])
    end = motion.joints[chain[-1]].end_site
    return pos + rot.apply(end) if end is not None else pos


def hand_clip_palm_frame(motion: Motion, hand: int, chains: dict[str, list[int]], side: str) -> PalmFrame:
    """Palm frame of a hand clip, flagging a mirrored rig (fingers curl to the back of the hand)."""
    frame = finger_palm_frame(motion, hand, chains, side)
    if frame is None:
        raise JointRoleError(
            f"the hand clip's fingers under {motion.joints[hand].name} do not define a palm "
            f"(need two long fingers, or one and a thumb); fingers seen: {sorted(chains)}")
    d, n = frame.basis[:, 0], frame.basis[:, 1]
    if curl_direction(motion, hand, chains, n) < -0.05:
        # the fingers curl to where a `side` hand's back would be: reflect across the knuckle
        # line; the palm stays where they curl, the thumb changes side
        radial = frame.basis[:, 2]
        frame.basis = _frame(d, -n)
        frame.mirrored = True
        frame.reflection = np.eye(3) - 2.0 * np.outer(radial, radial)
    return frame


def body_palm_frame(body: Motion, forearm: int, hand: int,
                    chains: dict[str, list[int]], side: str) -> PalmFrame:
    """Palm frame of a body hand: from its fingers if they define one, else from the hand's
    End Site / forearm direction and the elbow's flexion axis (see the module docstring)."""
    forearm_len = float(np.linalg.norm(body.joints[hand].offset))
    frame = finger_palm_frame(body, hand, chains, side)
    if frame is not None:
        return frame
    knuckles = _long_knuckles(body, chains, hand)
    end = body.joints[hand].end_site
    if knuckles:
        d = _unit(np.mean(knuckles, axis=0))
        length = float(np.linalg.norm(np.mean(knuckles, axis=0)))
    elif end is not None and np.linalg.norm(end) > 1e-6 * max(forearm_len, 1e-12):
        d, length = _unit(end), float(np.linalg.norm(end))
    else:
        d, length = _unit(body.joints[hand].offset), 0.0
    if not np.any(d):
        raise JointRoleError(f"cannot tell which way {body.joints[hand].name} points: its offset and End Site are zero")
    if not (0.15 * forearm_len <= length <= 1.0 * forearm_len):
        length = PALM_PER_FOREARM * forearm_len
    if chains.get("thumb"):
        thumb = chain_tip(body, chains["thumb"], hand)
        radial = thumb - d * float(d @ thumb)
        if np.linalg.norm(radial) > 1e-6 * forearm_len:
            n = side_sign(side) * np.cross(d, _unit(radial))
            return PalmFrame(_frame(d, n), length)
    n = side_sign(side) * elbow_axis_in_hand(body, forearm, hand)
    n = n - d * float(d @ n)
    if np.linalg.norm(n) < 0.1:  # the elbow never bends: fall back on the T-pose convention, palm down
        down = np.array([0.0, -1.0, 0.0])
        n = down - d * float(d @ down)
        if np.linalg.norm(n) < 1e-6:
            n = np.array([0.0, 0.0, 1.0])
    return PalmFrame(_frame(d, _snap(_unit(n), d)), length)


def elbow_axis_in_hand(body: Motion, forearm: int, hand: int) -> np.ndarray:
    """Mean of upper-arm x forearm over the clip, in the hand joint's frame (weighted by the
    sine of the elbow angle, so a straight elbow, whose axis is undefined, counts for nothing)."""
    rot_f, rot_h = _channel_rotation(body, forearm), _channel_rotation(body, hand)
    fore = rot_f.apply(body.joints[hand].offset)  # in the upper arm's frame
    u = np.broadcast_to(body.joints[forearm].offset, fore.shape)
    norm = np.linalg.norm(u, axis=1) * np.linalg.norm(fore, axis=1)
    axis = np.cross(u, fore) / np.where(norm > 0, norm, 1.0)[:, None]
    in_hand = (rot_f * rot_h).inv().apply(axis)
    return in_hand.mean(axis=0)


def _channel_rotation(motion: Motion, joint: int) -> Rotation:
    j = motion.joints[joint]
    if not j.rotation_order:
        return Rotation.identity(motion.n_frames)
    return Rotation.from_euler(j.rotation_order, motion.data[:, rotation_columns(j)], degrees=True)


def _snap(n: np.ndarray, d: np.ndarray) -> np.ndarray:
    """The signed joint axis nearest n when within _SNAP_DEG (rigs put the palm on an axis)."""
    axes = np.vstack([np.eye(3), -np.eye(3)])
    axes = axes[np.abs(axes @ d) < np.sin(np.radians(20.0))]
    if len(axes) == 0:
        return n
    best = axes[np.argmax(axes @ n)]
    return best if float(best @ n) >= np.cos(np.radians(_SNAP_DEG)) else n


def alignment(body_frame: PalmFrame, hand_frame: PalmFrame) -> np.ndarray:
    """(3, 3) rotation taking (reflected, if mirrored) hand-clip wrist coordinates to body hand coordinates."""
    return body_frame.basis @ hand_frame.basis.T
