"""Settings of the aligner and the constraints in the form it uses (seconds of each clip)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Settings:
    search_fps: float = 15.0  # grid of the capture-frame search
    coarse_fps: float = 30.0  # grid of pass 1
    fine_fps: float = 120.0  # grid of pass 2 (capped by the clips' own rates)
    fine_max_rows: int = 80_000  # long takes: pass 2's grid comes down to keep to this (never below 60 Hz)
    smooth_s: float = 0.04  # Gaussian sigma of the derivative filter, seconds
    pass1_value_weight: float = 2.0  # weight of normalised orientations beside the signs in pass 1
    dead_zone: float = 0.1  # derivative values under this fraction of their RMS have sign 0
    soft_sign: float = 0.3  # pass-2 phases: tanh(derivative / (soft_sign * RMS))
    palm_weight: float = 0.3  # share of the palm angle (the paper's pass-2 cost) in ours
    value_weight: float = 1.0  # weight of the normalised values beside the soft signs in pass 2
    wrist_weight: float = 0.5  # weight of the wrist angles among the pass-2 features
    band_pass1: float | None = None  # half-width, fraction of the longer clip (None: automatic)
    band_pass2_s: float = 0.25  # half-width around the pass-1 path, seconds
    stiffness: float = 3e3  # warp fit: resistance to tempo change where matches are weak (at 60 Hz)
    tempo_weight: float = 10.0  # warp fit: pull towards the mean tempo where nothing is matched
    refine_iterations: int = 2
    capture_rounds: int = 2  # alignments run; each after the first starts from the last one's frame
    prior_weight: float = 0.05  # pass-2 fit: pull towards the pass-1 warp where matches are weak
    still_sharpness: float = 0.2  # warp fit: matches under this fraction of the mean sharpness fade quadratically
    outlier_s: float | None = None  # warp fit: if set, matches this far (s) from the warp lose their pull
    robust_iterations: int = 3  # warp fit: reweightings that let the tempo change abruptly
    open_ends: bool = False


@dataclass(frozen=True)
class TimeConstraints:
    """Constraints in seconds of each clip: pins (body_t, hand_lo_t, hand_hi_t) and regions
    (body0_t, body1_t, hand0_t, hand1_t, tolerance_t), each with a label naming it."""

    pins: list[tuple[float, float, float]] = field(default_factory=list)
    pin_labels: list[str] = field(default_factory=list)
    regions: list[tuple[float, float, float, float, float]] = field(default_factory=list)
    region_labels: list[str] = field(default_factory=list)
    body_fps: float | None = None  # the clips' rates, to name moments in frames in messages
    hand_fps: float | None = None
    timecode: TimecodePrior | None = None  # options.timecode=prior: pass 1 keeps near the timecode line


@dataclass(frozen=True)
class TimecodePrior:
    """The timecode line as plain data: `hand_t[i]` is the hand-clip time (s) sharing a timecode
    with body-clip time `body_t[i]` (s, increasing); pass 1 searches within `window_s` of it."""

    body_t: np.ndarray
    hand_t: np.ndarray
    window_s: float = 2.0
