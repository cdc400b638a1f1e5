"""FBX and USD in and out: detection by content, takes, round trips within the writers' stated
precision, mixed pairs through the CLI, timecode. FBX files are made here by Blender from the
shared BVH clips (one Blender process per session for all of them) and read back in one more;
the shared quaternius FBX (nine takes, written by another tool) is read as it is."""

from __future__ import annotations

import json
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from handsplice.errors import BVHError, FormatError, TakeError
from handsplice.motion import Motion
from handsplice.motion.bvh import read_bvh
from handsplice.motion.formats import Take, check_header, choose_take, detect, read_clip, read_clips, write_motion
from handsplice.motion.kinematics import local_rotations, local_translations
from handsplice.motion.roles import find_arm

REPO = Path(__file__).resolve().parents[1]
QUATERNIUS = "body_quaternius_animated_human_2017.fbx"
# The writers' precision (stated in the README): both formats store float32, rounded once.
USD_ROT_DEG, FBX_ROT_DEG = 1e-4, 1e-4  # every rotation (and, written here, every Euler channel)
REL32 = 2.0 ** -22  # two float32 ulps, relative (rest offsets)

needs_bpy = pytest.mark.skipif(
    __import__("importlib.util").util.find_spec("bpy") is None,
    reason="bpy (the fbx extra) is not installed: pip install -e '.[fbx]'")


def clip(mocap: Path, name: str, frames: int | None = None) -> Motion:
    m = read_bvh(mocap / name)
    return m if frames is None else Motion(m.joints, m.frame_time, m.data[:frames].copy(), m.name)


def float32_tolerance(values: np.ndarray) -> np.ndarray:
    """The writers' translation precision: 1e-5 units, or half a float32 ulp of the value where
    float32 cannot hold 1e-5 (beyond 128 units)."""
    return np.maximum(1e-5, np.spacing(np.abs(values).astype(np.float32)).astype(np.float64) / 2)


def assert_same_channels(a: Motion, b: Motion) -> None:
    """Channel for channel: every Euler channel within 1e-4 degree (the same triple, not an
    equivalent one) and every position channel within float32_tolerance."""
    assert [j.channels for j in b.joints] == [j.channels for j in a.joints] and b.n_frames == a.n_frames
    rot = np.array([c.endswith("rotation") for j in a.joints for c in j.channels])
    err = np.abs(b.data - a.data)
    worst = np.unravel_index(np.argmax(np.where(rot, err, 0)), err.shape)
    assert err[:, rot].max(initial=0) <= 1e-4, f"channel {worst[1]} frame {worst[0]}: {a.data[worst]}, {b.data[worst]}"
    assert (err[:, ~rot] <= float32_tolerance(a.data[:, ~rot])).all(), err[:, ~rot].max()


def assert_same_motion(a: Motion, b: Motion, rot_deg: float, joints=None) -> None:
    """Same skeleton, rate and frame count; every (chosen) joint's rotation within rot_deg and
    translation within float32_tolerance."""
    assert [j.name for j in b.joints] == [j.name for j in a.joints]
    assert [j.channels for j in b.joints] == [j.channels for j in a.joints]
    assert b.n_frames == a.n_frames
    assert abs(b.frame_time - a.frame_time) < 1e-9 * a.frame_time + 1e-12
    joints = range(len(a.joints)) if joints is None else joints
    ra, rb = local_rotations(a), local_rotations(b)
    ta, tb = local_translations(a), local_translations(b)
    for k in joints:
        angle = np.degrees((Rotation.from_quat(ra[:, k]).inv() * Rotation.from_quat(rb[:, k])).magnitude())
        assert angle.max() <= rot_deg, f"{a.joints[k].name}: rotation off by {angle.max():.3g} deg"
        tol = float32_tolerance(ta[:, k])
        err = np.abs(ta[:, k] - tb[:, k])
        assert (err <= tol).all(), f"{a.joints[k].name}: translation off by {err.max():.3g}"
    np.testing.assert_allclose([j.offset for j in b.joints], [j.offset for j in a.joints], rtol=REL32, atol=1e-5)


# ---------------------------------------------------------------- fixtures


@pytest.fixture(scope="session")
def sources(mocap_dir):
    """Short real clips: a CMU body (coarse fingers, 3-channel joints), a Bandai body without
    fingers (6 channels everywhere), a ManipNet hand-only rig and a Leap hand with a forearm."""
    return {"cmu": clip(mocap_dir, "body_cmu_13_26_direct_traffic_wave.bvh", 600),
            "bandai": clip(mocap_dir, "body_bandai_dataset-2_wave-right-hand_normal_001.bvh"),
            "manipnet": clip(mocap_dir, "hand_manipnet_mug1_rightHand.bvh", 1200),
            "leap": clip(mocap_dir, "hand_leap_jaanga_thumbelina.bvh")}


@pytest.fixture(scope="session")
def fbx_files(sources, tmp_path_factory):
    """Each source written as FBX by Blender, in one process; the Bandai body with a start timecode."""
    from handsplice.motion.fbx import write_fbx_many

    if __import__("importlib.util").util.find_spec("bpy") is None:
        pytest.skip("bpy (the fbx extra) is not installed")
    root = tmp_path_factory.mktemp("fbx")
    paths = {k: root / f"{k}.fbx" for k in sources}
    starts = {"bandai": 10.0, "manipnet": 3.5}
    write_fbx_many([(m, paths[k], None, starts.get(k)) for k, m in sources.items()])
    return paths


@pytest.fixture(scope="session")
def fbx_read(fbx_files, mocap_dir):
    """Every FBX above read back, plus the quaternius Idle take, in one Blender process."""
    requests = [(p, None, k) for k, p in fbx_files.items()] + [(mocap_dir / QUATERNIUS, "idle", "quaternius")]
    clips = read_clips(requests)
    return dict(zip(list(fbx_files) + ["quaternius"], clips))


# ---------------------------------------------------------------- detection


def test_formats_are_told_apart_by_content_not_name(sources, tmp_path, mocap_dir):
    m = sources["bandai"]
    for suffix, kind in ((".usda", "usda"), (".usd", "usd"), (".usdz", "usdz")):
        write_motion(m, tmp_path / f"c{suffix}")
        renamed = tmp_path / f"c{suffix}.bvh"
        renamed.write_bytes((tmp_path / f"c{suffix}").read_bytes())
        assert detect(renamed) == kind
    assert detect(mocap_dir / QUATERNIUS) == "fbx"
    fbx_named_bvh = tmp_path / "really_fbx.bvh"
    fbx_named_bvh.write_bytes((mocap_dir / QUATERNIUS).read_bytes())
    assert detect(fbx_named_bvh) == "fbx"
    bvh_named_fbx = tmp_path / "really_bvh.fbx"
    bvh_named_fbx.write_bytes((mocap_dir / "hand_leap_jaanga_thumbelina.bvh").read_bytes())
    assert detect(bvh_named_fbx) == "bvh"


def test_ascii_fbx_and_foreign_zip_are_refused_with_a_reason(tmp_path):
    ascii_fbx = tmp_path / "a.fbx"
    ascii_fbx.write_text("; FBX 7.4.0 project file\nFBXHeaderExtension:  {\n}\n")
    with pytest.raises(FormatError) as e:
        detect(ascii_fbx)
    assert e.value.code == "format_unsupported" and "binary" in str(e.value)
    z = tmp_path / "x.usdz"
    with zipfile.ZipFile(z, "w") as f:
        f.writestr("readme.txt", "hello")
    with pytest.raises(FormatError) as e:
        check_header(z)
    assert e.value.code == "format_unknown"


def test_junk_is_still_reported_by_the_bvh_parser(tmp_path):
    junk = tmp_path / "junk.fbx"
    junk.write_bytes(b"\x00\x01garbage" * 100)
    with pytest.raises(BVHError):
        check_header(junk)


def test_truncated_binary_fbx_is_a_format_error(mocap_dir, tmp_path):
    cut = tmp_path / "cut.fbx"
    cut.write_bytes((mocap_dir / QUATERNIUS).read_bytes()[:5000])
    with pytest.raises(FormatError):
        check_header(cut, "idle")


# ---------------------------------------------------------------- takes


def test_take_choice_exact_then_unique_case_insensitive_suffix():
    takes = [Take(n, 0, 1) for n in ("Arm|Idle", "Arm|Walk", "Arm|Walk_Fast", "Idle2")]
    assert choose_take(takes, "Arm|Walk", "x").name == "Arm|Walk"
    assert choose_take(takes, "walk_fast", "x").name == "Arm|Walk_Fast"
    assert choose_take(takes, "IDLE", "x").name == "Arm|Idle"
    with pytest.raises(TakeError) as e:
        choose_take(takes, "2x", "body clip")
    assert e.value.code == "take_not_found" and "'Arm|Walk'" in str(e.value)
    with pytest.raises(TakeError) as e:
        choose_take([Take("A|Run", 0, 1), Take("B|Run", 0, 1)], "run", "x")
    assert e.value.code == "take_ambiguous"
    with pytest.raises(TakeError) as e:
        choose_take(takes, None, "body clip")
    assert e.value.code == "take_required" and all(repr(t.name) in str(e.value) for t in takes)
    assert choose_take([Take("only", 0, 1)], None, "x").name == "only"
    assert choose_take([], None, "x") is None


def test_quaternius_header_lists_nine_takes_and_measures_the_chosen_one(mocap_dir):
    path = mocap_dir / QUATERNIUS
    with pytest.raises(TakeError) as e:
        check_header(path)
    assert e.value.code == "take_required" and "Human Armature|Idle" in str(e.value)
    h = check_header(path, "idle")
    assert len(h.takes) == 9 and h.take.name == "Human Armature|Idle"
    assert h.format == "fbx" and abs(1 / h.frame_time - 24) < 1e-9 and h.n_frames == 241
    assert len(h.joints) >= 40 and h.depth >= 10
    names = [j.name for j in h.joints]
    sk = h.skeleton()
    for side in ("left", "right"):
        arm = find_arm(sk, side)
        assert names[arm.hand].lower().startswith(side) and arm.fingers


# ---------------------------------------------------------------- round trips


def test_bvh_usd_bvh_round_trip_within_float32(sources, tmp_path):
    for name in ("cmu", "bandai", "manipnet"):
        m = sources[name]
        for suffix in (".usda", ".usdc", ".usdz"):
            out = tmp_path / f"{name}{suffix}"
            write_motion(m, out, start_s=2.0)
            back = read_clip(out)
            assert_same_motion(m, back.motion, USD_ROT_DEG)
            assert abs(back.start_s - 2.0) < 1e-9
            assert_same_channels(m, back.motion)
            bvh = tmp_path / f"{name}{suffix}.bvh"
            write_motion(back.motion, bvh)
            assert_same_motion(m, read_bvh(bvh), USD_ROT_DEG)
            assert_same_channels(m, read_bvh(bvh))


@needs_bpy
def test_bvh_fbx_bvh_round_trip_within_float32(sources, fbx_read, tmp_path):
    for name in ("cmu", "bandai", "manipnet", "leap"):
        got = fbx_read[name]
        assert got.format == "fbx" and len(got.takes) == 1
        assert_same_motion(sources[name], got.motion, FBX_ROT_DEG)
        assert_same_channels(sources[name], got.motion)
        bvh = tmp_path / f"{name}.bvh"
        write_motion(got.motion, bvh)
        assert_same_motion(sources[name], read_bvh(bvh), FBX_ROT_DEG)
        assert_same_channels(sources[name], read_bvh(bvh))
    for name, start in (("bandai", 10.0), ("manipnet", 3.5)):  # an FBX take starts on a frame
        fps = sources[name].fps
        assert fbx_read[name].start_s == pytest.approx(round(start * fps) / fps, abs=1e-6)
    assert abs(fbx_read["cmu"].start_s) < 1e-9


@needs_bpy
def test_fbx_header_agrees_with_the_full_read(fbx_files, fbx_read):
    for name, path in fbx_files.items():
        h, m = check_header(path), fbx_read[name].motion
        assert h.n_frames == m.n_frames
        assert abs(h.frame_time - m.frame_time) < 1e-7 * m.frame_time  # the header has the float32 rate
        assert sorted(j.name for j in h.joints) == sorted(j.name for j in m.joints)


@needs_bpy
def test_quaternius_idle_take_reads_as_a_body_with_fingers(fbx_read):
    q = fbx_read["quaternius"]
    assert q.take.name == "Human Armature|Idle"
    m = q.motion
    assert m.n_frames == 241 and abs(m.fps - 24) < 1e-9
    for side in ("left", "right"):
        arm = find_arm(m, side)
        assert arm.forearm is not None and len(arm.fingers) >= 3
    spine = m.joint_columns(m.joint_index("Spine"))
    assert m.data[:, spine].std(axis=0).max() > 0.1, "the Idle take does not move the spine"


# ---------------------------------------------------------------- splices across formats


def run_cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "handsplice.cli", "splice", *map(str, args)],
                          capture_output=True, text=True, cwd=REPO, timeout=600)


def non_hand_joints(m: Motion, side: str) -> list[int]:
    arm = find_arm(m, side)
    hand_side = set(m.descendants(arm.hand)) | {arm.hand}
    return [k for k in range(len(m.joints)) if k not in hand_side]


@needs_bpy
def test_fbx_hand_onto_bvh_body_written_as_fbx(mocap_dir, fbx_files, tmp_path):
    body_path = mocap_dir / "body_bandai_dataset-2_wave-right-hand_normal_001.bvh"
    out, alignment = tmp_path / "out.fbx", tmp_path / "a.json"
    done = run_cli(body_path, fbx_files["manipnet"], "-o", out, "--side", "right", "--alignment", alignment)
    assert done.returncode == 0, done.stderr
    assert detect(out) == "fbx"
    body, result = read_bvh(body_path), read_clip(out).motion
    assert result.n_frames == body.n_frames and abs(result.frame_time - body.frame_time) < 1e-9
    keep = non_hand_joints(body, "right")
    sub = Motion([body.joints[k] for k in keep], body.frame_time, body.data, body.name)
    assert sub.n_frames == result.n_frames
    # non-hand joints as the body had them, to FBX precision
    rb, rr = local_rotations(body), local_rotations(result)
    for k in keep:
        r = result.joint_index(body.joints[k].name)
        angle = np.degrees((Rotation.from_quat(rb[:, k]).inv() * Rotation.from_quat(rr[:, r])).magnitude())
        assert angle.max() <= FBX_ROT_DEG, body.joints[k].name
    fingers = find_arm(result, "right").fingers
    assert len(fingers) >= 10
    cols = [c for j in fingers for c in result.joint_columns(j)]
    assert result.data[:, cols].std(axis=0).max() > 1.0, "grafted fingers are not animated"
    doc = json.loads(alignment.read_text())
    assert doc["timecode"]["hand_start_s"] == pytest.approx(3.5, abs=1e-5)
    assert doc["timecode"]["body_start_s"] is None and doc["timecode"]["offset_s"] is None


@needs_bpy
def test_fbx_body_with_bvh_hand_written_as_bvh_and_usd(fbx_files, fbx_read, mocap_dir, tmp_path):
    hand = mocap_dir / "hand_leap_jaanga_thumbelina.bvh"
    body = fbx_read["bandai"].motion
    keep = non_hand_joints(body, "right")
    for suffix in (".bvh", ".usda"):
        out = tmp_path / f"out{suffix}"
        done = run_cli(fbx_files["bandai"], hand, "-o", out, "--side", "right", "--wrist", "body")
        assert done.returncode == 0, done.stderr
        got = read_clip(out)
        assert got.format == suffix[1:] and got.motion.n_frames == body.n_frames
        assert abs(got.motion.frame_time - body.frame_time) < 1e-9
        rb, rr = local_rotations(body), local_rotations(got.motion)
        for k in keep:
            r = got.motion.joint_index(body.joints[k].name)
            angle = np.degrees((Rotation.from_quat(rb[:, k]).inv() * Rotation.from_quat(rr[:, r])).magnitude())
            assert angle.max() <= USD_ROT_DEG + 1e-6, body.joints[k].name
    assert read_clip(tmp_path / "out.usda").start_s == pytest.approx(fbx_read["bandai"].start_s, abs=1e-9)


def test_several_takes_and_no_choice_exit_2_with_the_names(mocap_dir, tmp_path):
    done = run_cli(mocap_dir / QUATERNIUS, mocap_dir / "hand_leap_jaanga_thumbelina.bvh", "-o", tmp_path / "o.bvh",
                   "--side", "right")
    assert done.returncode == 2
    assert "take" in done.stderr and "Human Armature|Walk" in done.stderr and len(done.stderr.splitlines()) == 1
    done = run_cli(mocap_dir / QUATERNIUS, mocap_dir / "hand_leap_jaanga_thumbelina.bvh", "-o", tmp_path / "o.bvh",
                   "--side", "right", "--body-take", "Sleep")
    assert done.returncode == 2 and "no take 'Sleep'" in done.stderr


def test_unknown_output_extension_exits_2(mocap_dir, tmp_path):
    done = run_cli(mocap_dir / "body_bandai_dataset-2_wave-right-hand_normal_001.bvh",
                   mocap_dir / "hand_leap_jaanga_thumbelina.bvh", "-o", tmp_path / "o.obj", "--side", "right")
    assert done.returncode == 2 and ".bvh" in done.stderr


# ---------------------------------------------------------------- timecode


def test_timecode_offset_reported_and_trust_follows_the_line(sources):
    from handsplice.pipeline import splice_motions

    body, hand = sources["bandai"], sources["leap"]
    starts = (100.0, 98.5)  # the hand take started 1.5 s before the body's
    trusted = splice_motions(body, hand, options={"side": "right", "timecode": "trust"}, start_s=starts)
    tc = trusted.alignment["timecode"]
    assert tc["mode"] == "trust" and tc["offset_s"] == pytest.approx(-1.5)
    expected = (1.5 + np.arange(body.n_frames) / body.fps) * hand.fps
    got = np.array([np.nan if v is None else v for v in trusted.alignment["hand_frame_for_body_frame"]])
    inside = expected <= hand.n_frames - 1
    np.testing.assert_allclose(got[inside], expected[inside], atol=1e-3)
    assert np.isnan(got[~inside]).all()
    assert tc["departures"] == []
    assert trusted.alignment["confidence"] == [None] * body.n_frames and trusted.alignment["low_confidence"] == []

    prior = splice_motions(body, hand, options={"side": "right"}, start_s=starts)
    doc = prior.alignment["timecode"]
    assert doc["mode"] == "prior" and doc["offset_s"] == pytest.approx(-1.5)
    line = (1.5 + np.arange(body.n_frames) / body.fps) * hand.fps
    dtw = np.array([np.nan if v is None else v for v in prior.alignment["hand_frame_for_body_frame"]])
    off = np.abs(dtw - line) / hand.fps > 0.1
    flagged = np.zeros(body.n_frames, bool)
    for a, b in doc["departures"]:
        flagged[a:b + 1] = True
    np.testing.assert_array_equal(flagged, off & ~np.isnan(dtw))

    ignored = splice_motions(body, hand, options={"side": "right", "timecode": "ignore"}, start_s=starts)
    assert ignored.alignment["timecode"]["offset_s"] is None


# ---------------------------------------------------------------- every shared clip, channel for channel


def rows_with_wraps(m: Motion, n: int) -> Motion:
    """n rows spread over the clip, plus each row where a channel wraps (jumps by over 180°) and
    the row before it: a short clip keeping every convention the whole take uses."""
    jumps = np.flatnonzero((np.abs(np.diff(m.data, axis=0)) > 180).any(axis=1)) + 1
    rows = np.unique(np.concatenate([np.linspace(0, m.n_frames - 1, n).round().astype(int), jumps, jumps - 1]))
    return Motion(m.joints, m.frame_time, m.data[rows].copy(), m.name)


def shared_clips(mocap_dir: Path) -> dict[str, Motion]:
    clips = {p.stem: read_bvh(p) for p in sorted(mocap_dir.glob("*.bvh"))}
    # what re-deriving Euler angles from rotations gets wrong is there: wraps, angles past 180°,
    # the other triple of a rotation (a middle angle past 90°)
    assert any((np.abs(np.diff(m.data, axis=0)) > 180).any() for m in clips.values())
    assert any((np.abs(m.data) > 180).any() for m in clips.values())
    return clips


@pytest.mark.filterwarnings("ignore::handsplice.motion.bvh.BVHWarning")
def test_every_shared_clip_keeps_its_channels_through_usd(mocap_dir, tmp_path):
    for name, m in shared_clips(mocap_dir).items():
        out = tmp_path / f"{name}.usdc"
        write_motion(m, out)
        back = read_clip(out).motion
        assert_same_channels(m, back)
        write_motion(back, tmp_path / "again.bvh")
        assert_same_channels(m, read_bvh(tmp_path / "again.bvh"))


@needs_bpy
@pytest.mark.filterwarnings("ignore::handsplice.motion.bvh.BVHWarning")
def test_every_shared_clip_keeps_its_channels_through_fbx(mocap_dir, tmp_path):
    from handsplice.motion.fbx import write_fbx_many

    clips = {k: rows_with_wraps(m, 120) for k, m in shared_clips(mocap_dir).items()}
    write_fbx_many([(m, tmp_path / f"{k}.fbx", None, None) for k, m in clips.items()])
    got = read_clips([(tmp_path / f"{k}.fbx", None, k) for k in clips])
    for (k, m), c in zip(clips.items(), got):
        assert_same_channels(m, c.motion)
        assert_same_motion(m, c.motion, FBX_ROT_DEG)
        write_motion(c.motion, tmp_path / "again.bvh")
        assert_same_channels(m, read_bvh(tmp_path / "again.bvh"))


@needs_bpy
def test_fbx_written_here_is_the_same_motion_to_blenders_own_importer(fbx_files, sources):
    """The rewritten curves (the joint's Euler order in RotationOrder) are read by a general FBX
    reader as the same motion: Blender's importer, not our curve reader."""
    from handsplice.motion.fbx import ReadRequest, read_fbx_many
    from handsplice.motion.fbx_scan import scan_fbx

    names = ("cmu", "bandai")
    infos = [scan_fbx(fbx_files[n]) for n in names]
    motions = read_fbx_many([ReadRequest(fbx_files[n], i.takes[0], i, curves=False) for n, i in zip(names, infos)])
    for n, m in zip(names, motions):
        a = sources[n]
        angle = np.degrees((Rotation.from_quat(local_rotations(a).reshape(-1, 4)).inv()
                            * Rotation.from_quat(local_rotations(m).reshape(-1, 4))).magnitude())
        assert angle.max() <= FBX_ROT_DEG, n
        np.testing.assert_allclose(local_translations(m), local_translations(a), atol=1e-4)


# ---------------------------------------------------------------- several armatures


@pytest.fixture(scope="session")
def rigs(fbx_files, sources, tmp_path_factory):
    """A CMU performer beside a static Leap hand rig, and beside an animated one."""
    from tests.fbx_rigs import combine

    root = tmp_path_factory.mktemp("rigs")
    n = sources["cmu"].n_frames
    combine([{"inputs": [(fbx_files["cmu"], "Performer", True), (fbx_files["leap"], "Prop Rig", False)],
              "out": root / "prop.fbx", "frames": n},
             {"inputs": [(fbx_files["cmu"], "Performer A", True), (fbx_files["leap"], "Performer B", True)],
              "out": root / "two.fbx", "frames": n}])
    return {"prop": root / "prop.fbx", "two": root / "two.fbx"}


def test_armature_choice_mirrors_the_take_choice():
    from handsplice.errors import ArmatureError
    from handsplice.motion.fbx_scan import FbxArmature
    from handsplice.motion.formats import choose_armature

    a, b, c = (FbxArmature("Stage|Performer A", [1], ["Hips"], {"Take 1"}), FbxArmature("Performer B", [2], ["Hips"],
               {"Take 1"}), FbxArmature("Prop", [3], ["Root"]))
    assert choose_armature([a, c], "Take 1", None, "x") is a
    assert choose_armature([a], None, None, "x") is a
    assert choose_armature([a, b, c], "Take 1", "performer a", "x") is a
    assert choose_armature([a, b, c], "Take 1", "Prop", "x") is c
    for arms, take, wanted, code in (([a, b, c], "Take 1", None, "armature_required"),
                                     ([a, c], None, None, "armature_required"),
                                     ([a, b, FbxArmature("Crowd|Performer A", [4], ["Hips"])], "Take 1",
                                      "performer a", "armature_ambiguous"),
                                     ([a, b], "Take 1", "Nobody", "armature_not_found")):
        with pytest.raises(ArmatureError) as e:
            choose_armature(arms, take, wanted, "body clip")
        assert e.value.code == code and "'Stage|Performer A'" in str(e.value), str(e.value)
    with pytest.raises(ArmatureError) as e:
        choose_armature([a, b, c], "Take 1", None, "body clip")
    assert "'Prop'" not in str(e.value)  # the take animates two: those two are listed


@needs_bpy
def test_the_armature_the_take_animates_is_read_beside_a_static_rig(rigs, sources):
    h = check_header(rigs["prop"])
    assert len(h.joints) == len(sources["cmu"].joints) and h.n_frames == sources["cmu"].n_frames
    m = read_clip(rigs["prop"]).motion
    assert [j.name for j in m.joints] == [j.name for j in sources["cmu"].joints]
    assert m.n_frames == sources["cmu"].n_frames
    # Blender's re-export keeps the pose in space, not the rest (no bind pose: it writes a frame's pose
    # as the nodes' defaults), so the joints' positions are compared, not their local rotations
    from handsplice.motion.kinematics import forward_kinematics

    got, want = forward_kinematics(m)[0], forward_kinematics(sources["cmu"])[0]
    assert np.abs(got - want).max() < 0.1


@needs_bpy
def test_two_animated_armatures_are_refused_with_their_names_unless_one_is_chosen(rigs, sources, mocap_dir,
                                                                                  tmp_path):
    from handsplice.errors import ArmatureError

    with pytest.raises(ArmatureError) as e:
        check_header(rigs["two"], where="body clip")
    assert e.value.code == "armature_required"
    assert "'Performer A'" in str(e.value) and "'Performer B'" in str(e.value)
    assert len(check_header(rigs["two"], armature="b").joints) == len(sources["leap"].joints)
    hand = mocap_dir / "hand_leap_jaanga_thumbelina.bvh"
    done = run_cli(rigs["two"], hand, "-o", tmp_path / "o.bvh", "--side", "right")
    assert done.returncode == 2 and len(done.stderr.splitlines()) == 1
    assert "armature" in done.stderr and "'Performer A'" in done.stderr
    done = run_cli(rigs["two"], hand, "-o", tmp_path / "o.bvh", "--side", "right", "--body-armature", "performer a")
    assert done.returncode == 0, done.stderr
    assert [j.name for j in read_bvh(tmp_path / "o.bvh").joints][:5] == [j.name for j in sources["cmu"].joints][:5]
