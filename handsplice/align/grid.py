"""Time grids of the passes, and their search bands: the automatic band of pass 1 (and of the
capture-frame search), narrowed to the timecode window where both takes carry a timecode,
widened where a constraint lies outside it, and every band reshaped by the constraints."""

from __future__ import annotations

import math

import numpy as np

from handsplice.align import band as bands
from handsplice.align.constraints import Knot, band_restrictions, describe
from handsplice.align.settings import Settings, TimeConstraints
from handsplice.errors import ConstraintError


def grid_rate(n_frames: int, fps: float, rate: float) -> float:
    """`rate`, nudged so the clip's last frame falls on a grid sample: the grid is counted from
    the frame count, so a frame time stored rounded (CMU's .0083333) cannot drop the last frame."""
    duration = (n_frames - 1) / fps
    if duration <= 0:
        return rate
    return max(round(duration * rate), 1) / duration


def grid_size(n_frames: int, fps: float, rate: float) -> int:
    """Samples of a grid of `rate` per second that reach the clip's last frame (the last may sit a
    hair past it, where a rounded frame time leaves the end a few millionths of a sample short)."""
    x = (n_frames - 1) / fps * rate
    return int(math.ceil(x - min(0.5, 1e-5 * x + 1e-6))) + 1


def constraint_band(n: int, m: int, ks: list[Knot], c: TimeConstraints, rate: float, lo, hi,
                    open_ends: bool) -> tuple[np.ndarray, np.ndarray]:
    """Intersect a band with the constraints on a grid of `rate` samples per second."""
    row_name, col_name = describe(rate, c.body_fps, c.hand_fps)
    return bands.with_constraints(lo, hi, boxes=band_restrictions(ks, rate, n, m), m=m, open_begin=open_ends,
                                  open_end=open_ends, labels=[k.label for k in ks],
                                  row_name=row_name, col_name=col_name)


def automatic_band(n: int, m: int, s: Settings) -> tuple[np.ndarray, np.ndarray, int]:
    """Sakoe-Chiba band around the diagonal, and its radius (in samples)."""
    radius_fraction = s.band_pass1 if s.band_pass1 is not None else 0.3
    radius = max(int(math.ceil(radius_fraction * max(n, m))), abs(n - m) + 2, 3)
    return (*bands.sakoe_chiba(n, m, radius), radius)


def widened(lo, hi, m: int, ks: list[Knot], rate: float, radius: int) -> tuple[np.ndarray, np.ndarray]:
    """The band, and where a knot lies outside it, also the cells within `radius` of the line
    through the knots (continued at the band's own slope past the first and last): a constraint
    steers the search, it is never refused for lying off the automatic band."""
    n = len(lo)
    user = [k for k in ks if k.user]
    if not user or n < 2:
        return lo, hi
    rows = np.array([min(max(k.body_t * rate, 0), n - 1) for k in user])
    cols = np.array([0.5 * (k.hand_lo + k.hand_hi) * rate for k in user])
    r = np.clip(np.round(rows).astype(np.int64), 0, n - 1)
    outside = (np.floor(cols) < lo[r]) | (np.ceil(cols) >= hi[r])
    if not outside.any():
        return lo, hi
    slope = (m - 1) / (n - 1)
    rows = np.concatenate([[rows[0] - n], rows, [rows[-1] + n]])
    cols = np.concatenate([[cols[0] - n * slope], cols, [cols[-1] + n * slope]])
    guide = np.maximum.accumulate(np.clip(np.interp(np.arange(n), rows, cols), 0, m - 1))
    path = np.stack([np.arange(n), np.round(guide).astype(np.int64)], axis=1)
    glo, ghi = bands.around_path(path, n, m, radius)
    return np.minimum(lo, glo), np.maximum(hi, ghi)


def pass1_band(n: int, m: int, s: Settings, ks: list[Knot], c: TimeConstraints,
               rate: float) -> tuple[np.ndarray, np.ndarray]:
    """The band of pass 1 and of the capture-frame search: automatic (narrowed to the timecode
    window where that leaves a path), widened to every knot, reshaped by the knots."""
    if c.timecode is not None:
        band, _ = timecode_band(n, m, s, ks, c, rate)
        if band is not None:
            return band
    lo, hi, radius = automatic_band(n, m, s)
    lo, hi = widened(lo, hi, m, ks, rate, radius)
    return constraint_band(n, m, ks, c, rate, lo, hi, s.open_ends)


def timecode_band(n: int, m: int, s: Settings, ks: list[Knot], c: TimeConstraints,
                  rate: float) -> tuple[tuple[np.ndarray, np.ndarray] | None, str | None]:
    """The automatic band within `window_s` of the timecode line, widened to the user's knots as
    the automatic band is (a pin outside the window still steers the search), reshaped by the
    knots; or None and why, where no path fits in it (the takes do not overlap on the timecode,
    or fixed ends the line does not pass near)."""
    prior = c.timecode
    lo, hi, _ = automatic_band(n, m, s)
    line = np.interp(np.arange(n) / rate, prior.body_t, prior.hand_t) * rate
    radius = prior.window_s * rate
    wlo, whi = bands.around_line(line, m, radius)
    lo, hi = np.maximum(lo, wlo), np.minimum(hi, whi)  # may be infeasible: constraint_band says so
    lo, hi = widened(lo, hi, m, ks, rate, int(math.ceil(radius)))
    try:
        return constraint_band(n, m, ks, c, rate, lo, hi, s.open_ends), None
    except ConstraintError as e:
        return None, str(e)


def timecode_fits(n_body: int, body_fps: float, n_hand: int, hand_fps: float, ks: list[Knot],
                  c: TimeConstraints, s: Settings) -> str | None:
    """Why the timecode window leaves no path on the capture-frame search's or pass 1's grid
    (the automatic band then stands in), or None where it fits on both."""
    for fps in (s.search_fps, s.coarse_fps):
        rate = grid_rate(n_body, body_fps, fps)
        _, why = timecode_band(grid_size(n_body, body_fps, rate), grid_size(n_hand, hand_fps, rate), s, ks, c, rate)
        if why is not None:
            return why
    return None
