import time
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from handsplice.errors import BVHError
from handsplice.motion.bvh import (BVHWarning, format_bvh, parse_bvh, read_bvh, read_bvh_header,
                                   write_bvh)
from handsplice.motion.skeleton import Joint, Motion

from conftest import MOCAP  # noqa: E402  (the mocap_dir fixture lives there too)


def real_files():
    return sorted(MOCAP.glob("*.bvh")) if MOCAP.is_dir() else []


# Root with 6 channels ZXY, an arm joint with a position channel and XYZ order, an End Site.
SMALL = """HIERARCHY
ROOT Hips
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\tJOINT Arm
\t{
\t\tOFFSET 1.5e+01 -2 0.5
\t\tCHANNELS 4 Yposition Xrotation Yrotation Zrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0 -1E-1 3
\t\t}
\t}
\tJOINT Leg
\t{
\t\tOFFSET -1 0 0
\t\tCHANNELS 1 Yrotation
\t}
}
MOTION
Frames: 2
Frame Time: 0.0333333
1 2 3 4 5 6 7 8 9 10 11
-1.5e-05 .5 -0 1 2 3 4 5 6 7 -11
"""
SMALL_ROW0 = [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11]


def err(text: str) -> BVHError:
    with pytest.raises(BVHError) as e:
        parse_bvh(text, source="clip.bvh")
    assert e.value.source == "clip.bvh"
    return e.value


def with_rows(rows: str, frames: int = 2) -> str:
    head = SMALL.split("MOTION")[0]
    return f"{head}MOTION\nFrames: {frames}\nFrame Time: 0.0333333\n{rows}"


def test_small_file_hierarchy_and_values():
    m = parse_bvh(SMALL)
    assert [j.name for j in m.joints] == ["Hips", "Arm", "Leg"]
    assert [j.parent for j in m.joints] == [-1, 0, 0]
    assert [j.first_channel for j in m.joints] == [0, 6, 10]
    assert m.joints[0].rotation_order == "ZXY" and m.joints[1].rotation_order == "XYZ"
    assert m.joints[1].channels[0] == "Yposition"
    np.testing.assert_allclose(m.joints[1].offset, [15, -2, 0.5])
    np.testing.assert_allclose(m.joints[1].end_site, [0, -0.1, 3])
    assert m.joints[0].end_site is None
    assert m.data.shape == (2, 11) and m.data.dtype == np.float64
    np.testing.assert_array_equal(m.data[0], SMALL_ROW0)
    assert m.data[1, 0] == -1.5e-05 and m.data[1, 1] == 0.5
    assert m.frame_time == pytest.approx(0.0333333)


@pytest.mark.parametrize("variant", [
    lambda s: s.replace("\n", "\r\n"),
    lambda s: s.replace("\t", "  "),
    lambda s: s.rstrip("\n"),
    lambda s: s + "\n\n",
    lambda s: s.replace("Frames: 2", "Frames:\t2").replace("Frame Time: ", "Frame Time:\t"),
    lambda s: s.replace("Frames: 2", "Frames:2").replace("Frame Time: ", "Frame Time:   "),
    lambda s: s.replace("Arm\n\t{", "Arm {"),
], ids=["crlf", "spaces", "no-final-newline", "trailing-blank", "tabs-after-colon", "no-space", "brace-same-line"])
def test_format_variants_parse_the_same(variant):
    m = parse_bvh(variant(SMALL))
    ref = parse_bvh(SMALL)
    assert [j.name for j in m.joints] == [j.name for j in ref.joints]
    np.testing.assert_array_equal(m.data, ref.data)
    assert m.frame_time == ref.frame_time


def test_row_with_wrong_count_names_line_and_counts():
    e = err(with_rows("1 2 3 4 5 6 7 8 9 10 11\n1 2 3 4 5 6 7 8 9 10 11 12\n", frames=2))
    assert e.line == 25 and "expected 11" in e.message and "found 12" in e.message
    e = err(with_rows("1 2 3\n1 2 3 4 5 6 7 8 9 10 11\n"))
    assert e.line == 24 and "found 3" in e.message


def test_partial_last_row_is_truncation():
    e = err(with_rows("1 2 3 4 5 6 7 8 9 10 11\n1 2 3 4 5"))
    assert e.line == 25 and "incomplete" in e.message


def test_fewer_rows_than_declared():
    e = err(with_rows("1 2 3 4 5 6 7 8 9 10 11\n", frames=3))
    assert "declares 3" in e.message and "has 1" in e.message


@pytest.mark.parametrize("token", ["nan", "inf", "-inf", "NaN"])
def test_non_finite_value_names_line(token):
    e = err(with_rows(f"1 2 3 4 5 6 7 8 9 10 11\n1 2 3 4 5 {token} 7 8 9 10 11\n"))
    assert e.line == 25 and "not finite" in e.message


@pytest.mark.parametrize("token", ["abc", "1,5", "1.2.3", "0x10"])
def test_non_numeric_value_names_line(token):
    e = err(with_rows(f"1 2 3 {token} 5 6 7 8 9 10 11\n1 2 3 4 5 6 7 8 9 10 11\n"))
    assert e.line == 24 and "non-numeric" in e.message and token in e.message


def test_extra_rows_warn_and_are_kept():
    text = with_rows("1 2 3 4 5 6 7 8 9 10 11\n" * 3, frames=2)
    with pytest.warns(BVHWarning, match="declares 2"):
        m = parse_bvh(text)
    assert m.n_frames == 3


def test_truncated_hierarchy():
    e = err(SMALL[:SMALL.index("\tJOINT Leg")])
    assert "end of file" in e.message
    e = err(SMALL.replace("\t}\n}\nMOTION", "\t}\nMOTION"))  # root brace never closed
    assert e.line is not None and "MOTION" in e.message


def test_unknown_keyword_names_it_and_its_line():
    e = err(SMALL.replace("\t\tEnd Site", "\t\tWEIGHT 3\n\t\tEnd Site"))
    assert e.line == 10 and "'WEIGHT'" in e.message


def test_unknown_channel_and_bad_count():
    assert "'Xrot'" in err(SMALL.replace("CHANNELS 1 Yrotation", "CHANNELS 1 Xrot")).message
    e = err(SMALL.replace("CHANNELS 1 Yrotation", "CHANNELS 2 Yrotation"))
    assert e.line == 18 and "declares 2 channels" in e.message


def test_missing_frames_or_frame_time():
    assert "Frames" in err(SMALL.replace("Frames: 2\n", "")).message
    assert "Frame Time" in err(SMALL.replace("Frame Time: 0.0333333\n", "")).message
    assert "Frame Time" in err(SMALL.split("Frame Time")[0]).message
    assert "Frame Time" in err(SMALL.replace("0.0333333", "0")).message


def test_missing_hierarchy_or_offset():
    assert "HIERARCHY" in err(SMALL.replace("HIERARCHY", "HIERARCHI")).message
    assert "OFFSET" in err(SMALL.replace("\t\tOFFSET -1 0 0\n", "")).message
    assert err(SMALL.replace("OFFSET -1 0 0", "OFFSET -1 zero 0")).line == 17


def test_round_trip_small_and_output_format(tmp_path):
    m = parse_bvh(SMALL.replace("\n", "\r\n"))
    path = tmp_path / "out.bvh"
    write_bvh(m, path)
    raw = path.read_bytes()
    assert b"\r" not in raw and b"\n\tJOINT Arm\n\t{\n\t\tOFFSET 15 -2 0.5\n" in raw
    assert b"CHANNELS 4 Yposition Xrotation Yrotation Zrotation\n" in raw
    m2 = read_bvh(path)
    assert m2.name == "out"
    assert_same(m, m2)


def test_non_depth_first_joint_list_writes_valid_file():
    """A joint appended at the end (e.g. a grafted finger) under an early parent."""
    m = parse_bvh(SMALL)
    j = Joint("Finger", 1, np.array([0.0, -1, 0]), ["Zrotation"], None, m.n_channels)
    data = np.hstack([m.data, [[42.0], [43.0]]])
    m = Motion(m.joints + [j], m.frame_time, data)
    m2 = parse_bvh(format_bvh(m))
    assert [x.name for x in m2.joints] == ["Hips", "Arm", "Finger", "Leg"]
    assert m2.joints[2].parent == 1
    for name in ("Arm", "Finger", "Leg"):
        a, b = m.joints[m.joint_index(name)], m2.joints[m2.joint_index(name)]
        np.testing.assert_array_equal(m.data[:, m.joint_columns(m.joint_index(name))],
                                      m2.data[:, m2.joint_columns(m2.joint_index(name))])
        assert a.channels == b.channels


def test_header_only_read_ignores_rows(tmp_path):
    path = tmp_path / "h.bvh"
    path.write_text(with_rows("garbage that is never read\n" * 10, frames=7))
    h = read_bvh_header(path)
    assert (h.n_frames, h.n_channels, h.frame_time) == (7, 11, pytest.approx(0.0333333))
    assert [j.name for j in h.joints] == ["Hips", "Arm", "Leg"]
    with pytest.raises(BVHError):
        read_bvh(path)


def test_read_errors_name_the_file_and_line(tmp_path):
    path = tmp_path / "bad.bvh"
    path.write_text(with_rows("1 2 3 4 5 6 7 8 9 10 11\n1 2 x 4 5 6 7 8 9 10 11\n"))
    with pytest.raises(BVHError) as e:
        read_bvh(path)
    assert str(e.value).startswith(f"{path}:25:")
    assert e.value.code == "bvh_invalid"


def assert_same(a: Motion, b: Motion, atol: float = 1e-6):
    assert [(j.name, j.parent, j.channels, j.first_channel) for j in a.joints] == \
        [(j.name, j.parent, j.channels, j.first_channel) for j in b.joints]
    for ja, jb in zip(a.joints, b.joints):
        np.testing.assert_allclose(ja.offset, jb.offset, atol=atol, rtol=0)
        assert (ja.end_site is None) == (jb.end_site is None)
        if ja.end_site is not None:
            np.testing.assert_allclose(ja.end_site, jb.end_site, atol=atol, rtol=0)
    assert a.frame_time == pytest.approx(b.frame_time, abs=1e-12)
    assert a.data.shape == b.data.shape
    np.testing.assert_allclose(a.data, b.data, atol=atol, rtol=0)


CHANNEL_SETS = st.lists(st.sampled_from(["Xrotation", "Yrotation", "Zrotation", "Xposition", "Yposition",
                                         "Zposition"]), unique=True, max_size=6)


@st.composite
def motions(draw):
    n = draw(st.integers(1, 6))
    joints, first = [], 0
    for i in range(n):
        parent = -1 if i == 0 else draw(st.integers(0, i - 1))
        chans = draw(CHANNEL_SETS) if i else draw(CHANNEL_SETS.filter(len))
        offset = np.array(draw(st.lists(st.floats(-1e3, 1e3), min_size=3, max_size=3)))
        end = draw(st.none() | st.just(np.array([0.0, 1.0, -2.5])))
        joints.append(Joint(f"j{i}", parent, offset, chans, end, first))
        first += len(chans)
    frames = draw(st.integers(1, 4))
    values = draw(st.lists(st.floats(-2000, 2000), min_size=frames * first, max_size=frames * first))
    m = Motion(joints, draw(st.floats(1e-3, 0.1)), np.array(values).reshape(frames, first))
    # Depth-first order is what a file can hold; parse once to get it.
    return parse_bvh(format_bvh(m))


@settings(max_examples=60, deadline=None)
@given(motions())
def test_round_trip_property(m):
    assert_same(m, parse_bvh(format_bvh(m)))


@pytest.mark.parametrize("path", real_files(), ids=lambda p: p.name)
def test_real_files_parse_and_round_trip(path):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        m = read_bvh(path)
    leap = path.name.startswith("hand_leap_")
    assert [w.category for w in caught] == ([BVHWarning] if leap else [])
    h = read_bvh_header(path)
    assert m.n_frames == h.n_frames + (1 if leap else 0)
    assert m.n_channels == h.n_channels == sum(len(j.channels) for j in m.joints)
    assert np.isfinite(m.data).all()
    assert_same(m, parse_bvh(format_bvh(m)))


def test_real_file_facts(mocap_dir):
    cmu = read_bvh(mocap_dir / "body_cmu_13_26_direct_traffic_wave.bvh")  # CRLF
    assert (cmu.n_frames, len(cmu.joints), cmu.n_channels) == (3029, 31, 96)
    assert cmu.joints[cmu.joint_index("LeftHand")].rotation_order == "ZYX"
    bandai = read_bvh(mocap_dir / "body_bandai_dataset-1_dance-short_normal_001.bvh")
    assert (bandai.n_frames, len(bandai.joints)) == (1901, 22)
    assert all(len(j.channels) == 6 for j in bandai.joints)
    manip = read_bvh(mocap_dir / "hand_manipnet_mug1_leftHand.bvh")
    assert manip.joints[0].name == "WRIST" and manip.fps == pytest.approx(120, rel=1e-6)


# ---------------------------------------------------------------- odd but legal input


def test_utf8_bom_is_accepted(tmp_path):
    path = tmp_path / "bom.bvh"
    path.write_bytes(b"\xef\xbb\xbf" + SMALL.replace("\n", "\r\n").encode())
    m = read_bvh(path)
    assert [j.name for j in m.joints] == ["Hips", "Arm", "Leg"] and m.data[0].tolist() == SMALL_ROW0
    assert read_bvh_header(path).n_frames == 2
    assert parse_bvh("\ufeff" + SMALL).data.shape == (2, 11)


def chain(n: int, frames: int = 2, fanout: bool = False) -> Motion:
    """A root and n - 1 joints, each the child of the one before (or, fanout, all of the root)."""
    joints = [Joint("root", -1, np.zeros(3), ["Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation",
                                               "Yrotation"], None, 0)]
    for k in range(1, n):
        joints.append(Joint(f"j{k}", 0 if fanout else k - 1, np.array([0.0, 1.0, 0.0]),
                            ["Zrotation", "Xrotation", "Yrotation"], np.array([0.0, 0.5, 0.0]) if k == n - 1 else None,
                            6 + 3 * (k - 1)))
    data = np.arange(frames * (3 * n + 3), dtype=float).reshape(frames, -1) % 90
    return Motion(joints, 0.03125, data)


def test_a_hierarchy_10000_joints_deep_reads_and_writes(tmp_path):
    """No recursion in the reader or the writer; the file stays small (indentation is capped)."""
    m = chain(10_000)
    started = time.perf_counter()
    write_bvh(m, tmp_path / "deep.bvh")
    back = read_bvh(tmp_path / "deep.bvh")
    assert time.perf_counter() - started < 5  # was a RecursionError
    assert [j.parent for j in back.joints] == list(range(-1, 9_999))
    assert_same(m, back)
    assert (tmp_path / "deep.bvh").stat().st_size < 5_000_000  # 250 MB with a tab per level


def test_a_header_of_8000_joints_reads_in_linear_time(tmp_path):
    """Duplicate names and channel offsets are checked with a set and a running count (this took
    ~10 s when they were scans of the joints so far)."""
    path = tmp_path / "wide.bvh"
    write_bvh(chain(8_000, fanout=True), path)
    started = time.perf_counter()
    header = read_bvh_header(path)
    assert time.perf_counter() - started < 3
    assert len(header.joints) == 8_000 and header.n_channels == 6 + 3 * 7_999
    assert header.joints[-1].first_channel == 6 + 3 * 7_998
    text = path.read_text().replace("JOINT j7999", "JOINT j12", 1)
    with pytest.raises(BVHError, match="duplicate joint name 'j12'"):
        parse_bvh(text)


@st.composite
def header_shapes(draw):
    """Random trees: chains, bushes and everything between, with random channel sets."""
    n = draw(st.integers(1, 60))
    chain_bias = draw(st.floats(0, 1))
    joints, first = [], 0
    for i in range(n):
        if i == 0:
            parent = -1
        elif draw(st.floats(0, 1)) < chain_bias:
            parent = i - 1
        else:
            parent = draw(st.integers(0, i - 1))
        chans = draw(CHANNEL_SETS) if i else draw(CHANNEL_SETS.filter(len))
        joints.append(Joint(f"j{i}", parent, np.array([0.0, 1.0, 0.0]), chans, None, first))
        first += len(chans)
    frames = draw(st.integers(0, 3))
    extra = draw(st.integers(0, 2))
    return Motion(joints, 1 / 60, np.full((frames + extra, first), 1.5)), frames


@settings(max_examples=80, deadline=None)
@given(header_shapes(), st.booleans(), st.booleans())
def test_random_header_shapes_read_back_and_summarize_alike(tmp_path_factory, shape, bom, crlf):
    """Any tree of joints with any channel sets: the file written reads back the same, and the
    submission check's summary (frames, joints, depth) agrees with the reader."""
    from handsplice.limits import summarize
    from handsplice.motion.skeleton import joint_depths

    m, declared = shape
    text = format_bvh(m).replace(f"Frames: {m.n_frames}", f"Frames: {declared}")
    if crlf:
        text = text.replace("\n", "\r\n")
    path = tmp_path_factory.mktemp("shape") / "clip.bvh"
    path.write_bytes((b"\xef\xbb\xbf" if bom else b"") + text.encode())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", BVHWarning)
        back = read_bvh(path)
    summary = summarize(path)
    assert summary.frames == back.n_frames == m.n_frames  # rows, also when `Frames:` says fewer
    assert summary.joints == len(back.joints) == len(m.joints)
    assert summary.depth == max(joint_depths([j.parent for j in m.joints])) + 1
    assert summary.channels == back.n_channels == m.n_channels
    assert sorted(j.name for j in back.joints) == sorted(j.name for j in m.joints)
