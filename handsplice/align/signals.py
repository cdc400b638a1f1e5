"""Feature matrices the DTW passes compare, built from arm tracks on a common time grid.

Signs of derivatives (the paper's pass 1), their soft version, normalised orientations, and
features no capture rotation changes. All of them ignore a gesture's amplitude, each in its way."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from handsplice.align.features import (ArmTrack, dead_zone_signs, resample_track, rotated,
                                       smoothed_derivatives)
from handsplice.align.grid import grid_size
from handsplice.align.settings import Settings


def resampled(tracks: list[ArmTrack], n_frames: int, rate: float) -> list[ArmTrack]:
    n = grid_size(n_frames, tracks[0].fps, rate)
    return [resample_track(t, rate, 0.0, n) for t in tracks]


def common_markers(body: list[ArmTrack], hand: list[ArmTrack]) -> tuple[list[ArmTrack], list[ArmTrack]]:
    """Drop the forearm marker from both clips when either lacks it."""
    k = min(min(t.markers.shape[1] for t in body), min(t.markers.shape[1] for t in hand))

    wrist = all(t.wrist is not None for t in body + hand)

    def cut(t):
        return ArmTrack(t.side, t.fps, t.markers[:, :k], t.palm, t.wrist if wrist else None)
    return [cut(t) for t in body], [cut(t) for t in hand]


def znorm(x: np.ndarray) -> np.ndarray:
    return (x - x.mean(axis=0)) / (x.std(axis=0) + 1e-12)


def sign_features(tracks: list[ArmTrack], fps: float, s: Settings, rotation: Rotation | None = None) -> np.ndarray:
    """(F, D) ternary signs of the smoothed velocity and acceleration of every marker coordinate."""
    columns = []
    for track in tracks:
        t = track if rotation is None else rotated(track, rotation)
        x = t.markers.reshape(t.n_frames, -1)
        v, a = smoothed_derivatives(x, fps, s.smooth_s)
        columns += [dead_zone_signs(v, s.dead_zone), dead_zone_signs(a, s.dead_zone)]
    return np.hstack(columns)


def soft_signs(tracks: list[ArmTrack], rate: float, s: Settings) -> np.ndarray:
    """Signs of the derivatives made continuous: tanh(d / (k RMS)). Like the paper's signs they
    ignore amplitude; unlike them they locate a direction change within a frame."""
    columns = []
    for t in tracks:
        v, a = smoothed_derivatives(t.markers.reshape(t.n_frames, -1), rate, s.smooth_s)
        for d in (v, a):
            columns.append(np.tanh(d / (s.soft_sign * np.sqrt(np.mean(d * d, axis=0)) + 1e-12)))
    return np.hstack(columns)


def orientation_values(tracks: list[ArmTrack]) -> np.ndarray:
    """Palm frame, forearm direction and wrist angles of every arm, normalised per clip."""
    columns = []
    for t in tracks:
        columns.append(Rotation.from_quat(t.palm).as_matrix().reshape(t.n_frames, -1))
        if t.markers.shape[1] == 4:
            forearm = t.markers[:, 0] - t.markers[:, 3]
            columns.append(forearm / (np.linalg.norm(forearm, axis=1, keepdims=True) + 1e-12))
        if t.wrist is not None:
            columns.append(t.wrist)
    return znorm(np.hstack(columns))


def pass1_cost_features(tracks: list[ArmTrack], rate: float, s: Settings) -> np.ndarray:
    """The paper's signs, and (weighted, L1 like them) the normalised orientations: signs say
    nothing while an arm is still, and a still arm at rest must not match a pose held mid-gesture."""
    signs = sign_features(tracks, rate, s)
    if s.pass1_value_weight <= 0:
        return signs
    values = orientation_values(tracks)
    return np.hstack([signs, s.pass1_value_weight * signs.shape[1] / values.shape[1] * values])


def invariant_features(tracks: list[ArmTrack], rate: float, s: Settings) -> np.ndarray:
    """Features no capture rotation changes: marker speeds, wrist flexion, the hands' distance."""
    columns = []
    for t in tracks:
        v, _ = smoothed_derivatives(t.markers.reshape(t.n_frames, -1), rate, s.smooth_s)
        columns.append(np.linalg.norm(v.reshape(t.n_frames, -1, 3), axis=2))
        columns.append(np.linalg.norm(t.markers[:, 2] - t.markers[:, -1], axis=1)[:, None])
    if len(tracks) == 2:
        columns.append(np.linalg.norm(tracks[0].markers[:, 0] - tracks[1].markers[:, 0], axis=1)[:, None])
    return znorm(np.hstack(columns))


def pass2_features(tracks: list[ArmTrack], rate: float, s: Settings, matched: slice = slice(None)) -> np.ndarray:
    """Orientations, which do not depend on limb lengths: the forearm's direction and the palm
    frame (in the shared frame), and the wrist angles. Each as soft signs of its derivatives and
    as values normalised per clip (a gesture made larger keeps its normalised shape), with
    statistics over the `matched` frames only, so a lead-in the other clip lacks adds no bias."""
    columns = []
    for t in tracks:
        parts = [Rotation.from_quat(t.palm).as_matrix().reshape(t.n_frames, -1)]
        if t.markers.shape[1] == 4:
            forearm = t.markers[:, 0] - t.markers[:, 3]
            parts.append(forearm / (np.linalg.norm(forearm, axis=1, keepdims=True) + 1e-12))
        weights = [1.0] * len(parts)
        if t.wrist is not None:
            parts.append(t.wrist)
            weights.append(s.wrist_weight)
        for x, w in zip(parts, weights):
            v, a = smoothed_derivatives(x, rate, s.smooth_s)
            for d in (v, a):
                rms = np.sqrt(np.mean(d[matched] ** 2, axis=0))
                columns.append(w * np.tanh(d / (s.soft_sign * rms + 1e-12)))
            columns.append(s.value_weight * w * (x - x[matched].mean(axis=0)) / (x[matched].std(axis=0) + 1e-12))
    return np.hstack(columns)
