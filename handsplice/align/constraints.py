"""User constraints as the aligner uses them: knots in seconds of each clip, checked for
feasibility in the user's own units, and turned into (a) restrictions of a DTW band on a grid and
(b) hard bounds of the warp fit.

A knot says: at body time `body_t` the warp shows a hand time in [hand_lo, hand_hi]. Pairs are one
knot each (their tolerance gives the range), a region is two (its corners: monotonicity keeps the
rows between inside it), fixed ends are two more (first frame to first frame, last to last).
The DTW band is only steered by them (conservatively: a grid cell never excludes a warp the
continuous problem allows); exactness comes from the warp fit, where each knot is a hard bound on
the warp read the way the user reads it (linear interpolation between body frames)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from handsplice.align.settings import TimeConstraints
from handsplice.align.warp import MIN_SLOPE, Bound, interpolation
from handsplice.errors import ConstraintError

SAME_MOMENT_S = 1e-6  # two knots closer than this in body time are at the same body moment


@dataclass(frozen=True)
class Knot:
    body_t: float
    hand_lo: float
    hand_hi: float
    label: str
    user: bool = True  # False for the fixed ends and the hand clip's range


def _frame(t: float, fps: float | None) -> str:
    """A moment as the user reads it: a frame (fractional if between frames) and seconds."""
    if fps is None:
        return f"{t:.4g} s"
    f = t * fps
    frame = f"{int(round(f))}" if abs(f - round(f)) < 1e-6 else f"{f:.2f}"
    return f"frame {frame} ({t:.3f} s)"


def knots(c: TimeConstraints, open_ends: bool, body_end: float, hand_end: float) -> list[Knot]:
    """Every constraint as knots sorted by body time; with fixed ends, the two corners; always,
    the hand clip's range at the body's first and last frame (the warp never leaves the clip)."""
    out = [Knot(b, lo, hi, label) for (b, lo, hi), label in zip(c.pins, c.pin_labels)]
    for (b0, b1, h0, h1, tol), label in zip(c.regions, c.region_labels):
        out += [Knot(b0, max(h0 - tol, 0.0), min(h0 + tol, hand_end), label),
                Knot(b1, max(h1 - tol, 0.0), min(h1 + tol, hand_end), label)]
    if open_ends:
        out += [Knot(0.0, 0.0, hand_end, "the hand clip's range", False),
                Knot(body_end, 0.0, hand_end, "the hand clip's range", False)]
    else:
        out += [Knot(0.0, 0.0, 0.0, "the fixed start (endpoints fixed: first body frame shows the first hand "
                                    "frame; use endpoints open for extra hand lead-in)", False),
                Knot(body_end, hand_end, hand_end, "the fixed end (endpoints fixed: last body frame shows the last "
                                                   "hand frame; use endpoints open for extra hand lead-out)", False)]
    return sorted(out, key=lambda k: k.body_t)


def _frames_of(f: float) -> set[int]:
    """The body frames a reading at fractional frame f interpolates between."""
    nearest = round(f)
    if abs(f - nearest) < 1e-6:
        return {int(nearest)}
    return {int(np.floor(f)), int(np.floor(f)) + 1}


def check_feasible(ks: list[Knot], c: TimeConstraints) -> None:
    """Refuse, naming the constraints and speaking in frames and seconds, any set of knots no
    monotone (nondecreasing) warp passes through."""
    body, hand = c.body_fps, c.hand_fps
    pairs = set(c.pin_labels)
    user = [k for k in ks if k.user]
    for a, b in zip(user, user[1:]):
        gap = b.body_t - a.body_t
        if a.label == b.label:
            continue
        if gap < SAME_MOMENT_S and a.label in pairs and b.label in pairs:
            raise ConstraintError(f"pins the same body frame ({_frame(b.body_t, body)}) as {a.label}; "
                                  f"give one pair per body frame (a tolerance widens it)", where=b.label)
        if gap >= SAME_MOMENT_S and body and _frames_of(a.body_t * body) & _frames_of(b.body_t * body):
            raise ConstraintError(f"shares a body frame with {a.label} (body {_frame(b.body_t, body)} and "
                                  f"{_frame(a.body_t, body)}): the warp is given per body frame, linear between "
                                  f"frames, so two constraints between the same frames may contradict; move one "
                                  f"a frame away or onto the same moment", where=b.label)
    value, owner, owner_t = -math.inf, None, 0.0  # the lowest warp value possible so far, and who forces it
    for k in ks:
        need = value
        if need > k.hand_hi + 1e-9:
            if owner.label == k.label:
                raise ConstraintError("cannot be satisfied: its hand range ends before it starts", where=k.label)
            if k.body_t - owner_t < SAME_MOMENT_S:
                raise ConstraintError(f"contradicts {owner.label} at body {_frame(k.body_t, body)}: "
                                      f"hand {_frame(k.hand_hi, hand)} at most, but {owner.label} needs at least "
                                      f"{_frame(owner.hand_lo, hand)}", where=k.label)
            raise ConstraintError(
                f"crosses {owner.label}: that puts body {_frame(owner_t, body)} at hand {_frame(owner.hand_lo, hand)} "
                f"or later, this puts the later body {_frame(k.body_t, body)} at hand {_frame(k.hand_hi, hand)} or "
                f"earlier; a later body moment cannot show an earlier hand moment", where=k.label)
        if k.hand_lo > need:
            value, owner, owner_t = k.hand_lo, k, k.body_t


def slope_floor(ks: list[Knot], rate: float, n_rows: int) -> np.ndarray:
    """Least rise of the warp per grid row: MIN_SLOPE (strictly increasing, so the fingers never
    freeze), except between two knots that leave no room for it (a hold the user asked for)."""
    floor = np.full(max(n_rows - 1, 0), MIN_SLOPE)
    for a, b in zip(ks, ks[1:]):
        r0, r1 = a.body_t * rate, b.body_t * rate
        if (b.hand_hi - a.hand_lo) * rate < MIN_SLOPE * (r1 - r0 + 2) + 1e-9:
            floor[max(int(math.floor(r0 + 1e-9)), 0):int(math.ceil(r1 - 1e-9))] = 0.0
    return floor


def band_restrictions(ks: list[Knot], rate: float, n: int, m: int) -> list[tuple[int, int, int, int, int]]:
    """The knots on a grid of `rate` samples per second, as boxes (k, row0, row1, col_lo, col_hi)
    for band.with_constraints: a warp through body row r (fractional) at hand columns [a, b]
    visits cell (round r, round of a value in [a, b]), so rows before floor(r) keep columns
    <= ceil(b) and rows after ceil(r) columns >= floor(a). Never excludes a feasible warp."""
    out = []
    for k, knot in enumerate(ks):
        r = min(max(knot.body_t * rate, 0.0), n - 1.0)
        a = min(max(knot.hand_lo * rate, 0.0), m - 1.0)
        b = min(max(knot.hand_hi * rate, 0.0), m - 1.0)
        r0, r1 = math.floor(r + 1e-9), math.ceil(r - 1e-9)
        if r0 >= 1:
            out.append((k, 0, r0 - 1, 0, min(math.ceil(b - 1e-9), m - 1)))
        if r1 <= n - 2:
            out.append((k, r1 + 1, n - 1, max(math.floor(a + 1e-9), 0), m - 1))
    return out


def fit_bounds(ks: list[Knot], rate: float, n_rows: int, body_fps: float | None = None,
               n_body: int | None = None) -> list[Bound]:
    """The knots as hard bounds of the warp fit on a grid of `rate` (warp values in grid columns).
    With `body_fps`, a knot's value is read as the user reads it: the warp sampled at the body's
    frames, linearly interpolated between them (a pin at a time between two frames)."""
    out = []
    for knot in ks:
        lo, hi = knot.hand_lo * rate, knot.hand_hi * rate
        if body_fps is None:
            rows, weights = interpolation(knot.body_t * rate, n_rows)
        else:
            frames, frame_w = interpolation(knot.body_t * body_fps, n_body)
            parts = [interpolation(f * rate / body_fps, n_rows) for f in frames]
            rows = np.concatenate([p[0] for p in parts])
            weights = np.concatenate([w * p[1] for w, p in zip(frame_w, parts)])
        out.append(Bound(rows, weights, lo, hi))
    return out


def describe(rate: float, body_fps: float | None, hand_fps: float | None):
    """Functions naming a grid row and a grid column in the user's frames and seconds."""
    return (lambda row: f"body {_frame(row / rate, body_fps)}", lambda col: f"hand {_frame(col / rate, hand_fps)}")
