"""Body/hand test pairs with a known warp, built from real clips that have animated fingers.

A pair is made as two real sessions differ: the body clip is the source performance at 60 fps with
its finger motion removed (and a hold of its own); the hand clip is a *different performance* of the
same gesture: a nonlinear monotone time warp (local tempo 0.5x-2x, a hold where the body has none),
arm joint angles scaled in amplitude (0.6x-1.5x about their mean), a gesture never repeated exactly
(smooth angle perturbations), no locomotion and a nearly still torso, a rig with calibration offsets
of its own (a rotated forearm frame, a wrist offset, other bone lengths and units), marker noise, 120 fps, a capture
frame rotated and moved, and extra lead-in and lead-out. Only the forearm, hand and fingers are kept,
under a root of their own.

The truth is the source time each clip shows at each of its frames, so errors are measured in
motion time: how far the moment the spliced hand shows is from the moment the body shows."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.spatial.transform import Rotation

from handsplice.motion import Joint, Motion
from handsplice.motion.bvh import read_bvh
from handsplice.motion.kinematics import euler_from_quat, forward_kinematics, local_rotations
from handsplice.motion.roles import find_arm
from handsplice.splice.rotations import slerp_sample

MOCAP = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "mocap"

# Clips with animated fingers and tracked arms, with the frames worth using (SOURCES.md).
SOURCES = {
    "cmu_13_26_wave": ("body_cmu_13_26_direct_traffic_wave.bvh", 1, None),
    "cmu_138_35_story": ("body_cmu_138_35_story_talking_walk.bvh", 1, 754),
    "cmu_138_36_story": ("body_cmu_138_36_story_talking_walk.bvh", 1, 930),
    "cmu_01_01_jumps": ("body_cmu_01_01_playground_jumps.bvh", 1, None),
    "cmu_01_03_climb": ("body_cmu_01_03_playground_climb_hang_swing.bvh", 1, None),
}

BODY_FPS = 60.0
HAND_FPS = 120.0
ARM_PARTS = ("upper_arm", "forearm", "hand")


@dataclass
class Pair:
    name: str
    body: Motion
    hand: Motion
    body_source_time: np.ndarray  # (n_body,) source seconds shown at each body frame
    hand_source_time: np.ndarray  # (n_hand,) source seconds shown at each hand frame
    true_fingers: np.ndarray  # (n_body, n_finger_joints, 4) the source's finger rotations at body frames
    finger_names: list[str]
    settings: dict

    @property
    def true_hand_frame(self) -> np.ndarray:
        """Fractional hand frame showing the moment of each body frame (the warp to recover)."""
        frames = np.arange(len(self.hand_source_time), dtype=float)
        return np.interp(self.body_source_time, self.hand_source_time, frames)

    def motion_time_error(self, hand_frame_for_body_frame: np.ndarray) -> np.ndarray:
        """Seconds between the moment shown by the estimated hand frame and the body's moment (NaN stays NaN)."""
        frames = np.arange(len(self.hand_source_time), dtype=float)
        shown = np.interp(hand_frame_for_body_frame, frames, self.hand_source_time)
        return np.abs(shown - self.body_source_time)


def _smooth_noise(rng, n, dt, timescale, dims=1):
    """Unit-variance noise with correlation time `timescale` seconds."""
    white = rng.standard_normal((n + 200, dims))
    smooth = gaussian_filter1d(white, timescale / dt, axis=0, mode="wrap")[100:-100]
    return smooth / smooth.std(axis=0, keepdims=True)


def _sample(rot: np.ndarray, fps: float, times: np.ndarray) -> np.ndarray:
    """Slerp every joint's rotation (F, J, 4) at `times` seconds -> (len(times), J, 4)."""
    return slerp_sample(rot, np.asarray(times) * fps)


def _scale_about_mean(q: np.ndarray, gain: float) -> np.ndarray:
    """Joint-angle amplitude scaled by `gain` about the joint's mean orientation."""
    r = Rotation.from_quat(q)
    mean = r.mean()
    return (mean * Rotation.from_rotvec(gain * (mean.inv() * r).as_rotvec())).as_quat()


def _tempo_to_time(tempo: np.ndarray, dt: float, start: float) -> np.ndarray:
    return start + np.concatenate([[0.0], np.cumsum(tempo[:-1]) * dt])


def _warp(rng, dt, s_start, s_end, tempo_range, holds):
    """Own-time grid -> source time, monotone, local tempo within `tempo_range`, with holds (source time, seconds)."""
    n = int((s_end - s_start) / dt * 3) + 10
    lo, hi = np.log(tempo_range[0]), np.log(tempo_range[1])
    log_tempo = np.clip(_smooth_noise(rng, n, dt, 0.6)[:, 0] * (hi - lo) / 3.0, lo, hi)
    tempo = np.exp(log_tempo)
    s = _tempo_to_time(tempo, dt, s_start)
    for at, length in holds:
        k = int(np.searchsorted(s, at))
        tempo[k:k + int(round(length / dt))] = 0.03
        s = _tempo_to_time(tempo, dt, s_start)
    n_keep = int(np.searchsorted(s, s_end)) + 1
    return s[:n_keep]


def _joint(name, parent, offset, channels, end_site=None):
    return Joint(name, parent, np.asarray(offset, float), list(channels),
                 None if end_site is None else np.asarray(end_site, float))


def _with_channels(joints: list[Joint]) -> list[Joint]:
    first = 0
    for j in joints:
        j.first_channel = first
        first += len(j.channels)
    return joints


def load_source(name: str) -> Motion:
    file, first, last = SOURCES[name]
    src = read_bvh(MOCAP / file)
    return Motion(src.joints, src.frame_time, src.data[first:last].copy(), name)


def make_pair(name: str, seed: int = 0, hard: bool = True, lead: float = 1.0, **knobs) -> Pair:
    """knobs override the hard-case distortions: variation_deg, noise, gain_range, sway_deg, tempo_range,
    holds, body_fps, hand_fps; forearm=False makes a hand clip that starts at the wrist; z_up=True a Z-up capture volume.

    clean=True: the same performance captured twice, differing only in timing: the hard case's
    tempo warp and holds (one in each clip), the frame rates and (unless lead_in_out=False, which
    suits fixed endpoints) the hand's lead-in and lead-out; no amplitude change, variation, noise,
    sway, capture tilt or rig calibration (the capture frame's yaw, units and origin still differ:
    a change of coordinates, not of the motion). The random draws are those of the hard case, so
    a seed gives the same warp either way."""
    rng = np.random.default_rng(seed)
    if knobs.get("clean"):
        hard = True
        knobs = {"variation_deg": 0.0, "noise": 0.0, "gain_range": (1.0, 1.0), "sway_deg": 0.0, **knobs}
    src = load_source(name)
    rot = local_rotations(src)
    duration = (src.n_frames - 1) * src.frame_time
    arms = {side: find_arm(src, side) for side in ("left", "right")}
    finger_joints = sorted(set(arms["left"].fingers) | set(arms["right"].fingers))

    # Body: source time with a hold of its own, at 60 fps.
    a, b = lead, duration - lead
    body_hold = [(a + rng.uniform(0.55, 0.75) * (b - a), rng.uniform(0.3, 0.6))] if hard else []
    body_fps, hand_fps = knobs.get("body_fps", BODY_FPS), knobs.get("hand_fps", HAND_FPS)
    s_body = _warp(rng, 1 / body_fps, a, b, (1.0, 1.0), body_hold)
    body = _resample_body(src, rot, s_body, finger_joints, body_fps)

    # Hand: a different performance of the same gesture.
    lead_in, lead_out = rng.uniform(0.3, lead, size=2)
    if not knobs.get("lead_in_out", True):
        lead_in = lead_out = 0.0
    tempo = knobs.get("tempo_range", (0.5, 2.0) if hard else (0.8, 1.25))
    hand_holds = [(a + rng.uniform(0.2, 0.4) * (b - a), rng.uniform(0.3, 0.6))] if hard else []
    if not knobs.get("holds", True):
        hand_holds, body_hold = [], []
        s_body = _warp(rng, 1 / body_fps, a, b, (1.0, 1.0), [])
        body = _resample_body(src, rot, s_body, finger_joints, body_fps)
    s_hand = _warp(rng, 1 / hand_fps, a - lead_in, b + lead_out, tempo, hand_holds)
    settings = {"seed": seed, "hard": hard, "lead_in_s": round(float(lead_in), 3), "lead_out_s": round(float(lead_out), 3)}
    hand = _hand_session(rng, src, rot, s_hand, arms, hard, settings, knobs)

    true_fingers = _sample(rot[:, finger_joints], src.fps, s_body)
    return Pair(name, body, hand, s_body, s_hand, true_fingers,
                [src.joints[j].name for j in finger_joints], settings)


def _resample_body(src: Motion, rot: np.ndarray, s_body: np.ndarray, finger_joints: list[int],
                   fps: float = BODY_FPS) -> Motion:
    """The source at the body's own times, fingers frozen at their median pose."""
    q = _sample(rot, src.fps, s_body)
    frames = np.arange(src.n_frames) / src.fps
    data = np.empty((len(s_body), src.n_channels))
    for j, joint in enumerate(src.joints):
        for c, ch in enumerate(joint.channels):
            col = joint.first_channel + c
            if ch.endswith("position"):
                data[:, col] = np.interp(s_body, frames, src.data[:, col])
        if joint.rotation_order:
            cols = [joint.column(f"{ax}rotation") for ax in joint.rotation_order]
            data[:, cols] = euler_from_quat(q[:, j], joint.rotation_order, None)
    for j in finger_joints:
        cols = src.joint_columns(j)
        data[:, cols] = np.median(data[:, cols], axis=0)
    joints = [Joint(j.name, j.parent, j.offset.copy(), list(j.channels),
                    None if j.end_site is None else j.end_site.copy(), j.first_channel) for j in src.joints]
    return Motion(joints, 1 / fps, data, src.name + "_body")


def _hand_session(rng, src, rot, s_hand, arms, hard, settings, knobs) -> Motion:
    dt = 1 / knobs.get("hand_fps", HAND_FPS)
    n = len(s_hand)
    clean = bool(knobs.get("clean"))
    rig = 0.0 if clean else 1.0  # clean: the same rig and calibration in both sessions
    q = _sample(rot, src.fps, s_hand)

    # Still torso: everything above the arms at its mean pose, with a slight sway; no locomotion.
    arm_joints = set()
    for arm in arms.values():
        arm_joints |= {arm.upper_arm, arm.forearm, arm.hand, *arm.fingers}
    sway = np.radians(knobs.get("sway_deg", 1.5 if hard else 0.5))
    for j in range(len(src.joints)):
        if j in arm_joints:
            continue
        mean = Rotation.from_quat(q[:, j]).mean()
        wobble = Rotation.from_rotvec(_smooth_noise(rng, n, dt, 1.5, 3) * sway / 3)
        q[:, j] = (mean * wobble).as_quat()

    # A different performance: amplitude and small variations of the arm angles.
    gains = {}
    for side, arm in arms.items():
        gain = rng.uniform(*knobs.get("gain_range", (0.6, 1.5) if hard else (0.85, 1.15)))
        gains[side] = round(float(gain), 3)
        for part in ARM_PARTS:
            j = getattr(arm, part)
            jitter = rng.uniform(0.9, 1.1)
            q[:, j] = _scale_about_mean(q[:, j], 1.0 if clean else gain * jitter)
            vary = Rotation.from_rotvec(_smooth_noise(rng, n, dt, 0.5, 3) * np.radians(knobs.get("variation_deg", 3.0 if hard else 1.0)) / np.sqrt(3))
            q[:, j] = (Rotation.from_quat(q[:, j]) * vary).as_quat()
    settings["arm_gain"] = gains

    still = src.copy()
    still.data = np.zeros((n, src.n_channels))
    root_pos = [src.joints[0].column(f"{ax}position") for ax in "XYZ"]
    still.data[:, root_pos] = src.data[:, root_pos].mean(axis=0)
    pos, grot = forward_kinematics(still, q)

    # Capture frame and rig of the hand session.
    yaw = rng.uniform(-180, 180)
    tilt = rng.normal(0, 4 if hard else 1, size=2) * rig
    capture = Rotation.from_euler("YXZ", [yaw, tilt[0], tilt[1]], degrees=True)
    if knobs.get("z_up"):  # a capture volume whose up axis is Z
        capture = Rotation.from_euler("x", 90, degrees=True) * capture
    units = rng.choice([1.0, 2.54, 0.1])
    shift = rng.uniform(-50, 50, size=3)
    settings.update(capture_yaw_deg=round(float(yaw), 1), units=float(units))
    bone = 1.0 + (rng.uniform(0.95, 1.05) - 1.0) * rig
    noise_pos = knobs.get("noise", 0.003) * float(np.linalg.norm(src.joints[arms["left"].hand].offset))

    joints = [_joint("HandRoot", -1, [0, 0, 0], ["Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation"])]
    columns: list[np.ndarray] = [np.zeros((n, 6))]
    order = "XZY"  # another channel order than the body's
    for side, arm in arms.items():
        calib_f = Rotation.from_rotvec(rng.normal(0, np.radians(10), 3) * rig)
        wrist_offset = Rotation.from_rotvec(rng.normal(0, np.radians(3 if hard else 1), 3) * rig)
        fa = arm.forearm
        fa_rot = capture * Rotation.from_quat(grot[:, fa]) * calib_f
        fa_rot = Rotation.from_rotvec(rng.normal(0, np.radians(0.3), (n, 3)) * rig) * fa_rot
        fa_pos = capture.apply(pos[:, fa]) * units + shift + rng.normal(0, noise_pos * units, (n, 3))
        if knobs.get("forearm", True):
            fa_index = len(joints)
            joints.append(_joint(src.joints[fa].name, 0, [0, 0, 0],
                                 ["Xposition", "Yposition", "Zposition"] + [f"{ax}rotation" for ax in order]))
            columns.append(np.hstack([fa_pos, euler_from_quat(fa_rot.as_quat(), order, None)]))
            hand_offset = calib_f.inv().apply(src.joints[arm.hand].offset) * units * bone
            hand_local = calib_f.inv() * Rotation.from_quat(q[:, arm.hand]) * wrist_offset
            hand_index = len(joints)
            joints.append(_joint(src.joints[arm.hand].name, fa_index, hand_offset, [f"{ax}rotation" for ax in order]))
            columns.append(euler_from_quat(hand_local.as_quat(), order, None))
        else:  # a hand session that starts at the wrist: the hand joint carries the global motion
            hand_rot = fa_rot * calib_f.inv() * Rotation.from_quat(q[:, arm.hand]) * wrist_offset
            hand_pos = fa_pos + fa_rot.apply(calib_f.inv().apply(src.joints[arm.hand].offset) * units * bone)
            hand_index = len(joints)
            joints.append(_joint(src.joints[arm.hand].name, 0, [0, 0, 0],
                                 ["Xposition", "Yposition", "Zposition"] + [f"{ax}rotation" for ax in order]))
            columns.append(np.hstack([hand_pos, euler_from_quat(hand_rot.as_quat(), order, None)]))
        new_index = {arm.hand: hand_index}
        for j in arm.fingers:
            sj = src.joints[j]
            parent = new_index[sj.parent]
            offset = sj.offset * units * bone
            local = Rotation.from_quat(q[:, j])
            end = None if sj.end_site is None else sj.end_site * units * bone
            new_index[j] = len(joints)
            joints.append(_joint(sj.name, parent, offset, [f"{ax}rotation" for ax in order], end))
            columns.append(euler_from_quat(local.as_quat(), order, None))
    return Motion(_with_channels(joints), dt, np.hstack(columns), src.name + "_hand")
