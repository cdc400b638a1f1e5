"""Which joints are the forearm, hand and fingers of each side.

Names only say so much (`LeftShoulder` is a clavicle in HumanIK and `l_shoulder` an upper arm
elsewhere), so names find the candidates and structure decides: the hand is the joint the finger
chains hang from, the forearm is the hand's parent if that is an arm joint, the upper arm is the
forearm's parent, the torso is where the two arms meet.

A name is split into lower-case words (namespace `mixamorig:` dropped, camelCase, `_`, digits:
'LeftHandIndex1' -> left hand index 1, 'rindex1' -> r index 1, 'Hand_L' -> hand l), and the
words give its side and part.

finger_chains keys: 'thumb', 'index', 'middle', 'ring', 'pinky' for chains whose first joint names
its finger; 'fingers' for a chain starting at a joint that names no finger (CMU `LeftFingerBase`
-> `LFingers`/`LeftHandIndex1`, a palm joint); a repeated key gets a suffix ('fingers_2').
Each chain is a maximal unbranched run of finger joints, proximal -> distal; a joint with several
finger children ends its chain and each child starts one."""

from __future__ import annotations

import functools
import re
from collections.abc import Mapping
from dataclasses import dataclass, field

from handsplice.errors import JointRoleError
from handsplice.motion.skeleton import Motion

SIDES = ("left", "right")
FINGERS = ("thumb", "index", "middle", "ring", "pinky")
_SIDE_WORDS = {"l": "left", "left": "left", "r": "right", "right": "right"}
_FINGER_WORDS = {"thumb": "thumb", "index": "index", "middle": "middle", "mid": "middle", "ring": "ring",
                 "pinky": "pinky", "pinkie": "pinky", "little": "pinky"}
_GENERIC_FINGER = ("finger", "palm", "metacarpal", "knuckle")
_ARM_WORDS = ("arm", "elbow", "shoulder", "clavicle", "collar", "scapula", "humerus")
_HAND_WORDS = ("hand", "wrist")
_NOT_FINGER = ("twist", "roll", "prop", "weapon", "attach")
_PART_PREFIXES = _HAND_WORDS + _ARM_WORDS + tuple(_FINGER_WORDS) + _GENERIC_FINGER + ("fore", "upper", "lower")
# Anatomical joint codes (ManipNet THUMB_CMC_FE, INDEX_PIP_FE): segment numbers from 1.
_THUMB_CODES = {"cmc": 1, "mcp": 2, "ip": 3, "tip": 4}
_FINGER_CODES = {"mcp": 1, "pip": 2, "dip": 3, "tip": 4}
# Glove tools' hand rigs, beside the conventions above (HumanIK 'LeftHandIndex1', anatomical codes):
#   Manus Core     'L_Thumb_CMC' .. 'L_Thumb_TIP', 'L_Index_MCP' .. 'L_Index_TIP'   (codes, plus TIP)
#   StretchSense   Hand Engine's HumanIK names 'LeftHandThumb1' .. 'LeftHandPinky4' (digits)
#   Rokoko         'LeftFinger1Metacarpal', 'LeftFinger1Proximal' .. 'LeftFinger5Tip': Finger1 is the
#                  thumb (not 3ds Max's index), the segment is a word
_SEGMENT_WORDS = {"metacarpal": 1, "proximal": 2, "medial": 3, "intermediate": 3, "middle": 3, "distal": 4, "tip": 5}
_WORD = re.compile(r"[A-Z]+(?=[A-Z][a-z])|[A-Z]?[a-z]+|[A-Z]+|\d+")


@dataclass
class ArmRoles:
    side: str  # 'left' | 'right'
    forearm: int | None  # None: the clip starts at the wrist
    hand: int
    upper_arm: int | None
    fingers: list[int]  # every finger joint under the hand, file order
    finger_chains: dict[str, list[int]] = field(default_factory=dict)  # see module docstring


@dataclass
class _Name:
    side: str | None
    words: list[str]  # side words removed

    @property
    def text(self) -> str:
        return "".join(w for w in self.words if not w.isdigit())


@functools.lru_cache(maxsize=1 << 16)  # role search asks about the same names many times (big rigs)
def _parse_name(name: str) -> _Name:
    base = re.split(r"[:|]", name)[-1]
    words = [w.lower() for w in _WORD.findall(base)]
    if words and words[0] not in _SIDE_WORDS and words[0][0] in "lr":
        rest = words[0][1:]  # 'lhand', 'rindex' -> l hand, r index
        if rest.startswith(_PART_PREFIXES):
            words = [words[0][0], rest] + words[1:]
    side = next((_SIDE_WORDS[w] for w in words if w in _SIDE_WORDS), None)
    return _Name(side, [w for w in words if w not in _SIDE_WORDS])


def finger_label(name: str) -> tuple[str, int] | None:
    """('index', 2) for 'LeftHandIndex2', 'rindex2', 'INDEX_PIP_FE', 'index_02_l'; None when the
    name names no finger (e.g. CMU 'LFingers'). The segment comes from the name (trailing digits,
    anatomical codes, 3ds Max 'Finger12' = index segment 3, Rokoko 'Finger1Proximal' = thumb
    segment 2); 1 when the name does not say."""
    words = _parse_name(name).words
    finger = None
    for k, w in enumerate(words):
        finger = next((f for key, f in _FINGER_WORDS.items() if w.startswith(key)), None)
        if finger:
            break
        if w == "finger" and k + 2 < len(words) and words[k + 1] in "12345" and words[k + 2] in _SEGMENT_WORDS:
            return FINGERS[int(words[k + 1]) - 1], _SEGMENT_WORDS[words[k + 2]]  # Rokoko Finger1Proximal
        if w == "finger" and k + 1 < len(words) and words[k + 1].isdigit():  # biped Finger0..4
            digits = words[k + 1]
            if int(digits[0]) < 5:
                return FINGERS[int(digits[0])], 1 + (int(digits[1:]) if len(digits) > 1 else 0)
    if finger is None:
        return None
    tail = words[k + 1:]
    digits = [w for w in tail if w.isdigit()]
    if digits:
        return finger, int(digits[0])
    codes = _THUMB_CODES if finger == "thumb" else _FINGER_CODES
    for w in tail:
        if w in codes:
            return finger, codes[w]
    return finger, 1


def _is_finger(n: _Name, name: str) -> bool:
    return finger_label(name) is not None or any(w.startswith(_GENERIC_FINGER) for w in n.words)


def _is_arm(n: _Name) -> bool:
    return any(a in n.text for a in _ARM_WORDS) and "armature" not in n.text


def _is_hand(n: _Name) -> bool:
    return any(w in _HAND_WORDS for w in n.words)


def _skippable(name: str) -> bool:
    t = _parse_name(name).text
    return any(w in t for w in _NOT_FINGER)


def _seen(motion: Motion) -> str:
    return ", ".join(j.name for j in motion.joints)


def _ancestors(motion: Motion, i: int) -> list[int]:
    out = []
    while i >= 0:
        out.append(i)
        i = motion.joints[i].parent
    return out


def _lca(motion: Motion, joints: list[int]) -> int | None:
    common = None
    for i in joints:
        chain = _ancestors(motion, i)
        common = chain if common is None else [a for a in chain if a in set(common)]
    return common[0] if common else None


def _marked(motion: Motion) -> bool:
    """Does any arm, hand or finger joint carry a side?"""
    for j in motion.joints:
        n = _parse_name(j.name)
        if n.side and (_is_arm(n) or _is_hand(n) or _is_finger(n, j.name)):
            return True
    return False


def _index(motion: Motion, name: str, role: str) -> int:
    if not motion.has_joint(name):
        raise JointRoleError(f"joint map names {role} '{name}', which is not in the clip; joints seen: "
                             f"{_seen(motion)}")
    return motion.joint_index(name)


def _arm_parent(motion: Motion, i: int, side: str | None) -> int | None:
    """The parent of `i` (past twist/roll joints) if it is an arm joint, else None."""
    p = motion.joints[i].parent
    while p >= 0 and _skippable(motion.joints[p].name):
        p = motion.joints[p].parent
    if p < 0:
        return None
    n = _parse_name(motion.joints[p].name)
    if n.side not in (None, side):
        return None
    if _is_arm(n) or (n.side == side and motion.joints[p].parent >= 0 and not _is_hand(n)):
        return p
    return None


def _guess_hand(motion: Motion, side: str) -> int:
    sided = _marked(motion)
    mine = [(i, _parse_name(j.name)) for i, j in enumerate(motion.joints)]
    mine = [(i, n) for i, n in mine if n.side == side or (not sided and n.side is None)]
    fingers = [i for i, n in mine if _is_finger(n, motion.joints[i].name)]
    if fingers:
        hand = _lca(motion, fingers)
        while hand is not None and hand >= 0 and _is_finger(_parse_name(motion.joints[hand].name),
                                                             motion.joints[hand].name):
            hand = motion.joints[hand].parent
        if hand is not None and hand >= 0:
            return hand
    hands = [i for i, n in mine if _is_hand(n)]
    if hands:
        return min(hands, key=lambda i: len(_ancestors(motion, i)))
    raise JointRoleError(f"no {side} hand found (no {side} finger or hand/wrist joint); joints seen: "
                         f"{_seen(motion)}")


def _chains(motion: Motion, hand: int, fingers: list[int]) -> dict[str, list[int]]:
    inside = set(fingers)
    kids = {i: [k for k in motion.children(i) if k in inside] for i in fingers}
    roots = [i for i in fingers if motion.joints[i].parent not in inside]
    chains: dict[str, list[int]] = {}
    while roots:
        chain = [roots.pop(0)]
        while len(kids[chain[-1]]) == 1:
            chain.append(kids[chain[-1]][0])
        roots = sorted(roots + kids[chain[-1]])
        label = finger_label(motion.joints[chain[0]].name)
        key = label[0] if label else "fingers"
        k, n = key, 1
        while k in chains:
            n += 1
            k = f"{key}_{n}"
        chains[k] = chain
    return chains


def find_arm(motion: Motion, side: str, joint_map: Mapping | None = None) -> ArmRoles:
    """Roles of one side's arm. `joint_map` {forearm, hand, fingers} (joint names; fingers may be
    the chain roots or all of them) overrides the guess for whatever it names. In a rig whose
    joints carry no side (WRIST, INDEX_MCP, ...), the hand is taken to be `side`."""
    if side not in SIDES:
        raise ValueError(f"side must be 'left' or 'right', not {side!r}")
    jm = dict(joint_map.model_dump(exclude_none=True) if hasattr(joint_map, "model_dump") else joint_map or {})
    named_fingers = [_index(motion, n, "finger") for n in jm.get("fingers") or []]
    if jm.get("hand"):
        hand = _index(motion, jm["hand"], "hand")
    elif named_fingers:
        hand = _lca(motion, named_fingers)
        while hand is not None and hand in named_fingers:
            hand = motion.joints[hand].parent
        if hand is None or hand < 0:
            raise JointRoleError(f"the joint map's fingers do not hang from one hand joint; name the hand too. "
                                 f"Joints seen: {_seen(motion)}")
    else:
        hand = _guess_hand(motion, side)
    if named_fingers:
        below = set(named_fingers).union(*(motion.descendants(f) for f in named_fingers))
        fingers = sorted(below)
        if hand in below or any(hand not in _ancestors(motion, f) for f in fingers):
            raise JointRoleError(f"the joint map's fingers are not all below the hand "
                                 f"'{motion.joints[hand].name}'; joints seen: {_seen(motion)}")
    else:
        skipped = [i for i in motion.descendants(hand) if _skippable(motion.joints[i].name)]
        drop = set(skipped).union(*(motion.descendants(i) for i in skipped))
        fingers = sorted(set(motion.descendants(hand)) - drop)
    hand_side = _parse_name(motion.joints[hand].name).side or side
    if jm.get("forearm"):
        forearm = _index(motion, jm["forearm"], "forearm")
        if forearm not in _ancestors(motion, hand)[1:]:
            raise JointRoleError(f"joint map: forearm '{jm['forearm']}' is not above the hand "
                                 f"'{motion.joints[hand].name}'; joints seen: {_seen(motion)}")
    else:
        forearm = _arm_parent(motion, hand, hand_side)
    upper = _arm_parent(motion, forearm, hand_side) if forearm is not None else None
    return ArmRoles(side, forearm, hand, upper, fingers, _chains(motion, hand, fingers))


def sides_present(motion: Motion) -> list[str]:
    """Sides whose hand can be found, in ('left', 'right') order. [] for a rig whose joints
    carry no side (a hand-only clip such as ManipNet's WRIST/INDEX_MCP): the caller says which."""
    if not _marked(motion):
        return []
    out = []
    for side in SIDES:
        try:
            _guess_hand(motion, side)
            out.append(side)
        except JointRoleError:
            pass
    return out


def find_torso(motion: Motion, name: str | None = None) -> int:
    """The joint the shoulders hang from: where the two arms meet, or with one arm the first
    joint above its clavicle/upper arm that is not an arm joint."""
    if name:
        return _index(motion, name, "torso")
    tops = []
    for side in sides_present(motion) or SIDES[:1]:
        arm = find_arm(motion, side)
        top = next(i for i in (arm.upper_arm, arm.forearm, arm.hand) if i is not None)
        while (p := _arm_parent(motion, top, _parse_name(motion.joints[top].name).side or side)) is not None:
            top = p
        tops.append(top)
    torso = _lca(motion, tops) if len(tops) == 2 else motion.joints[tops[0]].parent
    if torso is None or torso < 0:
        raise JointRoleError(f"no torso: the arm chain starts at the root; joints seen: {_seen(motion)}")
    return torso
