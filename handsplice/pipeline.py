"""The whole splice, as the CLI and the workers run it: read, find roles, align, splice.

Inputs are validated here once (options, constraints against the clips' frame ranges, joint
roles), so every caller reports bad input the same way: a HandspliceError with a stable code."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np
from pydantic import ValidationError

from api_schema.constraints import Constraints
from api_schema.options import SpliceOptions
from handsplice.align.confidence import low_confidence_stretches
from handsplice.align.constraints import check_feasible, knots
from handsplice.align.features import arm_track
from handsplice.align.grid import timecode_fits
from handsplice.align.settings import TimecodePrior
from handsplice.align.two_pass import Alignment, Settings, TimeConstraints, align
from handsplice.errors import ConstraintError, JointRoleError, OptionsError
from handsplice.limits import check_files
from handsplice.motion import Motion
from handsplice.motion.formats import check_header, output_format, read_clips
from handsplice.motion.kinematics import forward_kinematics
from handsplice.motion.roles import ArmRoles, find_arm, find_torso, sides_present
from handsplice.splice.splice import splice_hand

Progress = Callable[[str, float], None]


@dataclass
class SpliceResult:
    motion: Motion
    alignment: dict
    timings: dict[str, float]
    warps: dict[str, Alignment] = field(default_factory=dict)  # 'both' or per side
    body_tracks: dict = field(default_factory=dict)  # side -> ArmTrack (for reports and benchmarks)
    hand_tracks: dict = field(default_factory=dict)
    settings: Settings | None = None
    time_constraints: TimeConstraints | None = None
    formats: dict[str, str] = field(default_factory=dict)  # 'body' / 'hand' -> the file's format
    start_s: dict[str, float | None] = field(default_factory=dict)  # each take's start time, if the file has one
    frame_timecode: np.ndarray | None = None  # the body file's per-frame timecode (s), carried into the output
    output_format: str = "bvh"  # options.output_format, else the body file's format
    hand: Motion | None = None  # the hand clip as read (splice_files), e.g. for a BVH preview of an FBX one


def _validated(model, value, error, where: str):
    """`value` as `model` (a dict, None for the defaults, or already a model); a pydantic error
    becomes `error` naming every field at fault."""
    if isinstance(value, model):
        return value
    try:
        return model.model_validate(value or {})
    except ValidationError as e:
        message = "; ".join(f"{'.'.join(str(p) for p in err['loc']) or '(root)'}: {err['msg']}" for err in e.errors())
        raise error(message, where=where) from None


def parse_options(options: dict | SpliceOptions | None) -> SpliceOptions:
    return _validated(SpliceOptions, options, OptionsError, "options")


def parse_constraints(constraints: dict | Constraints | None) -> Constraints:
    return _validated(Constraints, constraints, ConstraintError, "constraints")


def time_constraints(c: Constraints, body_frames: int, body_fps: float,
                     hand_frames: int, hand_fps: float, open_ends: bool = True) -> TimeConstraints:
    """Frames/seconds of each clip -> seconds, checked against each clip's range and for
    feasibility (with the endpoint mode: fixed ends pin the corners too)."""
    body_end, hand_end = (body_frames - 1) / body_fps, (hand_frames - 1) / hand_fps

    def check(value_t, end_t, label, what):
        if not 0 <= value_t <= end_t + 1e-9:
            raise ConstraintError(f"{what} is outside the clip (0 .. {end_t:.4g} s)", where=label)

    pins, pin_labels = [], []
    for k, p in enumerate(c.pairs):
        b = p.body_frame / body_fps if p.body_frame is not None else p.body_time
        h = p.hand_frame / hand_fps if p.hand_frame is not None else p.hand_time
        label = "constraints.pairs[{}] ({})".format(
            k, ", ".join(f"{key} {val}" for key, val in p.model_dump(exclude_none=True).items()))
        body_at = f"frame {p.body_frame}" if p.body_frame is not None else f"time {p.body_time} s"
        hand_at = f"frame {p.hand_frame}" if p.hand_frame is not None else f"time {p.hand_time} s"
        check(b, body_end, label, f"body {body_at}")
        check(h, hand_end, label, f"hand {hand_at}")
        tol = p.tolerance / hand_fps
        pins.append((b, max(h - tol, 0.0), min(h + tol, hand_end)))
        pin_labels.append(label)
    regions, region_labels = [], []
    for k, r in enumerate(c.regions):
        label = f"constraints.regions[{k}] (body {list(r.body)}, hand {list(r.hand)})"
        b0, b1 = r.body[0] / body_fps, r.body[1] / body_fps
        h0, h1 = r.hand[0] / hand_fps, r.hand[1] / hand_fps
        check(b1, body_end, label, f"body frame {r.body[1]}")
        check(h1, hand_end, label, f"hand frame {r.hand[1]}")
        regions.append((b0, b1, h0, h1, r.tolerance / hand_fps))
        region_labels.append(label)
    tc = TimeConstraints(pins, pin_labels, regions, region_labels, body_fps, hand_fps)
    check_feasible(knots(tc, open_ends, body_end, hand_end), tc)
    return tc


def _sides(options: SpliceOptions, body: Motion, hand: Motion) -> list[str]:
    body_sides = sides_present(body)
    hand_sides = sides_present(hand)
    wanted = ["left", "right"] if options.side == "both" else [options.side]
    if not hand_sides:  # a hand-only rig whose joints carry no side: the request says which
        if options.side == "both":
            raise OptionsError("the hand clip's joints carry no side (e.g. WRIST, INDEX_MCP): "
                               "say which hand it is with side=left or side=right", where="options.side")
        hand_sides = wanted
    sides = [s for s in wanted if s in body_sides and s in hand_sides]
    if not sides:
        raise JointRoleError(
            f"no {' or '.join(wanted)} arm in both clips (body has {body_sides or 'none'}, "
            f"hand has {hand_sides or 'none'}); joints seen in the hand clip: "
            f"{', '.join(j.name for j in hand.joints)}", where="options.side")
    return sides


def _joint_map(options: SpliceOptions, clip: str, side: str) -> dict | None:
    maps = options.joint_map
    clip_map = getattr(maps, clip) if maps else None
    side_map = getattr(clip_map, side) if clip_map else None
    return side_map.model_dump(exclude_none=True) if side_map else None


def _roles(options: SpliceOptions, body: Motion, hand: Motion, sides: list[str]):
    body_arms, hand_arms = {}, {}
    for side in sides:
        body_arms[side] = _with_where(find_arm, "body", body, side, _joint_map(options, "body", side))
        hand_arms[side] = _with_where(find_arm, "hand", hand, side, _joint_map(options, "hand", side))
    torso_name = options.joint_map.body.torso if options.joint_map and options.joint_map.body else None
    body_torso = _with_where(find_torso, "body", body, torso_name)
    try:
        hand_name = options.joint_map.hand.torso if options.joint_map and options.joint_map.hand else None
        hand_torso = find_torso(hand, hand_name) if hand_name or len(sides_present(hand)) == 2 else None
    except JointRoleError:
        hand_torso = None  # a hand session without a torso: its capture frame stands in
    for side, arm in hand_arms.items():
        if options.wrist != "body" and arm.forearm is None:
            raise OptionsError(
                f"wrist={options.wrist!r} takes the hand clip's wrist relative to its forearm, but the hand "
                f"clip's {side} hand ({hand.joints[arm.hand].name}) has no forearm above it: use wrist='body'",
                code="wrist_needs_forearm", where="options.wrist")
    return body_arms, hand_arms, body_torso, hand_torso


def _with_where(fn, clip, *args):
    try:
        return fn(*args)
    except JointRoleError as e:
        e.where = f"{clip} clip" + (f" ({e.where})" if e.where else "")
        raise


def check_inputs(body_path, hand_path, constraints=None, options=None) -> str:
    """The cheap checks: options, headers (format by content, takes), joint roles, constraint
    schema and ranges. Never loads Blender or reads the motion."""
    opts = parse_options(options)
    cons = parse_constraints(constraints)
    body_h = check_header(body_path, opts.body_take, "body clip", opts.body_armature)
    hand_h = check_header(hand_path, opts.hand_take, "hand clip", opts.hand_armature)
    body, hand = body_h.skeleton(Path(body_path).stem), hand_h.skeleton(Path(hand_path).stem)
    _roles(opts, body, hand, _sides(opts, body, hand))
    time_constraints(cons, body_h.n_frames, 1 / body_h.frame_time, hand_h.n_frames, 1 / hand_h.frame_time,
                     opts.endpoints == "open")
    return output_format(opts.output_format, body_h.format)


def settings_for(options: SpliceOptions) -> Settings:
    kwargs = {"open_ends": options.endpoints == "open"}
    if options.band_pass1 is not None:
        kwargs["band_pass1"] = options.band_pass1
    if options.band_pass2 is not None:
        kwargs["band_pass2_s"] = options.band_pass2 / Settings.fine_fps
    return Settings(**kwargs)


def splice_motions(body: Motion, hand: Motion, constraints=None, options=None,
                   progress: Progress | None = None, start_s: tuple[float | None, float | None] = (None, None),
                   frame_timecodes: tuple[np.ndarray | None, np.ndarray | None] = (None, None)) -> SpliceResult:
    """`start_s`: the body and hand takes' start times (timecodes) where the files carry them;
    `frame_timecodes`: each frame's timecode (s) where the file has one per frame (it wins)."""
    report = progress or (lambda stage, fraction: None)
    timings: dict[str, float] = {}
    clock = time.perf_counter()

    def lap(stage):
        nonlocal clock
        now = time.perf_counter()
        timings[stage] = timings.get(stage, 0.0) + now - clock
        clock = now

    opts, cons = parse_options(options), parse_constraints(constraints)
    sides = _sides(opts, body, hand)
    body_arms, hand_arms, body_torso, hand_torso = _roles(opts, body, hand, sides)
    tc = time_constraints(cons, body.n_frames, body.fps, hand.n_frames, hand.fps, opts.endpoints == "open")
    for clip, motion in (("body", body), ("hand", hand)):
        if motion.n_frames < 8:
            raise OptionsError(f"the {clip} clip has {motion.n_frames} frames; at least 8 are needed to align",
                               where=f"{clip} clip")
    report("features", 0.1)
    body_pos, body_rot = forward_kinematics(body, joints=_tracked(body_arms, body_torso))
    hand_pos, hand_rot = forward_kinematics(hand, joints=_tracked(hand_arms, hand_torso))
    body_tracks = {s: arm_track(body, body_arms[s], body_pos, body_rot, body_torso) for s in sides}
    hand_tracks = {s: arm_track(hand, hand_arms[s], hand_pos, hand_rot, hand_torso) for s in sides}
    del body_pos, body_rot, hand_pos, hand_rot  # long takes: hundreds of MB the tracks no longer need
    lap("features")

    groups = [[s] for s in sides] if opts.per_side_warp else [sides]
    settings = settings_for(opts)
    warps: dict[str, Alignment] = {}
    hand_times: dict[str, np.ndarray] = {}
    clock_tc = [frame_timecode(start, per_frame, m.n_frames, m.fps)
                for start, per_frame, m in zip(start_s, frame_timecodes, (body, hand))]
    line = timecode_line(*clock_tc, hand.fps) if opts.timecode != "ignore" else None
    fallback = None
    if opts.timecode == "prior" and line is not None:
        tc, fallback = _timecode_prior(tc, line, body, hand, opts.timecode_window_s, settings)
    if opts.timecode == "trust" and line is not None:
        hand_end = (hand.n_frames - 1) / hand.fps
        by_timecode = np.where((line >= -1e-9) & (line <= hand_end + 1e-9), np.clip(line, 0.0, hand_end), np.nan)
        hand_times = {s: by_timecode for s in sides}
        groups = []
    for k, group in enumerate(groups):
        report("align", 0.2 + 0.6 * k / len(groups))
        result = align([body_tracks[s] for s in group], [hand_tracks[s] for s in group],
                       body.n_frames, hand.n_frames, tc, settings)
        hand_time = result.hand_time_for_body_frame
        key = group[0] if opts.per_side_warp else "both"
        warps[key] = result
        for s in group:
            hand_times[s] = hand_time
    lap("align")

    report("splice", 0.85)
    out = body
    for s in sides:
        frames = _fill_unmatched(hand_times[s] * hand.fps, hand.n_frames)
        out = splice_hand(body, hand, body_arms[s], hand_arms[s], frames, wrist=opts.wrist,
                          out=None if out is body else out)
    lap("splice")
    report("done", 1.0)
    alignment = alignment_document(body, hand, sides, hand_times, warps, opts, cons, timings)
    if any(t is not None for t in clock_tc):
        alignment["timecode"] = timecode_report(clock_tc, [f is not None for f in frame_timecodes], line,
                                                hand_times[sides[0]], (body.fps, hand.fps), opts, fallback)
    return SpliceResult(out, alignment, timings, warps, body_tracks, hand_tracks, settings, tc,
                        start_s={"body": start_s[0], "hand": start_s[1]}, frame_timecode=frame_timecodes[0])


def _timecode_prior(tc: TimeConstraints, line: np.ndarray, body: Motion, hand: Motion, window_s: float,
                    settings: Settings) -> tuple[TimeConstraints, str | None]:
    """The constraints with the timecode line as pass 1's prior, or without it and why, where
    its window leaves no path (the automatic band then stands in, and the report says so)."""
    tc = replace(tc, timecode=TimecodePrior(np.arange(body.n_frames) / body.fps, line, window_s))
    ks = knots(tc, settings.open_ends, (body.n_frames - 1) / body.fps, (hand.n_frames - 1) / hand.fps)
    why = timecode_fits(body.n_frames, body.fps, hand.n_frames, hand.fps, ks, tc, settings)
    return (tc, None) if why is None else (replace(tc, timecode=None), why)


DEPARTURE_S = 0.1  # the alignment JSON lists where the path leaves the timecode line by more than this


def frame_timecode(start: float | None, per_frame, n: int, fps: float) -> np.ndarray | None:
    """Each frame's timecode (s): the file's own per-frame timecode where it has one, else the
    take's start counted on at the frame rate; None when the file carries neither."""
    if per_frame is not None:
        return np.asarray(per_frame, dtype=np.float64)
    return None if start is None else start + np.arange(n) / fps


def timecode_line(body_tc: np.ndarray | None, hand_tc: np.ndarray | None, hand_fps: float) -> np.ndarray | None:
    """Hand time (s, from the hand take's first frame) sharing a timecode with each body frame;
    None unless both takes carry timecode. Across a jump in the hand's timecode (dropped frames)
    the line crosses from the frame before it to the frame after; past the take it runs on at
    1 s per s (rate conversion is in the seconds)."""
    if body_tc is None or hand_tc is None:
        return None
    tc = np.maximum.accumulate(hand_tc)  # a monotone warp cannot follow timecode running backwards
    t = np.arange(len(tc)) / hand_fps
    line = np.interp(body_tc, tc, t)
    before, after = body_tc < tc[0], body_tc > tc[-1]
    line[before] = body_tc[before] - tc[0]
    line[after] = t[-1] + body_tc[after] - tc[-1]
    return line


def timecode_jumps(tc: np.ndarray, fps: float) -> list[int]:
    """Frames whose timecode does not follow the previous frame's by one frame (within half a
    frame): drops, repeats and resets a per-frame timecode shows."""
    return [int(k) + 1 for k in np.flatnonzero(np.abs(np.diff(tc) * fps - 1.0) > 0.5)]


def timecode_report(clock_tc, per_frame, line, hand_time, rates, opts: SpliceOptions, fallback: str | None) -> dict:
    """The alignment JSON's `timecode`: each take's start and where it came from, the offset,
    how the timecode was used (mode, window, band), and where the path leaves the line."""
    starts = [None if t is None else round(float(t[0]), 6) for t in clock_tc]
    doc = {"mode": opts.timecode, "body_start_s": starts[0], "hand_start_s": starts[1],
           "offset_s": None if line is None else round(starts[1] - starts[0], 6),
           "source": {clip: None if t is None else ("per_frame" if pf else "take_start")
                      for clip, t, pf in zip(("body", "hand"), clock_tc, per_frame)},
           "jumps": {clip: timecode_jumps(t, fps) if pf else []
                     for clip, t, pf, fps in zip(("body", "hand"), clock_tc, per_frame, rates)},
           "departures": []}
    if line is None:
        return doc
    if opts.timecode == "prior":
        doc["window_s"] = opts.timecode_window_s
        doc["band"] = "automatic" if fallback else "timecode_window"
        if fallback:
            doc["fallback_reason"] = f"the timecode window leaves no alignment path ({fallback}); " \
                                     "pass 1 searched the automatic band instead"
    off = np.abs(hand_time - line) > DEPARTURE_S
    off &= ~np.isnan(hand_time)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], off.astype(np.int8), [0]])))
    doc["departures"] = [[int(a), int(b) - 1] for a, b in zip(edges[::2], edges[1::2])]
    doc["departure_threshold_s"] = DEPARTURE_S
    return doc


def _tracked(arms: dict[str, ArmRoles], torso: int | None) -> list[int]:
    """Joints whose global motion the markers need."""
    joints = [j for arm in arms.values() for j in (arm.forearm, arm.hand) if j is not None]
    return joints + ([torso] if torso is not None else [])


def _fill_unmatched(hand_frames: np.ndarray, n_hand: int) -> np.ndarray:
    """Frames for the splice: unmatched body frames hold the nearest matched hand frame."""
    out = hand_frames.copy()
    matched = np.flatnonzero(~np.isnan(out))
    if len(matched) == 0:
        return np.zeros_like(out)
    out[: matched[0]] = out[matched[0]]
    out[matched[-1] + 1:] = out[matched[-1]]
    return np.clip(out, 0.0, n_hand - 1.0)


def _nullable(values: np.ndarray, digits: int = 4) -> list:
    return [None if math.isnan(v) else round(float(v), digits) for v in values]


def alignment_document(body, hand, sides, hand_times, warps, opts, cons, timings) -> dict:
    """The alignment as JSON: hand frame (and times) for every body frame, how far to trust each
    (`confidence`, and the `low_confidence` stretches worth a look), plus the pass costs."""
    first = hand_times[sides[0]]
    # one warp: its confidence; one per side: the lower of the two at each frame
    if not warps:  # timecode=trust: no DTW ran, so no confidence to give
        confidence = np.full(body.n_frames, np.nan)
    else:
        confidence = np.fmin.reduce([w.confidence for w in warps.values()]) if len(warps) > 1 else \
            next(iter(warps.values())).confidence
    confidence = np.round(confidence, 3)  # as written, so the flagged stretches match the numbers
    doc = {
        "body": {"name": body.name, "frames": body.n_frames, "fps": body.fps},
        "hand": {"name": hand.name, "frames": hand.n_frames, "fps": hand.fps},
        "sides": sides,
        "hand_frame_for_body_frame": _nullable(first * hand.fps),
        "body_frame_time": [round(k / body.fps, 6) for k in range(body.n_frames)],
        "hand_frame_time": _nullable(first, 6),
        "confidence": _nullable(confidence, 3),
        "low_confidence": low_confidence_stretches(confidence, body.fps) if warps else [],
        "warps": {},
        "options": opts.model_dump(exclude_none=True),
        "constraints": cons.model_dump(exclude_none=True),
        "timings_s": {k: round(v, 4) for k, v in timings.items()},
    }
    for key, w in warps.items():
        entry = {
            "capture_rotation_quat_xyzw": [round(float(v), 6) for v in w.capture_rotation.as_quat()],
            "pass1": {"cost": float(w.pass1.distance), "fps": w.pass1.fps, "path_length": int(len(w.pass1.path)),
                      "mean_cost": float(w.pass1.distance / len(w.pass1.path))},
            "pass2": {"cost": float(w.pass2.distance), "fps": w.pass2.fps, "path_length": int(len(w.pass2.path)),
                      "mean_cost": float(w.pass2.distance / len(w.pass2.path))},
        }
        if key != "both":
            entry["hand_frame_for_body_frame"] = _nullable(hand_times[key] * hand.fps)
            entry["confidence"] = _nullable(w.confidence, 3)
        doc["warps"][key] = entry
    doc["pass_costs"] = {"pass1": sum(w.pass1.distance for w in warps.values()),
                         "pass2": sum(w.pass2.distance for w in warps.values())}
    return doc


def splice_files(body_path, hand_path, constraints=None, options=None,
                 progress: Progress | None = None) -> SpliceResult:
    report = progress or (lambda stage, fraction: None)
    report("read", 0.0)
    opts = parse_options(options)
    started = time.perf_counter()
    parse_constraints(constraints)  # bad JSON is refused before any file is read
    check_files(body_path, hand_path, options)  # and what exceeds the limits before the rows are
    body, hand = read_clips([(body_path, opts.body_take, "body clip", opts.body_armature),
                             (hand_path, opts.hand_take, "hand clip", opts.hand_armature)])
    read_s = time.perf_counter() - started
    result = splice_motions(body.motion, hand.motion, constraints, opts, progress, (body.start_s, hand.start_s),
                            (body.timecode, hand.timecode))
    result.formats = {"body": body.format, "hand": hand.format}
    result.hand = hand.motion
    result.output_format = output_format(opts.output_format, body.format)
    result.timings = {"read": read_s, **result.timings}
    result.alignment["timings_s"] = {k: round(v, 4) for k, v in result.timings.items()}
    return result
