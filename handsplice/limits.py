"""How much work a pair of clips asks for, estimated from their headers, and the limits on it.

A 2 KB upload saying `Frame Time: 3600` asks for a 2-million-row grid; a header of 10,000 joints
times 100,000 frames asks for 100 GB of forward kinematics. Both are refused here, before the
rows are parsed, with a message naming the limit and the environment variable that raises it.
`summarize` reads only the header and counts the rows, in bounded time and memory, so the
service can call it at submission; the pipeline calls `check_files` before reading the motion.

The estimate follows what the aligner allocates (handsplice/align/settings.py, two_pass.py,
multires.py): the capture search on a `search_fps` grid, pass 1 on `coarse_fps`, pass 2 on the
finer grid, whose band cells are the largest arrays of a long take. README.md ("Limits") gives
measured peaks beside the estimate.
"""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass, fields
from pathlib import Path

from handsplice.errors import LimitExceeded


@dataclass(frozen=True)
class Limits:
    """Per-job limits. The defaults pass a 60-minute take at 120 fps (estimated ~4 GB with both hands)."""

    max_duration_s: float = 2 * 3600.0
    max_frames: int = 1_000_000
    max_joints: int = 10_000
    max_depth: int = 1_000
    max_header_bytes: int = 16 << 20
    max_band_cells: int = 500_000_000
    max_memory_mb: float = 8192.0

    @classmethod
    def from_env(cls, environ=None) -> "Limits":
        """Defaults overridden by HANDSPLICE_MAX_DURATION_S, HANDSPLICE_MAX_FRAMES, ... (see ENV)."""
        environ = os.environ if environ is None else environ
        values = {}
        for f in fields(cls):
            raw = environ.get(ENV[f.name])
            if raw is None or not raw.strip():
                continue
            try:
                value = float(raw)
            except ValueError:
                value = math.nan
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{ENV[f.name]} must be a positive number, got {raw!r}")
            values[f.name] = value if f.type in (float, "float") else int(value)
        return cls(**values)


ENV = {
    "max_duration_s": "HANDSPLICE_MAX_DURATION_S",
    "max_frames": "HANDSPLICE_MAX_FRAMES",
    "max_joints": "HANDSPLICE_MAX_JOINTS",
    "max_depth": "HANDSPLICE_MAX_DEPTH",
    "max_header_bytes": "HANDSPLICE_MAX_HEADER_BYTES",
    "max_band_cells": "HANDSPLICE_MAX_BAND_CELLS",
    "max_memory_mb": "HANDSPLICE_MAX_MEMORY_MB",
}


@dataclass(frozen=True)
class ClipSummary:
    """What the header says about a clip, and its row count (the clip's length: see
    handsplice.motion.bvh.check_frame_count)."""

    frames: int
    frame_time: float
    joints: int
    depth: int  # joints on the longest root-to-leaf chain
    header_bytes: int
    format: str = "bvh"
    channels: int = 0
    file_bytes: int = 0

    @property
    def duration_s(self) -> float:
        return self.frames * self.frame_time

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time


@dataclass(frozen=True)
class WorkEstimate:
    """Grids (rows = body samples, cols = hand samples) of the three alignment stages, the band
    cells one alignment fills (capture search + pass 1 as dtw_auto visits them, + pass 2), and
    the estimated peak memory of the whole splice."""

    search_grid: tuple[int, int]
    pass1_grid: tuple[int, int]
    pass2_grid: tuple[int, int]
    band_cells: int
    pass2_band_cells: int
    memory_bytes: int

    @property
    def grid_rows(self) -> int:
        return max(self.search_grid[0], self.pass1_grid[0], self.pass2_grid[0])

    @property
    def grid_cols(self) -> int:
        return max(self.search_grid[1], self.pass1_grid[1], self.pass2_grid[1])

    @property
    def memory_mb(self) -> float:
        return self.memory_bytes / 2**20

    def as_dict(self) -> dict:
        return {**asdict(self), "grid_rows": self.grid_rows, "grid_cols": self.grid_cols,
                "memory_mb": round(self.memory_mb, 1)}


# ---------------------------------------------------------------- summaries


def summarize(path: str | Path, limits: Limits | None = None, take: str | None = None,
              armature: str | None = None) -> ClipSummary:
    """Header facts and row count of a motion file, without parsing the rows. Work is bounded:
    at most `limits.max_header_bytes` are read looking for the header's end, and the rows are
    counted a chunk at a time with numpy. Raises the reader's typed errors (BVHError) or
    LimitExceeded for an overlong header. `take`: the FBX/USD take to measure (see
    handsplice.motion.formats.choose_take; BVH has one); `armature`: the FBX skeleton, likewise."""
    limits = limits or Limits.from_env()
    fmt = _format_of(path)
    if fmt == "bvh":
        return _summarize_bvh(Path(path), limits)
    return _summarize_transforms(Path(path), take, armature)


def _format_of(path) -> str:
    """The file's format, from its first bytes (handsplice.motion.formats.detect)."""
    from handsplice.motion.formats import detect

    return detect(path)


def _summarize_transforms(path: Path, take: str | None, armature: str | None = None) -> ClipSummary:
    """FBX (a scan of the node tree, no Blender) and USD (the stage's skeleton and time range)."""
    from handsplice.motion.formats import check_header

    h = check_header(path, take, armature=armature)
    return ClipSummary(frames=h.n_frames, frame_time=h.frame_time, joints=len(h.joints), depth=h.depth,
                       header_bytes=h.header_bytes, format=h.format, channels=6 * len(h.joints),
                       file_bytes=path.stat().st_size)


def _summarize_bvh(path: Path, limits: Limits) -> ClipSummary:
    from handsplice.motion.bvh import HeaderTooLong, TooManyJoints, _read_header, check_frame_count, count_rows
    from handsplice.motion.skeleton import joint_depths

    with open(path, "rb") as f:
        try:
            header, _, header_bytes = _read_header(f, str(path), max_bytes=limits.max_header_bytes,
                                                   max_joints=limits.max_joints)
        except HeaderTooLong:
            raise _exceeded("the header", "max_header_bytes", limits.max_header_bytes + 1, limits,
                            "bytes", where=str(path), at_least=True) from None
        except TooManyJoints:
            raise _exceeded("its joint count", "max_joints", limits.max_joints + 1, limits,
                            "joints", where=str(path), at_least=True) from None
        f.seek(header_bytes)
        rows = count_rows(f)
        file_bytes = f.tell()
    frames = check_frame_count(header.n_frames, rows, str(path), warn=False)
    return ClipSummary(frames=frames, frame_time=header.frame_time, joints=len(header.joints),
                       depth=max(joint_depths([j.parent for j in header.joints]), default=-1) + 1, header_bytes=header_bytes,
                       format="bvh", channels=header.n_channels, file_bytes=file_bytes)


# ---------------------------------------------------------------- the estimate

# Memory model, bytes, fitted to peak RSS measured by bench/limits_memory.py (README.md "Limits"):
_BASE = 200 << 20  # interpreter, numpy, scipy, numba kernels, pydantic
_PER_VALUE = 8  # each channel value of both clips, parsed (the parser's transient copy is smaller than FK)
_PER_FRAME_JOINT = 84  # forward kinematics, (F, J) arrays of both clips at once, every joint touched
_PER_TRACK_SAMPLE = 400  # per arm and grid sample: tracks, resampled copies, pass features
_PER_PASS2_CELL = 17  # packed costs (two float64 arrays at once) + one byte of directions
_PER_PASS1_CELL = 1  # directions of the exact banded DTW


def estimate(body: ClipSummary, hand: ClipSummary, options: dict | None = None) -> WorkEstimate:
    """Grid sizes, band cells and peak memory the splice of these clips will need, by the
    aligner's own rules (arithmetic only: costs nothing however large the clips claim to be)."""
    from handsplice.align.multires import EXACT_CELLS, RADIUS
    from handsplice.pipeline import parse_options, settings_for

    opts = parse_options(options)
    s = settings_for(opts)
    n_arms = 2 if opts.side == "both" else 1
    body_fps, hand_fps = body.fps, hand.fps

    def grid(clip: ClipSummary, rate: float) -> int:
        return max(int(math.floor(max(clip.frames - 1, 0) * clip.frame_time * rate + 1e-9)) + 1, 1)

    def pass1_cells(n: int, m: int) -> int:
        fraction = s.band_pass1 if s.band_pass1 is not None else 0.3
        radius = max(math.ceil(fraction * max(n, m)), abs(n - m) + 2, 3)
        cells = _sakoe_chiba_cells(n, m, radius)
        if cells <= EXACT_CELLS:
            return cells
        return min(cells, EXACT_CELLS + 3 * (2 * RADIUS + 1) * (n + m))  # multires: windows per level

    search = (grid(body, s.search_fps), grid(hand, s.search_fps))
    pass1 = (grid(body, s.coarse_fps), grid(hand, s.coarse_fps))
    duration = max(body.frames - 1, 0) * body.frame_time
    rate2 = min(s.fine_fps, max(body_fps, hand_fps), max(s.fine_max_rows / max(duration, 1e-9), 2 * s.coarse_fps))
    pass2 = (grid(body, rate2), grid(hand, rate2))
    radius2 = max(2, int(round(s.band_pass2_s * rate2)))
    cells2 = min(pass2[0] * pass2[1], (2 * radius2 + 1) * (pass2[0] + pass2[1]))
    cells1 = pass1_cells(*search) + pass1_cells(*pass1)

    memory = _BASE + cells2 * _PER_PASS2_CELL + cells1 * _PER_PASS1_CELL
    for clip in (body, hand):
        channels = clip.channels or 6 * clip.joints
        memory += clip.frames * (channels * _PER_VALUE + clip.joints * _PER_FRAME_JOINT)
    samples = sum(search) + sum(pass1) + sum(pass2) + body.frames + hand.frames
    memory += n_arms * samples * _PER_TRACK_SAMPLE
    return WorkEstimate(search, pass1, pass2, int(cells1 + cells2), int(cells2), int(memory))


def _sakoe_chiba_cells(n: int, m: int, radius: float) -> int:
    """Cells of handsplice.align.band.sakoe_chiba(n, m, radius), in closed form (to within about
    a cell per row): row i spans [centre - radius, centre + radius] cut to the grid, centre = i * slope."""
    if n <= 1:
        return m
    slope = (m - 1) / (n - 1)

    def over(a: float) -> float:  # sum over rows of max(0, centre - a)
        if slope == 0:
            return n * max(0.0, -a)
        first = max(0, math.floor(a / slope) + 1)
        if first >= n:
            return 0.0
        count = n - first
        return slope * (first + n - 1) * count / 2 - a * count

    his = slope * n * (n - 1) / 2 + n * (radius + 1) - over(m - radius - 1)
    los = over(radius)
    return int(max(his - los, n))


# ---------------------------------------------------------------- the checks


def _exceeded(what: str, limit: str, value, limits: Limits, unit: str, where: str | None = None,
              at_least: bool = False) -> LimitExceeded:
    maximum = getattr(limits, limit)
    shown = f"{'more than ' if at_least else ''}{_fmt(value if not at_least else maximum)}"
    return LimitExceeded(f"{what} is {shown} {unit}, over the limit of {_fmt(maximum)} {unit} "
                         f"(set {ENV[limit]} to raise it)",
                         limit=limit, value=value, maximum=maximum, env=ENV[limit], where=where)


def _fmt(x) -> str:
    return f"{x:,.0f}" if float(x).is_integer() or abs(x) >= 100 else f"{x:.3g}"


def check_clips(body: ClipSummary, hand: ClipSummary, limits: Limits | None = None) -> None:
    """Each clip's duration, frames, joints, depth and header size against the limits."""
    limits = limits or Limits.from_env()
    for label, clip in (("body clip", body), ("hand clip", hand)):
        checks = [("its duration", "max_duration_s", clip.duration_s, "s"),
                  ("its frame count", "max_frames", clip.frames, "frames"),
                  ("its joint count", "max_joints", clip.joints, "joints"),
                  ("its hierarchy depth", "max_depth", clip.depth, "joints"),
                  ("its header", "max_header_bytes", clip.header_bytes, "bytes")]
        for what, limit, value, unit in checks:
            if value > getattr(limits, limit):
                raise _exceeded(what, limit, value, limits, unit, where=label)


def check(estimate: WorkEstimate, limits: Limits | None = None) -> None:
    """The estimated alignment work (band cells) and peak memory against the limits."""
    limits = limits or Limits.from_env()
    if estimate.band_cells > limits.max_band_cells:
        raise _exceeded("the alignment's band", "max_band_cells", estimate.band_cells, limits, "cells",
                        where="alignment")
    if estimate.memory_mb > limits.max_memory_mb:
        raise _exceeded("the estimated peak memory", "max_memory_mb", round(estimate.memory_mb), limits, "MB",
                        where="alignment")


def _option(options, name: str):
    return options.get(name) if isinstance(options, dict) else getattr(options, name, None)


def check_files(body_path, hand_path, options: dict | None = None, limits: Limits | None = None) -> WorkEstimate:
    """summarize both files, check_clips, estimate, check: the whole refusal, before any row is
    parsed. Returns the estimate."""
    limits = limits or Limits.from_env()
    body = summarize(body_path, limits, _option(options, "body_take"), _option(options, "body_armature"))
    hand = summarize(hand_path, limits, _option(options, "hand_take"), _option(options, "hand_armature"))
    check_clips(body, hand, limits)
    work = estimate(body, hand, options)
    check(work, limits)
    return work
