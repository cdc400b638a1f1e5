"""Virtual markers and palm orientation of one arm, and the sign features of pass 1.

Markers sit at offsets derived from each rig's own geometry (where its fingers and thumb are at
rest), so two rigs whose joint frames are oriented differently still yield the same anatomical
points: two on the wrist (radial and ulnar side), one on the hand, one on the forearm."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.ndimage import gaussian_filter1d
from scipy.spatial.transform import Rotation, Slerp

from handsplice.motion import Motion
from handsplice.motion.roles import ArmRoles

MARKERS = ("wrist_radial", "wrist_ulnar", "hand", "forearm")
WRIST_HALF_WIDTH = 0.3  # wrist markers sit this many hand lengths either side of the wrist joint


@dataclass
class ArmTrack:
    """One arm of one clip, sampled at the clip's frames, in the clip's reference frame."""

    side: str
    fps: float
    markers: np.ndarray  # (F, K, 3); K = 4, or 3 when the clip has no forearm (MARKERS[:3])
    palm: np.ndarray  # (F, 4) quaternion (x, y, z, w): columns hand direction, thumb side, palm normal
    wrist: np.ndarray | None = None  # (F, 3) wrist angles: palm relative to the forearm, about their mean

    @property
    def n_frames(self) -> int:
        return int(self.markers.shape[0])


def _rest_points(motion: Motion, root: int) -> np.ndarray:
    """Positions, in `root`'s frame with every rotation at identity, of all joints and End Sites below it."""
    points, position = [], {root: np.zeros(3)}
    for j in motion.descendants(root):
        joint = motion.joints[j]
        position[j] = position[joint.parent] + joint.offset
        points.append(position[j])
        if joint.end_site is not None:
            points.append(position[j] + joint.end_site)
    if motion.joints[root].end_site is not None:
        points.append(motion.joints[root].end_site)
    return np.array(points).reshape(-1, 3)


def hand_geometry(motion: Motion, arm: ArmRoles) -> tuple[np.ndarray, np.ndarray, float]:
    """(hand direction, thumb-side direction, hand length) in the hand joint's frame."""
    points = _rest_points(motion, arm.hand)
    reach = np.linalg.norm(points, axis=1) if len(points) else np.zeros(0)
    if len(points) and reach.max() > 1e-9:
        direction = points.mean(axis=0)
        if np.linalg.norm(direction) < 1e-9:
            direction = points[np.argmax(reach)]
        length = float(reach.max()) * 0.6
    else:  # a hand with nothing below it: it continues the forearm
        direction = motion.joints[arm.hand].offset.copy()
        length = 0.4 * float(np.linalg.norm(direction))
    direction = direction / np.linalg.norm(direction)
    lateral = _thumb_side(motion, arm, direction)
    return direction, lateral, max(length, 1e-6)


def _thumb_side(motion: Motion, arm: ArmRoles, direction: np.ndarray) -> np.ndarray:
    thumb = arm.finger_chains.get("thumb")
    candidates = []
    if thumb:
        candidates = [p for j in thumb for p in _chain_point(motion, arm.hand, j)]
    for p in candidates[::-1]:
        side = p - direction * (p @ direction)
        if np.linalg.norm(side) > 1e-6:
            return side / np.linalg.norm(side)
    # No usable thumb: the rest pose's up axis gives the palm normal (T-pose, palms down).
    up = np.array([0.0, 1.0, 0.0])
    if abs(up @ direction) > 0.9:
        up = np.array([0.0, 0.0, 1.0])
    side = np.cross(direction, up) if arm.side == "left" else np.cross(up, direction)
    return side / np.linalg.norm(side)


def _chain_point(motion: Motion, hand: int, joint: int) -> list[np.ndarray]:
    """Rest positions (hand frame) of `joint` and its End Site."""
    chain, j = [], joint
    while j != hand and j >= 0:
        chain.append(j)
        j = motion.joints[j].parent
    p = sum((motion.joints[k].offset for k in chain), np.zeros(3))
    out = [p]
    if motion.joints[joint].end_site is not None:
        out.append(p + motion.joints[joint].end_site)
    return out


def arm_track(motion: Motion, arm: ArmRoles, positions: np.ndarray, rotations: np.ndarray,
              reference: int | None = None) -> ArmTrack:
    """Markers and palm of `arm` from forward kinematics, relative to joint `reference` when given
    (the body's torso: its walking, turning and bending must not reach the comparison)."""
    direction, lateral, length = hand_geometry(motion, arm)
    hand_rot = Rotation.from_quat(rotations[:, arm.hand])
    wrist = positions[:, arm.hand]
    across = hand_rot.apply(lateral * WRIST_HALF_WIDTH * length)
    markers = [wrist + across, wrist - across, wrist + hand_rot.apply(direction * length)]
    if arm.forearm is not None:
        markers.append(0.5 * (wrist + positions[:, arm.forearm]))
    markers = np.stack(markers, axis=1)
    normal = np.cross(direction, lateral)
    basis = Rotation.from_matrix(np.stack([direction, lateral, normal], axis=1))
    palm = hand_rot * basis
    wrist_angles = None
    if arm.forearm is not None:
        relative = Rotation.from_quat(rotations[:, arm.forearm]).inv() * palm
        # About the clip's mean, the angles no longer depend on how either rig orients its forearm
        # joint (a constant on the left cancels), and a gain in amplitude scales them.
        wrist_angles = (relative.mean().inv() * relative).as_rotvec()
    if reference is not None:
        ref_rot = Rotation.from_quat(rotations[:, reference])
        origin = positions[:, reference][:, None, :]
        markers = np.stack([ref_rot.inv().apply(m) for m in (markers - origin).transpose(1, 0, 2)], axis=1)
        palm = ref_rot.inv() * palm
    return ArmTrack(arm.side, motion.fps, markers, palm.as_quat(), wrist_angles)


def resample_track(track: ArmTrack, fps: float, start: float = 0.0, n: int | None = None) -> ArmTrack:
    """Track at `fps`, times start + k / fps (clipped to the clip), by cubic interpolation of
    markers, wrist angles and the palm's quaternion (kept in one hemisphere, renormalised): a
    clip upsampled linearly would differ from the same motion sampled at that rate by more than
    the sub-frame accuracy the passes reach (a clip and its resampled copy must align exactly)."""
    t_src = np.arange(track.n_frames) / track.fps
    if n is None:
        n = int(np.floor((t_src[-1] - start) * fps + 1e-9)) + 1
    t = np.clip(start + np.arange(n) / fps, t_src[0], t_src[-1])
    if track.n_frames < 4:
        flat = track.markers.reshape(track.n_frames, -1)
        markers = np.stack([np.interp(t, t_src, flat[:, c]) for c in range(flat.shape[1])], axis=1)
        palm = Slerp(t_src, Rotation.from_quat(track.palm))(t).as_quat() if track.n_frames > 1 else \
            np.repeat(track.palm, n, axis=0)
        wrist = None if track.wrist is None else np.stack(
            [np.interp(t, t_src, track.wrist[:, c]) for c in range(3)], axis=1)
    else:
        markers = CubicSpline(t_src, track.markers.reshape(track.n_frames, -1), axis=0)(t)
        quat = track.palm.copy()
        flips = np.sign(np.sum(quat[1:] * quat[:-1], axis=1))
        flips[flips == 0] = 1.0
        quat[1:] *= np.cumprod(flips)[:, None]
        palm = CubicSpline(t_src, quat, axis=0)(t)
        palm /= np.linalg.norm(palm, axis=1, keepdims=True) + 1e-300
        wrist = None if track.wrist is None else CubicSpline(t_src, track.wrist, axis=0)(t)
    return ArmTrack(track.side, fps, markers.reshape(n, *track.markers.shape[1:]), palm, wrist)


def rotated(track: ArmTrack, rotation: Rotation) -> ArmTrack:
    """The track seen from a frame rotated by `rotation` (markers and palm)."""
    shape = track.markers.shape
    markers = rotation.apply(track.markers.reshape(-1, 3)).reshape(shape)
    return ArmTrack(track.side, track.fps, markers, (rotation * Rotation.from_quat(track.palm)).as_quat(), track.wrist)


def smoothed_derivatives(x: np.ndarray, fps: float, sigma_s: float) -> tuple[np.ndarray, np.ndarray]:
    """First and second time derivatives of (F, D) signals after Gaussian smoothing (sigma in seconds)."""
    sigma = max(sigma_s * fps, 0.5)
    v = gaussian_filter1d(x, sigma, axis=0, order=1, mode="nearest") * fps
    a = gaussian_filter1d(x, sigma, axis=0, order=2, mode="nearest") * fps * fps
    return v, a


def dead_zone_signs(d: np.ndarray, fraction: float) -> np.ndarray:
    """Ternary signs of (F, D) values; values within `fraction` of each channel's RMS count as 0.

    Relative thresholds make the dead zone follow each clip's own amplitude, which is the point of
    comparing signs: a gesture made larger or smaller keeps its phases."""
    scale = np.sqrt(np.mean(d * d, axis=0, keepdims=True)) + 1e-12
    s = np.sign(d)
    s[np.abs(d) < fraction * scale] = 0.0
    return s
