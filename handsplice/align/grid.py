"""Search bands on a grid of `rate` samples per second: the pass-1 band and the user's constraints."""

from __future__ import annotations

import math

import numpy as np

from handsplice.align import band as bands
from handsplice.align.settings import Settings, TimeConstraints


def constraint_band(n, m, c: TimeConstraints, rate, lo, hi, open_ends) -> tuple[np.ndarray, np.ndarray]:
    """Intersect a band with the constraints expressed on a grid of `rate` samples per second."""
    def row(t):
        return int(min(max(round(t * rate), 0), n - 1))

    def cols(t0, t1):
        return int(min(max(math.floor(t0 * rate + 1e-9), 0), m - 1)), int(min(max(math.ceil(t1 * rate - 1e-9), 0), m - 1))

    pins = [(row(b), *cols(h0, h1)) for b, h0, h1 in c.pins]
    rects = []
    for b0, b1, h0, h1, tol in c.regions:
        rects.append((row(b0), row(b1), cols(h0, h0)[0], cols(h1, h1)[1], int(math.ceil(tol * rate - 1e-9))))
    return bands.with_constraints(lo, hi, pins, rects, m=m, open_begin=open_ends, open_end=open_ends,
                                  labels=list(c.pin_labels) + list(c.region_labels))


def pass1_band(n, m, s: Settings, c: TimeConstraints, rate) -> tuple[np.ndarray, np.ndarray]:
    radius_fraction = s.band_pass1 if s.band_pass1 is not None else 0.3
    radius = max(int(math.ceil(radius_fraction * max(n, m))), abs(n - m) + 2, 3)
    lo, hi = bands.sakoe_chiba(n, m, radius)
    return constraint_band(n, m, c, rate, lo, hi, s.open_ends)
