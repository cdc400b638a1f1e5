"""Glove tools' hand rigs (Manus, StretchSense, Rokoko): every finger found, named and ordered,
in a hand-only export and under a body's hand."""

from __future__ import annotations

import numpy as np
import pytest

from handsplice.motion import Joint, Motion
from handsplice.motion.roles import FINGERS, find_arm, finger_label

ROT = ["Zrotation", "Xrotation", "Yrotation"]


def rig(names_by_parent: list[tuple[str, str | None]]) -> Motion:
    joints, index = [], {}
    for k, (name, parent) in enumerate(names_by_parent):
        channels = ["Xposition", "Yposition", "Zposition"] + ROT if parent is None else ROT
        first = sum(len(j.channels) for j in joints)
        joints.append(Joint(name, index[parent] if parent else -1, np.array([0.0, 1.0, 0.0]), channels, None, first))
        index[name] = k
    return Motion(joints, 1 / 60, np.zeros((2, sum(len(j.channels) for j in joints))))


def hand(root: str, fingers: dict[str, list[str]], parent: str | None = None) -> list[tuple[str, str | None]]:
    out = [(root, parent)]
    for chain in fingers.values():
        above = root
        for name in chain:
            out.append((name, above))
            above = name
    return out


def manus(s: str) -> dict[str, list[str]]:
    return {"thumb": [f"{s}_Thumb_CMC", f"{s}_Thumb_MCP", f"{s}_Thumb_IP", f"{s}_Thumb_TIP"],
            **{f: [f"{s}_{f.capitalize()}_{c}" for c in ("MCP", "PIP", "DIP", "TIP")] for f in FINGERS[1:]}}


def stretchsense(s: str) -> dict[str, list[str]]:
    side = {"L": "Left", "R": "Right"}[s]
    return {f: [f"{side}Hand{f.capitalize()}{k}" for k in range(1, 5)] for f in FINGERS}


def rokoko(s: str) -> dict[str, list[str]]:
    side = {"L": "Left", "R": "Right"}[s]
    segs = {"thumb": ("Metacarpal", "Proximal", "Distal", "Tip")}
    return {f: [f"{side}Finger{n + 1}{seg}" for seg in segs.get(f, ("Metacarpal", "Proximal", "Medial", "Distal"))]
            for n, f in enumerate(FINGERS)}


@pytest.mark.parametrize("preset", [manus, stretchsense, rokoko])
def test_glove_rig_fingers_named_and_ordered(preset):
    for s, side, hand_name in (("L", "left", "L_Hand"), ("R", "right", "RightHand")):
        chains = preset(s)
        for finger, names in chains.items():
            labels = [finger_label(n) for n in names]
            assert [lab[0] for lab in labels] == [finger] * len(names), names
            segments = [lab[1] for lab in labels]
            assert segments == sorted(segments) and len(set(segments)) == len(segments), names
        # a hand-only glove export: the hand is the root
        m = rig(hand(hand_name, chains))
        arm = find_arm(m, side)
        assert m.joints[arm.hand].name == hand_name and arm.forearm is None
        assert set(arm.finger_chains) == set(FINGERS)
        for finger, names in chains.items():
            assert [m.joints[j].name for j in arm.finger_chains[finger]] == names


def test_rokoko_body_with_glove_fingers():
    body = [("Hips", None), ("Spine", "Hips"), ("LeftShoulder", "Spine"), ("LeftArm", "LeftShoulder"),
            ("LeftForeArm", "LeftArm")]
    m = rig(body + hand("LeftHand", rokoko("L"), parent="LeftForeArm"))
    arm = find_arm(m, "left")
    assert m.joints[arm.hand].name == "LeftHand" and m.joints[arm.forearm].name == "LeftForeArm"
    assert [m.joints[j].name for j in arm.finger_chains["thumb"]][0] == "LeftFinger1Metacarpal"
    assert len(arm.fingers) == 20
