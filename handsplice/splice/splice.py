"""Write a hand clip's fingers, time-warped, onto a body clip (DESIGN.md step 9).

Two cases, chosen by what the body's hand has (needs_graft):
- mapping: the body has its own long fingers (three or more of index..pinky), or a coarse hand
  and a hand clip no finer (CMU onto CMU). Each body finger joint with a counterpart in the hand
  clip (same name, else same finger label and segment) gets the counterpart's pose relative to
  the palm; the others keep their channels.
- grafting: the body's hand has no fingers, or only coarse ones (CMU's FingerBase / HandIndex1 /
  Thumb mitten) while the hand clip has separate fingers. The hand clip's finger hierarchy is
  attached under the body's hand (graft.py); the coarse joints keep their channels: a mitten
  bone has no single counterpart among five fingers, and the output should carry the fingers
  the hand clip has rather than a mitten averaged from them.

Rest-pose correction (mapping). The palm frames B (body) and H (hand clip) give the constant
A = B H^T (palm.py). For a pair (body joint b, hand joint h) with rest bone directions u_b and
u_h, and G_h(t) h's rotation relative to the wrist, the body joint's rotation relative to its hand
is G_b(t) = A G_h(t) A^T Q, where Q is the smallest rotation taking u_b to A u_h. Then every mapped
bone points, relative to the palm, where the hand clip's does (G_b u_b = A G_h u_h); identical rigs
give A = Q = I, so the rotations are copied. Local channels follow as G_b(parent)^-1 G_b(b).

Nothing outside the spliced hand is touched: the output's other columns are the body's, bit for bit."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from handsplice.errors import HandspliceError, JointRoleError, OptionsError
from handsplice.motion.kinematics import local_rotations, rotation_columns
from handsplice.motion.roles import FINGERS, finger_label
from handsplice.motion.skeleton import Motion
from handsplice.splice.graft import graft_fingers
from handsplice.splice.palm import (LONG_FINGERS, PalmFrame, alignment, body_palm_frame,
                                    hand_clip_palm_frame, rest_position)
from handsplice.splice.rotations import (arc, conjugate_by, euler_channels, premultiply, reflect,
                                         slerp_half, slerp_sample)

WRIST_MODES = ("body", "hand", "blend")
MIN_MAPPED_FINGERS = 3  # long fingers a body hand needs to be mapped onto instead of grafted


def splice_hand(body: Motion, hand: Motion, body_arm, hand_arm, hand_frames: np.ndarray,
                wrist: str = "body", out: Motion | None = None, *,
                align: np.ndarray | None = None) -> Motion:
    """The body clip with one hand's fingers from `hand`, showing hand frame `hand_frames[i]`
    (fractional, the hand clip's own numbering) at body frame i.

    body_arm / hand_arm: roles (handsplice.motion.roles.ArmRoles) in `body` and `hand`.
    wrist: 'body' keeps the body's wrist; 'hand' takes the hand clip's wrist rotation relative to
    its forearm (the hand clip must have one); 'blend' is halfway between the two.
    out: a previous splice_hand result for this body (the other side), to add this side to.
    align: (3, 3) rotation from the hand clip's wrist frame (reflected, for a mirrored clip) to
    the body's hand frame, replacing the one the palm frames give (palm.py), e.g. one estimated
    from the aligned wrist orientations when the rigs' hand frames differ in a way rest geometry
    cannot show (finger roots on the wrist, as in CMU)."""
    if wrist not in WRIST_MODES:
        raise OptionsError(f"wrist must be one of {', '.join(WRIST_MODES)}, got {wrist!r}", code="wrist_invalid")
    frames = np.asarray(hand_frames, dtype=np.float64)
    if frames.shape != (body.n_frames,):
        raise HandspliceError(f"hand_frames has shape {frames.shape}, expected ({body.n_frames},): one per body frame",
                              code="hand_frames_invalid")
    if not np.all(np.isfinite(frames)):
        raise HandspliceError("hand_frames has NaN/inf entries: fill unmatched body frames before splicing",
                              code="hand_frames_invalid")
    if hand.n_frames == 0:
        raise HandspliceError(f"hand clip {hand.name!r} has no frames", code="hand_clip_empty")
    if wrist != "body" and hand_arm.forearm is None:
        raise OptionsError(f"wrist={wrist!r} takes the hand clip's wrist relative to its forearm, but "
                           f"{hand.name!r} has no forearm above {hand.joints[hand_arm.hand].name}; "
                           "use wrist='body'", code="wrist_needs_forearm")
    if body_arm.forearm is None:
        raise JointRoleError(f"the body clip has no forearm above {body.joints[body_arm.hand].name}: "
                             "the hand's size and palm side are read from it", code="joint_roles_not_found")
    work = _working_copy(body, out)
    idx = {i: work.joint_index(body.joints[i].name) for i in _arm_joints(body, body_arm)}
    b_hand, b_fore = idx[body_arm.hand], idx[body_arm.forearm]
    b_chains = {k: [idx[i] for i in v] for k, v in body_arm.finger_chains.items()}

    needed = sorted(set(hand.descendants(hand_arm.hand)) | set(_path(hand, hand_arm.forearm, hand_arm.hand)))
    q_src = local_rotations(_columns_of(hand, needed))
    local = np.tile(np.array([0.0, 0.0, 0.0, 1.0]), (body.n_frames, len(hand.joints), 1))
    local[:, needed] = slerp_sample(q_src[:, needed], frames)

    h_frame = hand_clip_palm_frame(hand, hand_arm.hand, hand_arm.finger_chains, hand_arm.side)
    s = h_frame.reflection
    local = reflect(local, s)
    start_frame = int(np.clip(np.rint(frames[0]), 0, hand.n_frames - 1))

    b_frame = body_palm_frame(work, b_fore, b_hand, b_chains, body_arm.side)
    a = alignment(b_frame, h_frame) if align is None else _rotation_matrix(align)
    if not needs_graft(body_arm, hand_arm):
        _map_fingers(work, b_hand, b_chains, b_frame, hand, hand_arm, h_frame, local, a, start_frame)
    else:
        work = graft_fingers(work, graft_parent(work, b_hand, b_chains), hand, hand_arm.hand, local, a,
                             b_frame.length / h_frame.length, s, start_frame, work.joints[b_hand].name)
        b_hand, b_fore = work.joint_index(body.joints[body_arm.hand].name), work.joint_index(body.joints[body_arm.forearm].name)

    if wrist != "body":
        _splice_wrist(work, b_hand, hand, hand_arm, local, a, s, wrist)
    return work


def needs_graft(body_arm, hand_arm) -> bool:
    """Graft when the body's hand has no fingers, or only a coarse hand (fewer than three long
    fingers, e.g. CMU's FingerBase/Thumb mitten) while the hand clip has more long fingers than
    it. Otherwise map: a detailed body hand, or a coarse one fed by the same coarse rig."""
    if not body_arm.fingers:
        return True
    body_long = sum(1 for k in LONG_FINGERS if body_arm.finger_chains.get(k))
    hand_long = sum(1 for k in LONG_FINGERS if hand_arm.finger_chains.get(k))
    return body_long < MIN_MAPPED_FINGERS and hand_long > body_long


def graft_parent(body: Motion, hand: int, chains: dict[str, list[int]]) -> int:
    """The joint grafted fingers hang from: the hand, unless a coarse hand has a palm joint, a
    non-thumb finger chain whose first joint sits on the wrist (CMU's LeftFingerBase: zero offset,
    its child at the knuckles). That joint, not the hand, carries the palm's rotation (in CMU
    13_26 it is 45° from LeftHand on average), and its rest frame is the hand's."""
    scale = max(float(np.linalg.norm(body.joints[hand].offset)), 1e-12)
    palms = [c[0] for k, c in chains.items() if k != "thumb" and k.split("_")[0] not in LONG_FINGERS
             and len(c) >= 2 and body.joints[c[0]].parent == hand
             and np.linalg.norm(body.joints[c[0]].offset) < 1e-6 * scale]
    return palms[0] if len(palms) == 1 else hand


def _rotation_matrix(m) -> np.ndarray:
    m = np.asarray(m, dtype=np.float64)
    if m.shape != (3, 3) or not np.allclose(m @ m.T, np.eye(3), atol=1e-6) or np.linalg.det(m) < 0:
        raise OptionsError("align must be a 3x3 rotation matrix", code="align_invalid")
    return m


def _working_copy(body: Motion, out: Motion | None) -> Motion:
    if out is None:
        return body.copy()
    if out.n_frames != body.n_frames or any(not out.has_joint(j.name) for j in body.joints):
        raise HandspliceError("out= must be an earlier splice_hand result for this same body clip",
                              code="splice_out_mismatch")
    return out.copy()


def _arm_joints(body: Motion, arm) -> list[int]:
    joints = [arm.forearm, arm.hand] + [i for chain in arm.finger_chains.values() for i in chain]
    return joints + list(body.descendants(arm.hand))


def _path(motion: Motion, top: int | None, joint: int) -> list[int]:
    """Joints from below `top` down to `joint` (inclusive); [] when top is None."""
    if top is None:
        return []
    path = []
    while joint != top:
        if joint < 0:
            raise HandspliceError(f"{motion.joints[top].name} is not above the hand", code="joint_roles_invalid")
        path.append(joint)
        joint = motion.joints[joint].parent
    return path[::-1]


def _columns_of(motion: Motion, joints: list[int]) -> Motion:
    """A view of `motion` whose local_rotations only convert `joints` (the rest read as identity)."""
    keep = set(joints)
    sub = [j if i in keep else type(j)(j.name, j.parent, j.offset, [], j.end_site, 0)
           for i, j in enumerate(motion.joints)]
    return Motion(sub, motion.frame_time, motion.data, motion.name)


def _bone(motion: Motion, joint: int, chain: list[int]) -> np.ndarray:
    """Rest direction of the bone a finger joint rotates, in its own frame."""
    k = chain.index(joint)
    if k + 1 < len(chain) and motion.joints[chain[k + 1]].parent == joint:
        v = motion.joints[chain[k + 1]].offset
    else:
        v = motion.joints[joint].end_site
        if v is None or np.linalg.norm(v) < 1e-9:
            kids = motion.children(joint)
            v = motion.joints[kids[0]].offset if kids else motion.joints[joint].offset
    return np.asarray(v, dtype=np.float64)


def _segments(motion: Motion, label: str, chain: list[int]) -> dict[int, int]:
    """{segment: joint} along a finger chain, from finger_label (position in the chain when the
    name does not say). Where two joints name one segment (ManipNet's THUMB_CMC_FE and
    THUMB_CMC_AA) the distal one stands for it; the proximal one's rotation is then carried in
    the relative-to-palm rotation of the distal one (hand clip) or kept (body)."""
    finger = label.split("_")[0]
    out: dict[int, int] = {}
    for k, j in enumerate(chain):
        fl = finger_label(motion.joints[j].name)
        out[fl[1] if fl and fl[0] == finger else k + 1] = j
    return out


def finger_pairs(body: Motion, b_chains: dict[str, list[int]], hand: Motion,
                 h_chains: dict[str, list[int]]) -> list[tuple[int, int]]:
    """(body joint, hand joint) pairs: a finger joint with the same name, else the same finger
    label and segment. Body joints without rotation channels are left out."""
    by_name = {hand.joints[i].name: i for chain in h_chains.values() for i in chain}
    pairs = []
    for label, chain in b_chains.items():
        if all(body.joints[j].name in by_name for j in chain):
            pairs += [(j, by_name[body.joints[j].name]) for j in chain]
        elif label in h_chains and label in FINGERS:
            bs, hs = _segments(body, label, chain), _segments(hand, label, h_chains[label])
            pairs += [(bs[k], hs[k]) for k in sorted(bs) if k in hs]
    return [(b, h) for b, h in pairs if body.joints[b].rotation_order]


def _map_fingers(work: Motion, b_hand: int, b_chains, b_frame: PalmFrame, hand: Motion, hand_arm,
                 h_frame: PalmFrame, local: np.ndarray, a: np.ndarray, start_frame: int) -> None:
    pairs = finger_pairs(work, b_chains, hand, hand_arm.finger_chains)
    if not pairs:
        return
    s = np.eye(3) if h_frame.reflection is None else h_frame.reflection
    f = work.n_frames
    # hand joints' rotations relative to the wrist
    g_hand = {hand_arm.hand: Rotation.identity(f)}
    for j in hand.descendants(hand_arm.hand):
        g_hand[j] = g_hand[hand.joints[j].parent] * Rotation.from_quat(local[:, j])
    h_chain_of = {i: c for c in hand_arm.finger_chains.values() for i in c}
    b_chain_of = {i: c for c in b_chains.values() for i in c}
    mapped = dict(pairs)
    body_local = local_rotations(_columns_of(work, work.descendants(b_hand)))
    g_body = {b_hand: Rotation.identity(f)}
    for j in work.descendants(b_hand):
        parent = g_body[work.joints[j].parent]
        if j not in mapped:
            g_body[j] = parent * Rotation.from_quat(body_local[:, j])
            continue
        h = mapped[j]
        u_b = _bone(work, j, b_chain_of.get(j, [j]))
        u_h = s @ _bone(hand, h, h_chain_of.get(h, [h]))
        q = arc(u_b, a @ u_h)
        g = Rotation.from_quat(conjugate_by(a, g_hand[h].as_quat())) * Rotation.from_matrix(q)
        g_body[j] = g
        new_local = (parent.inv() * g).as_quat()
        start = None
        if hand.joints[h].rotation_order == work.joints[j].rotation_order:
            start = hand.data[start_frame, rotation_columns(hand.joints[h])]
        cols = rotation_columns(work.joints[j])
        work.data[:, cols] = euler_channels(new_local, work.joints[j].rotation_order, start)


def _splice_wrist(work: Motion, b_hand: int, hand: Motion, hand_arm, local: np.ndarray,
                  a: np.ndarray, s: np.ndarray | None, mode: str) -> None:
    """Body wrist = Q_f A R_rel A^T, R_rel the hand clip's wrist relative to its forearm and Q_f
    the smallest rotation lining the hand clip's forearm bone up with the body's."""
    rel = Rotation.identity(work.n_frames)
    for j in _path(hand, hand_arm.forearm, hand_arm.hand):
        rel = rel * Rotation.from_quat(local[:, j])
    f_h = rest_position(hand, hand_arm.hand, hand_arm.forearm)
    if s is not None:
        f_h = s @ f_h
    q_f = arc(a @ f_h, work.joints[b_hand].offset)
    q = premultiply(q_f, conjugate_by(a, rel.as_quat()))
    joint = work.joints[b_hand]
    cols = rotation_columns(joint)
    if not cols:
        raise OptionsError(f"wrist={mode!r}: the body's {joint.name} has no rotation channels to write",
                           code="wrist_no_channels")
    current = Rotation.from_euler(joint.rotation_order, work.data[:, cols], degrees=True).as_quat()
    if mode == "blend":
        q = slerp_half(current, q)
    work.data[:, cols] = euler_channels(q, joint.rotation_order, work.data[0, cols])
