"""The hand session's capture frame, found rather than assumed.

A hand session has its own capture volume: its markers are the body's torso-relative markers seen
through an unknown rotation (translation and units do not matter to the features). DTW on
features no rotation changes gives matched frames; Wahba's problem on their directions gives the
rotation; DTW on the soft signs seen through it refines the matches, and the rotation again."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from handsplice.align.features import ArmTrack, rotated
from handsplice.align.constraints import Knot
from handsplice.align.grid import grid_rate, pass1_band
from handsplice.align.multires import dtw_auto
from handsplice.align.settings import Settings, TimeConstraints
from handsplice.align.signals import invariant_features, resampled, soft_signs


def directions(t: ArmTrack, rows: np.ndarray) -> list[tuple[np.ndarray, float]]:
    """Unit vectors of an arm at `rows`, with weights: the forearm's direction, and the palm's
    axes (which a rig's palm geometry may tilt a little, so they count less)."""
    palm = Rotation.from_quat(t.palm[rows]).as_matrix()
    out = [(palm[:, :, 0], 0.5), (palm[:, :, 2], 0.5)]
    if t.markers.shape[1] == 4:
        forearm = t.markers[rows, 0] - t.markers[rows, 3]
        out.append((forearm / (np.linalg.norm(forearm, axis=1, keepdims=True) + 1e-12), 1.0))
    return out


def match_rotation(b: list[ArmTrack], h: list[ArmTrack], path: np.ndarray) -> Rotation:
    """Rotation from the hand's capture frame to the body's torso frame over matched frames, from
    directions (Wahba's problem): unlike marker positions they do not change with limb lengths
    or with a gesture's amplitude, which bias a Procrustes fit by up to 20 degrees."""
    i, j = path[:, 0], path[:, 1]
    body_v, hand_v, weights = [], [], []
    for tb, th in zip(b, h):
        for (vb, w), (vh, _) in zip(directions(tb, i), directions(th, j)):
            body_v.append(vb)
            hand_v.append(vh)
            weights.append(np.full(len(vb), w))
    rotation, _ = Rotation.align_vectors(np.vstack(body_v), np.vstack(hand_v), weights=np.concatenate(weights))
    return rotation


def find_capture_rotation(body: list[ArmTrack], hand: list[ArmTrack], n_body, n_hand, ks: list[Knot],
                          c: TimeConstraints, s: Settings) -> Rotation:
    """DTW on rotation-invariant features gives matched frames, Procrustes on their markers the
    rotation; then DTW on the soft signs seen through it, and Procrustes again."""
    rate = grid_rate(n_body, body[0].fps, s.search_fps)
    b, h = resampled(body, n_body, rate), resampled(hand, n_hand, rate)
    lo, hi = pass1_band(b[0].n_frames, h[0].n_frames, s, ks, c, rate)
    ends = dict(open_begin=s.open_ends, open_end=s.open_ends)
    result = dtw_auto(invariant_features(b, rate, s), invariant_features(h, rate, s), lo, hi, "sqeuclidean", **ends)
    rotation = match_rotation(b, h, result.path)
    body_f = soft_signs(b, rate, s)
    for _ in range(s.refine_iterations):
        hand_f = soft_signs([rotated(t, rotation) for t in h], rate, s)
        result = dtw_auto(body_f, hand_f, lo, hi, "sqeuclidean", **ends)
        rotation = match_rotation(b, h, result.path)
    return rotation
