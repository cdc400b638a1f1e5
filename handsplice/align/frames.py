"""The hand session's capture frame, found rather than assumed.

A hand session has its own capture volume: the hand clip's markers are the body's torso-relative
markers seen through an unknown rotation (plus translation and units, which derivative signs
ignore). Candidates cover every axis convention (which axis is up) and yaw in 15-degree steps;
Procrustes on DTW-matched markers then refines the best of them, as canonical time warping does."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def candidate_rotations(yaw_step_deg: float = 15.0) -> Rotation:
    """Rotations that bring any of the six axis directions to +Y, times every yaw about +Y."""
    ups = []
    for axis in range(3):
        for sign in (1.0, -1.0):
            v = np.zeros(3)
            v[axis] = sign
            ups.append(Rotation.align_vectors([[0.0, 1.0, 0.0]], [v])[0])
    yaws = np.arange(0.0, 360.0, yaw_step_deg)
    out = [Rotation.from_euler("y", yaw, degrees=True) * up for up in ups for yaw in yaws]
    return Rotation.concatenate(out)


def procrustes_rotation(source: np.ndarray, target: np.ndarray, weights: np.ndarray | None = None) -> Rotation:
    """Rotation R minimising sum |R (source - mean) s - (target - mean)|^2 over matched (N, 3) points
    (Umeyama: the scale does not change the rotation)."""
    w = np.ones(len(source)) if weights is None else weights
    w = w / w.sum()
    a = source - (w[:, None] * source).sum(axis=0)
    b = target - (w[:, None] * target).sum(axis=0)
    rotation, _ = Rotation.align_vectors(b, a, weights=w)
    return rotation
