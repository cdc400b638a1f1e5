import warnings

import numpy as np
import pytest

from handsplice.errors import JointRoleError
from handsplice.motion.bvh import read_bvh
from handsplice.motion.roles import finger_label, find_arm, find_torso, sides_present
from handsplice.motion.skeleton import Joint, Motion

from conftest import MOCAP  # noqa: E402  (the mocap_dir fixture lives there too)


def rig(tree) -> Motion:
    """(name, [children]) -> a Motion with 3 rotation channels per joint and no frames."""
    joints: list[Joint] = []

    def add(node, parent):
        name, kids = node
        joints.append(Joint(name, parent, np.ones(3), ["Zrotation", "Xrotation", "Yrotation"], None,
                            3 * len(joints)))
        me = len(joints) - 1
        for k in kids:
            add(k, me)

    add(tree, -1)
    return Motion(joints, 1 / 30, np.zeros((0, 3 * len(joints))), "rig")


def chain(*names):
    """chain('a', 'b', 'c') -> ('a', [('b', [('c', [])])])"""
    node = (names[-1], [])
    for n in reversed(names[:-1]):
        node = (n, [node])
    return node


def hand_with(prefix, fingers, segments=3, fmt="{p}{f}{s}"):
    return [chain(*[fmt.format(p=prefix, f=f, s=s) for s in range(1, segments + 1)]) for f in fingers]


def names(m, arm):
    n = lambda i: None if i is None else m.joints[i].name  # noqa: E731
    return (n(arm.upper_arm), n(arm.forearm), n(arm.hand),
            {k: [n(i) for i in v] for k, v in arm.finger_chains.items()})


FIVE = ["Thumb", "Index", "Middle", "Ring", "Pinky"]


def humanik(prefix=""):
    def side(s):
        p = prefix + s
        hand = (f"{p}Hand", hand_with(f"{p}Hand", FIVE))
        return (f"{p}Shoulder", [(f"{p}Arm", [(f"{p}ArmRoll", []),
                                             (f"{p}ForeArm", [(f"{p}ForeArmRoll", [hand])])])])
    return rig((f"{prefix}Hips", [(f"{prefix}Spine", [(f"{prefix}Spine1", [(f"{prefix}Spine2", [
        (f"{prefix}Neck", [(f"{prefix}Head", [])]), side("Left"), side("Right")])])]),
        chain(f"{prefix}LeftUpLeg", f"{prefix}LeftLeg"), chain(f"{prefix}RightUpLeg", f"{prefix}RightLeg")]))


@pytest.mark.parametrize("prefix", ["", "mixamorig:"])
def test_humanik_and_mixamo(prefix):
    m = humanik(prefix)
    assert sides_present(m) == ["left", "right"]
    for side, s in (("left", "Left"), ("right", "Right")):
        arm = find_arm(m, side)
        p = prefix + s
        upper, fore, hand, chains = names(m, arm)
        assert (upper, fore, hand) == (f"{p}Arm", f"{p}ForeArm", f"{p}Hand")  # past the roll joint
        assert list(chains) == ["thumb", "index", "middle", "ring", "pinky"]
        assert chains["index"] == [f"{p}HandIndex{k}" for k in (1, 2, 3)]
        assert arm.fingers == sorted(arm.fingers) and len(arm.fingers) == 15
        assert arm.side == side
    assert m.joints[find_torso(m)].name == f"{prefix}Spine2"


def test_lower_case_and_mixed_conventions():
    left = ("l_shoulder", [("l_elbow", [("l_wrist", hand_with("l", ["thumb", "index", "middle", "ring", "pinky"],
                                                               2, "{p}{f}{s}"))])])
    right = ("rShldr", [("rForeArm", [("rHand", hand_with("r", ["Thumb", "Index", "Mid", "Ring", "Pinky"]))])])
    m = rig(("pelvis", [("spine", [("chest", [chain("neck", "head"), left, right])])]))
    assert sides_present(m) == ["left", "right"]
    up, fore, hand, chains = names(m, find_arm(m, "left"))
    assert (up, fore, hand) == ("l_shoulder", "l_elbow", "l_wrist")
    assert chains["thumb"] == ["lthumb1", "lthumb2"] and chains["pinky"] == ["lpinky1", "lpinky2"]
    up, fore, hand, chains = names(m, find_arm(m, "right"))
    assert (up, fore, hand) == ("rShldr", "rForeArm", "rHand")
    assert chains["middle"] == ["rMid1", "rMid2", "rMid3"]
    assert m.joints[find_torso(m)].name == "chest"


def test_lhand_forearm_and_righthand_thumb_names():
    m = rig(("root", [("l_forearm", [("lhand", [chain("lindex1", "lindex2"), chain("lthumb1")])]),
                      ("r_forearm", [("rhand", [chain("RightHandThumb1", "RightHandThumb2"),
                                                chain("rindex1", "rindex2")])])]))
    assert names(m, find_arm(m, "left"))[:3] == (None, "l_forearm", "lhand")
    _, fore, hand, chains = names(m, find_arm(m, "right"))
    assert (fore, hand) == ("r_forearm", "rhand")
    assert chains == {"thumb": ["RightHandThumb1", "RightHandThumb2"], "index": ["rindex1", "rindex2"]}


def test_unreal_with_twist_joints():
    def side(s):
        hand = (f"hand_{s}", [chain(*[f"{f}_0{k}_{s}" for k in (1, 2, 3)]) for f in ("thumb", "index", "pinky")])
        return (f"clavicle_{s}", [(f"upperarm_{s}", [(f"upperarm_twist_01_{s}", []),
                                                     (f"lowerarm_{s}", [(f"lowerarm_twist_01_{s}", []), hand])])])
    m = rig(("root", [("pelvis", [("spine_01", [("spine_03", [side("l"), side("r"), chain("neck_01", "head")])])])]))
    up, fore, hand, chains = names(m, find_arm(m, "right"))
    assert (up, fore, hand) == ("upperarm_r", "lowerarm_r", "hand_r")
    assert chains["thumb"] == ["thumb_01_r", "thumb_02_r", "thumb_03_r"]
    assert m.joints[find_torso(m)].name == "spine_03"


def test_3ds_max_biped():
    def side(s):
        fingers = [chain(f"Bip01 {s} Finger{f}", f"Bip01 {s} Finger{f}1", f"Bip01 {s} Finger{f}2") for f in range(5)]
        hand = (f"Bip01 {s} Hand", fingers)
        return (f"Bip01 {s} Clavicle", [(f"Bip01 {s} UpperArm", [(f"Bip01 {s} Forearm", [hand])])])
    m = rig(("Bip01", [("Bip01 Pelvis", [("Bip01 Spine", [("Bip01 Neck", [side("L"), side("R")])])])]))
    up, fore, hand, chains = names(m, find_arm(m, "left"))
    assert (up, fore, hand) == ("Bip01 L UpperArm", "Bip01 L Forearm", "Bip01 L Hand")
    assert list(chains) == ["thumb", "index", "middle", "ring", "pinky"]
    assert m.joints[find_torso(m)].name == "Bip01 Neck"


def test_side_less_hand_rig_takes_the_requested_side():
    m = rig(("WRIST", [chain("THUMB_CMC_FE", "THUMB_MCP_FE"), chain("INDEX_MCP", "INDEX_PIP_FE")]))
    assert sides_present(m) == []
    for side in ("left", "right"):
        arm = find_arm(m, side)
        assert arm.side == side and names(m, arm)[:3] == (None, None, "WRIST")
        assert names(m, arm)[3] == {"thumb": ["THUMB_CMC_FE", "THUMB_MCP_FE"], "index": ["INDEX_MCP", "INDEX_PIP_FE"]}
    with pytest.raises(JointRoleError):
        find_torso(m)


def test_armature_root_is_not_a_forearm():
    m = rig(("Armature", [("Hand_R", [chain("Index1_R", "Index2_R")])]))
    assert find_arm(m, "right").forearm is None


def test_body_without_fingers_finds_hand_by_name():
    m = rig(("Hips", [("Chest", [chain("Shoulder_L", "UpperArm_L", "LowerArm_L", "Hand_L")])]))
    arm = find_arm(m, "left")
    assert names(m, arm) == ("UpperArm_L", "LowerArm_L", "Hand_L", {})
    assert arm.fingers == []
    assert sides_present(m) == ["left"]
    assert m.joints[find_torso(m)].name == "Chest"


def test_branching_palm_joint_starts_new_chains():
    m = rig(("LeftHand", [("LeftHandPalm", [chain("LeftHandIndex1", "LeftHandIndex2"),
                                            chain("LeftHandMiddle1")]), chain("LeftHandThumb1")]))
    assert names(m, find_arm(m, "left"))[3] == {
        "fingers": ["LeftHandPalm"], "index": ["LeftHandIndex1", "LeftHandIndex2"],
        "middle": ["LeftHandMiddle1"], "thumb": ["LeftHandThumb1"]}


def test_no_hand_lists_the_joints_seen():
    m = rig(("Hips", [chain("Spine", "Head"), chain("LeftUpLeg", "LeftLeg")]))
    with pytest.raises(JointRoleError) as e:
        find_arm(m, "left")
    assert "Hips, Spine, Head, LeftUpLeg, LeftLeg" in str(e.value)
    assert e.value.code == "joint_roles_not_found"
    leap = rig(chain("rForeArm", "rHand", "rIndex1"))
    with pytest.raises(JointRoleError, match="rForeArm, rHand, rIndex1"):
        find_arm(leap, "left")  # explicitly right-handed: no side-less fallback


def test_joint_map_overrides_and_validates():
    m = rig(("root", [chain("J1", "J2", "J3", "J4", "J5"), chain("K1", "K2")]))
    arm = find_arm(m, "left", {"forearm": "J1", "hand": "J2", "fingers": ["J3"]})
    assert names(m, arm) == (None, "J1", "J2", {"fingers": ["J3", "J4", "J5"]})
    arm = find_arm(m, "right", {"fingers": ["J4"]})  # hand = the joint above the named fingers
    assert names(m, arm)[2:] == ("J3", {"fingers": ["J4", "J5"]})
    arm = find_arm(m, "left", {"hand": "K1"})
    assert arm.fingers == [m.joint_index("K2")] and arm.forearm is None
    with pytest.raises(JointRoleError) as e:
        find_arm(m, "left", {"hand": "LeftHand"})
    assert "'LeftHand'" in str(e.value) and "J1, J2, J3" in str(e.value)
    with pytest.raises(JointRoleError, match="not above"):
        find_arm(m, "left", {"hand": "J2", "forearm": "K1"})
    with pytest.raises(JointRoleError, match="not all below"):
        find_arm(m, "left", {"hand": "J2", "fingers": ["K2"]})
    assert find_torso(m, "J1") == m.joint_index("J1")
    with pytest.raises(JointRoleError, match="'Chest'"):
        find_torso(m, "Chest")


@pytest.mark.parametrize("name, label", [
    ("LeftHandIndex1", ("index", 1)), ("mixamorig:RightHandPinky3", ("pinky", 3)), ("rMid2", ("middle", 2)),
    ("rindex1", ("index", 1)), ("RightHandThumb1", ("thumb", 1)), ("LThumb", ("thumb", 1)),
    ("THUMB_CMC_FE", ("thumb", 1)), ("THUMB_IP_FE", ("thumb", 3)), ("INDEX_MCP", ("index", 1)),
    ("RING_DIP_FE", ("ring", 3)), ("index_02_l", ("index", 2)), ("Bip01 L Finger12", ("index", 3)),
    ("Bip01 R Finger0", ("thumb", 1)), ("LFingers", None), ("LeftFingerBase", None), ("LeftHand", None),
    ("Spine", None),
])
def test_finger_label(name, label):
    assert finger_label(name) == label


EXPECTED = {  # file prefix -> side -> (upper arm, forearm, hand, chain keys)
    "body_cmu_": {s: (f"{S}Arm", f"{S}ForeArm", f"{S}Hand", ["fingers", "thumb"])
                  for s, S in (("left", "Left"), ("right", "Right"))},
    "body_bandai_": {s: (f"UpperArm_{S}", f"LowerArm_{S}", f"Hand_{S}", []) for s, S in (("left", "L"), ("right", "R"))},
    "hand_leap_": {"right": (None, "rForeArm", "rHand", ["thumb", "index", "middle", "ring", "pinky"])},
    "hand_manipnet_": {"left": (None, None, "WRIST", ["thumb", "index", "middle", "ring", "pinky"]),
                       "right": (None, None, "WRIST", ["thumb", "index", "middle", "ring", "pinky"])},
}
TORSO = {"body_cmu_": "Spine1", "body_bandai_": "Chest"}


@pytest.mark.parametrize("path", sorted(MOCAP.glob("*.bvh")) if MOCAP.is_dir() else [], ids=lambda p: p.name)
def test_real_files(path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m = read_bvh(path)
    prefix = next(p for p in EXPECTED if path.name.startswith(p))
    sides = sides_present(m)
    assert sides == ([] if prefix == "hand_manipnet_" else list(EXPECTED[prefix]))
    for side, (up, fore, hand, keys) in EXPECTED[prefix].items():
        arm = find_arm(m, side)
        got_up, got_fore, got_hand, chains = names(m, arm)
        assert (got_up, got_fore, got_hand, list(chains)) == (up, fore, hand, keys)
        assert sorted(i for c in arm.finger_chains.values() for i in c) == arm.fingers
        assert arm.fingers == sorted(m.descendants(arm.hand))
    if prefix in TORSO:
        assert m.joints[find_torso(m)].name == TORSO[prefix]
    else:
        with pytest.raises(JointRoleError):
            find_torso(m)


def test_cmu_coarse_chains(mocap_dir):
    m = read_bvh(mocap_dir / "body_cmu_01_01_playground_jumps.bvh")
    assert names(m, find_arm(m, "left"))[3] == {"fingers": ["LeftFingerBase", "LFingers"], "thumb": ["LThumb"]}
    m = read_bvh(mocap_dir / "body_cmu_13_26_direct_traffic_wave.bvh")
    assert names(m, find_arm(m, "right"))[3] == {"fingers": ["RightFingerBase", "RightHandIndex1"],
                                                 "thumb": ["RThumb"]}
