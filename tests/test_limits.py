"""Resource limits: the work estimate from the headers and the refusals, before any row is read."""

from __future__ import annotations

import subprocess
import sys
import time
import warnings
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from handsplice.errors import BVHError, HandspliceError, LimitExceeded
from handsplice.limits import (ENV, ClipSummary, Limits, _sakoe_chiba_cells, check, check_clips, check_files,
                               estimate, summarize)
from handsplice.motion.bvh import read_bvh

from conftest import MOCAP

REPO = Path(__file__).resolve().parents[1]


def chain_bvh(frames: int, frame_time: float, rows: int | None = None, joints: int = 3) -> str:
    """A chain of `joints` joints (root with 6 channels, the rest 3), `rows` data rows."""
    head = ["HIERARCHY", "ROOT j0", "{", "OFFSET 0 0 0", "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation"]
    for k in range(1, joints):
        head += [f"JOINT j{k}", "{", "OFFSET 0 1 0", "CHANNELS 3 Zrotation Xrotation Yrotation"]
    head += ["}"] * joints
    n_values = 6 + 3 * (joints - 1)
    rows = frames if rows is None else rows
    body = "".join(" ".join(["0"] * n_values) + "\n" for _ in range(rows))
    return "\n".join(head) + f"\nMOTION\nFrames: {frames}\nFrame Time: {frame_time}\n" + body


def write(tmp_path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_from_env_reads_every_variable():
    env = {ENV["max_duration_s"]: "12.5", ENV["max_frames"]: "100", ENV["max_joints"]: "7",
           ENV["max_depth"]: "3", ENV["max_header_bytes"]: "1e4", ENV["max_band_cells"]: "1000",
           ENV["max_memory_mb"]: "64"}
    assert Limits.from_env(env) == Limits(12.5, 100, 7, 3, 10_000, 1000, 64.0)
    assert Limits.from_env({}) == Limits()
    for bad in ("0", "-1", "lots", "inf", "nan"):
        with pytest.raises(ValueError, match="HANDSPLICE_MAX_FRAMES"):
            Limits.from_env({"HANDSPLICE_MAX_FRAMES": bad})


def real_bvh():
    return sorted(MOCAP.glob("*.bvh")) if MOCAP.is_dir() else []


@pytest.mark.parametrize("path", real_bvh(), ids=lambda p: p.name)
def test_summary_agrees_with_the_reader_on_real_files(path):
    """One rule for a clip's length: the submission check (summarize) and the worker (read_bvh)
    give the same frame count, also on the Leap files that have one row more than `Frames:`."""
    summary = summarize(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        motion = read_bvh(path)
    assert summary.frames == motion.n_frames
    assert summary.frame_time == motion.frame_time
    assert summary.joints == len(motion.joints)
    assert summary.channels == motion.n_channels
    assert summary.file_bytes == path.stat().st_size


def test_leap_files_keep_the_extra_row(mocap_dir):
    path = mocap_dir / "hand_leap_jaanga_gesture-typing.bvh"
    assert "Frames: 317" in path.read_text()
    assert summarize(path).frames == 318
    with pytest.warns(UserWarning, match="declares 317 frames but the file has 318"):
        assert read_bvh(path).n_frames == 318


def test_row_count_ignores_blank_lines_and_counts_an_unterminated_last_row(tmp_path):
    text = chain_bvh(3, 0.01, rows=0) + "\n0 0 0 0 0 0 0 0 0 0 0 0\n  \r\n\n0 0 0 0 0 0 0 0 0 0 0 0\r\n0 0 0 0 0 0 0 0 0 0 0 0"
    path = write(tmp_path, "a.bvh", text)
    assert summarize(path).frames == 3 == read_bvh(path).n_frames


@settings(max_examples=60, deadline=None)
@given(lines=st.lists(st.sampled_from(["0 1 2", "", " ", "\t\r", "7", "  5  "]), max_size=40),
       chunk=st.integers(1, 9), final_newline=st.booleans())
def test_row_count_matches_the_non_blank_lines_at_any_chunk_size(lines, chunk, final_newline):
    import io

    from handsplice.motion.bvh import count_rows

    data = "\n".join(lines) + ("\n" if final_newline else "")
    expected = sum(1 for line in data.split("\n") if line.strip())
    assert count_rows(io.BytesIO(data.encode()), chunk_bytes=chunk) == expected


def test_truncated_file_is_refused_by_summary_and_reader_alike(tmp_path):
    path = write(tmp_path, "t.bvh", chain_bvh(10, 0.01, rows=9))
    with pytest.raises(BVHError, match="declares 10 frames but the file has 9"):
        summarize(path)
    with pytest.raises(BVHError, match="declares 10 frames but the file has 9"):
        read_bvh(path)


def test_an_hour_per_frame_is_refused_at_once(tmp_path):
    """`Frame Time: 3600` on a 20-frame file: 19 hours, a 2-million-row pass-1 grid."""
    body = write(tmp_path, "body.bvh", chain_bvh(20, 3600))
    hand = write(tmp_path, "hand.bvh", chain_bvh(20, 0.01))
    started = time.perf_counter()
    with pytest.raises(LimitExceeded) as e:
        check_files(body, hand)
    assert time.perf_counter() - started < 1.0  # ~1 ms
    assert e.value.code == "limit_exceeded" and e.value.limit == "max_duration_s"
    assert "HANDSPLICE_MAX_DURATION_S" in str(e.value) and "body clip" in str(e.value)
    # the estimate itself is arithmetic, whatever it says
    work = estimate(summarize(body), summarize(hand))
    assert work.pass1_grid[0] == 19 * 3600 * 30 + 1 and work.memory_mb > 1000  # from a 2 KB file


@pytest.mark.parametrize("limit, value, env", [
    ("max_duration_s", 0.05, "HANDSPLICE_MAX_DURATION_S"),
    ("max_frames", 10, "HANDSPLICE_MAX_FRAMES"),
    ("max_joints", 2, "HANDSPLICE_MAX_JOINTS"),
    ("max_depth", 2, "HANDSPLICE_MAX_DEPTH"),
    ("max_header_bytes", 100, "HANDSPLICE_MAX_HEADER_BYTES"),
    ("max_band_cells", 100, "HANDSPLICE_MAX_BAND_CELLS"),
    ("max_memory_mb", 10, "HANDSPLICE_MAX_MEMORY_MB"),
])
def test_each_limit_refuses_with_its_name_value_and_variable(tmp_path, limit, value, env):
    body = write(tmp_path, "body.bvh", chain_bvh(20, 0.01))
    hand = write(tmp_path, "hand.bvh", chain_bvh(20, 0.01))
    limits = Limits(**{limit: value})
    with pytest.raises(LimitExceeded) as e:
        check_files(body, hand, limits=limits)
    assert e.value.limit == limit and e.value.env == env and e.value.maximum == value
    assert env in str(e.value) and "\n" not in str(e.value)
    check_files(body, hand, limits=Limits())  # the defaults pass it


def test_joints_past_the_limit_are_never_parsed(tmp_path):
    """A header over max_joints is refused when the limit is passed, before the rest is read: a
    syntax error further down (standing in for the next 100,000 joints) is never reached."""
    text = chain_bvh(20, 0.01, joints=8).replace("JOINT j7", "JOINT j7\nbanana")
    path = write(tmp_path, "wide.bvh", text)
    with pytest.raises(BVHError, match="banana"):
        summarize(path)
    with pytest.raises(LimitExceeded) as e:
        summarize(path, Limits(max_joints=5))
    assert e.value.limit == "max_joints" and e.value.value == 6 and "more than 5 joints" in str(e.value)


def test_header_without_motion_is_bounded_work(tmp_path):
    """A 40 MB file of hierarchy tokens and no MOTION: summarize reads max_header_bytes, no more."""
    path = tmp_path / "long.bvh"
    with open(path, "w") as f:
        f.write("HIERARCHY\nROOT a\n{\n")
        line = "\tOFFSET 0 0 0\n" * 10_000
        for _ in range((40 << 20) // len(line)):
            f.write(line)
    started = time.perf_counter()
    with pytest.raises(LimitExceeded) as e:
        summarize(path)
    assert time.perf_counter() - started < 2.0  # ~0.25 s; generous for a loaded machine
    assert e.value.limit == "max_header_bytes" and "HANDSPLICE_MAX_HEADER_BYTES" in str(e.value)


def test_garbage_says_what_is_wrong_rather_than_too_long(tmp_path):
    path = tmp_path / "noise.bvh"
    path.write_bytes(b"HIERARCHY\nROOT a\n{\nbanana\n" + b"x" * (20 << 20))
    with pytest.raises(BVHError, match="unknown keyword 'banana'") as e:
        summarize(path)
    assert not isinstance(e.value, LimitExceeded)


def test_defaults_pass_a_twenty_minute_take_at_120_fps():
    """A 20-minute body and hand at 120 fps (bench/RESULTS.md: ~0.7 GB measured) passes."""
    body = ClipSummary(frames=144_000, frame_time=1 / 120, joints=31, depth=10, header_bytes=4_000,
                       channels=96, file_bytes=110 << 20)
    hand = ClipSummary(frames=144_000, frame_time=1 / 120, joints=17, depth=5, header_bytes=2_000,
                       channels=54, file_bytes=80 << 20)
    check_clips(body, hand)
    work = estimate(body, hand)
    check(work)
    assert 400 < work.memory_mb < 2000
    hour = ClipSummary(frames=432_000, frame_time=1 / 120, joints=31, depth=10, header_bytes=4_000,
                       channels=96, file_bytes=330 << 20)
    check(estimate(hour, hour))  # 60 minutes: ~1.7 GB measured


def test_memory_grows_with_frames_times_joints():
    small = ClipSummary(frames=20_000, frame_time=1 / 120, joints=31, depth=10, header_bytes=4_000, channels=96)
    wide = ClipSummary(frames=20_000, frame_time=1 / 120, joints=5_000, depth=10, header_bytes=400_000,
                       channels=15_000)
    assert estimate(wide, small).memory_bytes > estimate(small, small).memory_bytes + 20_000 * 5_000 * 100
    with pytest.raises(LimitExceeded, match="HANDSPLICE_MAX_MEMORY_MB"):
        check(estimate(wide, small))


def test_options_change_the_estimate_and_bad_options_are_typed():
    clip = ClipSummary(frames=12_000, frame_time=1 / 120, joints=31, depth=10, header_bytes=4_000, channels=96)
    default = estimate(clip, clip)
    wide = estimate(clip, clip, {"band_pass2": 500})
    assert wide.pass2_band_cells > 10 * default.pass2_band_cells
    assert estimate(clip, clip, {"side": "left"}).memory_bytes < default.memory_bytes
    with pytest.raises(HandspliceError):
        estimate(clip, clip, {"band_pass2": -3})


@settings(max_examples=80, deadline=None)
@given(n=st.integers(2, 400), m=st.integers(2, 400), fraction=st.floats(0.01, 1.0))
def test_band_cell_count_matches_the_real_band(n, m, fraction):
    """The closed form stays within a few percent (and a row) of the band the aligner builds."""
    import math

    from handsplice.align.band import sakoe_chiba

    radius = max(math.ceil(fraction * max(n, m)), abs(n - m) + 2, 3)
    lo, hi = sakoe_chiba(n, m, radius)
    real = int((hi - lo).sum())
    assert abs(_sakoe_chiba_cells(n, m, radius) - real) <= 0.05 * real + 2 * n


def test_cli_refuses_an_hour_per_frame_with_exit_2_and_one_line(tmp_path):
    body = write(tmp_path, "body.bvh", chain_bvh(20, 3600))
    hand = write(tmp_path, "hand.bvh", chain_bvh(20, 0.01))
    proc = subprocess.run([sys.executable, "-m", "handsplice.cli", "splice", str(body), str(hand), "-o",
                           str(tmp_path / "out.bvh")], capture_output=True, text=True, cwd=REPO, timeout=60)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "HANDSPLICE_MAX_DURATION_S" in lines[0], proc.stderr
    assert not (tmp_path / "out.bvh").exists()
