"""Quaternion helpers for the splice: time sampling, reflection, and Euler channels out.

Quaternions are scipy's (x, y, z, w), shape (..., 4)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from handsplice.motion.kinematics import euler_from_quat


def slerp_sample(quats: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """(F_src, J, 4) rotations, (F,) fractional source frames -> (F, J, 4), slerp between the two
    neighbouring frames (the shorter arc: q and -q are one rotation). Frames outside
    [0, F_src - 1] clamp. Integer frames return the source quaternion exactly."""
    n = quats.shape[0]
    t = np.clip(np.asarray(frames, dtype=np.float64), 0.0, n - 1.0)
    i0 = np.minimum(np.floor(t).astype(np.int64), max(n - 2, 0))
    i1 = np.minimum(i0 + 1, n - 1)
    frac = (t - i0)[:, None]
    q0, q1 = quats[i0], quats[i1]
    dot = np.sum(q0 * q1, axis=-1)
    q1 = np.where((dot < 0)[..., None], -q1, q1)
    dot = np.clip(np.abs(dot), 0.0, 1.0)
    theta = np.arccos(dot)
    sin = np.sin(theta)
    small = sin < 1e-9
    safe = np.where(small, 1.0, sin)
    w0 = np.where(small, 1.0 - frac, np.sin((1.0 - frac) * theta) / safe)
    w1 = np.where(small, frac, np.sin(frac * theta) / safe)
    out = w0[..., None] * q0 + w1[..., None] * q1
    exact = frac[:, 0] == 0.0
    out[exact] = q0[exact]
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def reflect(q: np.ndarray, s: np.ndarray | None) -> np.ndarray:
    """Rotations R -> S R S for a reflection S (det -1): the axis is a pseudovector, so the
    vector part maps to -S v and the angle stays."""
    if s is None:
        return q
    out = np.array(q, dtype=np.float64, copy=True)
    out[..., :3] = -(q[..., :3] @ s.T)
    return out


def premultiply(m: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(3, 3) constant rotation applied before the (F, 4) rotations: M R(t)."""
    return (Rotation.from_matrix(m) * Rotation.from_quat(q)).as_quat()


def conjugate_by(m: np.ndarray, q: np.ndarray) -> np.ndarray:
    """M R(t) M^T: the same rotation, written in the frame M maps to."""
    r = Rotation.from_matrix(m)
    return (r * Rotation.from_quat(q) * r.inv()).as_quat()


def arc(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, 3) the smallest rotation taking direction a to direction b (identity if either is zero)."""
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    if na < 1e-12 or nb < 1e-12:
        return np.eye(3)
    a, b = a / na, b / nb
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(a @ b)
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        perp = np.cross(a, np.eye(3)[np.argmin(np.abs(a))])
        return Rotation.from_rotvec(np.pi * perp / np.linalg.norm(perp)).as_matrix()
    return Rotation.from_rotvec(axis / s * np.arctan2(s, c)).as_matrix()


def slerp_half(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """Per-frame halfway rotation between (F, 4) qa and qb."""
    both = np.stack([qa, qb], axis=0)  # as a two-frame clip per joint: (2, F, 4)
    return slerp_sample(both, np.full(1, 0.5))[0]


def euler_channels(q: np.ndarray, order: str, start: np.ndarray | None = None) -> np.ndarray:
    """(F, 4) -> (F, 3) degrees, continuous over time (no ±180° flips), and, given `start`
    (3,) degrees, in the Euler family and turn nearest to it at frame 0 (so a rotation copied
    from a clip keeps that clip's numbers). An `order` of fewer than three axes (a hinge joint
    with one or two rotation channels) gets the part of each rotation it can hold: see
    `_fewer_axes`."""
    if len(order) < 3:
        return _fewer_axes(q, order, start)
    angles = euler_from_quat(q, order)
    if start is None or len(angles) == 0:
        return angles
    alt = angles + np.array([180.0, 0.0, 180.0])
    alt[:, 1] = 180.0 - angles[:, 1]
    best = None
    for fam in (angles, alt):
        shift = 360.0 * np.round((np.asarray(start, dtype=np.float64) - fam[0]) / 360.0)
        cand = fam + shift
        err = float(np.sum((cand[0] - start) ** 2))
        if best is None or err < best[0]:
            best = (err, cand)
    return best[1]


def _fewer_axes(q: np.ndarray, order: str, start: np.ndarray | None) -> np.ndarray:
    """(F, 4) -> (F, len(order)) degrees for a joint with one or two rotation channels: the
    leading angles of the Euler triple in `order` completed with the missing axes, taking per
    frame the triple whose angles are nearest zero (so what is dropped is as small as it can
    be; a rotation about the joint's own axes comes out exactly), continuous over time and, given
    `start`, in the turn nearest to it. What the channels cannot hold is lost."""
    q = np.asarray(q, dtype=np.float64).reshape(-1, 4)
    k = len(order)
    if k == 0 or len(q) == 0:
        return np.zeros((len(q), k))
    full = order.upper() + "".join(a for a in "ZXY" if a not in order.upper())
    kept = euler_from_quat(q, full, np.zeros(3))[:, :k]
    kept = np.unwrap(kept, period=360.0, axis=0)
    if start is not None:
        kept = kept + 360.0 * np.round((np.asarray(start, dtype=np.float64)[:k] - kept[0]) / 360.0)
    return kept
