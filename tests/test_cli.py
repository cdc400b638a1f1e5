"""`handsplice splice` as a pipeline runs it: files in, files out, exit status, one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from handsplice.motion.bvh import read_bvh, write_bvh

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))


def run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "handsplice.cli", *map(str, args)], capture_output=True,
                          text=True, timeout=300, cwd=cwd)


@pytest.fixture(scope="module")
def clips(mocap_dir, tmp_path_factory):
    from pairs import make_pair

    pair = make_pair("cmu_138_35_story", seed=1)
    folder = tmp_path_factory.mktemp("clips")
    write_bvh(pair.body, folder / "take12_body.bvh")
    write_bvh(pair.hand, folder / "take12_hand.bvh")
    return pair, folder


def test_splice_writes_the_body_with_animated_fingers_and_an_alignment(clips, tmp_path):
    pair, folder = clips
    constraints = tmp_path / "c.json"
    constraints.write_text(json.dumps({"pairs": [{"body_frame": 100, "hand_frame": 300, "tolerance": 2}]}))
    out, alignment = tmp_path / "out.bvh", tmp_path / "a.json"
    done = run("splice", folder / "take12_body.bvh", folder / "take12_hand.bvh", "-o", out, "--alignment", alignment,
               "--constraints", constraints, "--endpoints", "open", "--report", tmp_path / "report")
    assert done.returncode == 0, done.stderr
    spliced = read_bvh(out)
    body = read_bvh(folder / "take12_body.bvh")
    assert spliced.n_frames == body.n_frames and spliced.frame_time == pytest.approx(body.frame_time)
    doc = json.loads(alignment.read_text())
    frames = doc["hand_frame_for_body_frame"]
    assert len(frames) == body.n_frames == len(doc["body_frame_time"]) == len(doc["hand_frame_time"])
    assert abs(frames[100] - 300) <= 2 + 1e-6
    assert {"pass1", "pass2"} <= set(doc["pass_costs"])
    finger = spliced.joint_index("LThumb")
    assert np.ptp(spliced.data[:, spliced.joint_columns(finger)], axis=0).max() > 1.0
    assert (tmp_path / "report" / "warp.png").read_bytes()[:4] == b"\x89PNG"


def test_non_hand_channels_are_unchanged(clips, tmp_path):
    pair, folder = clips
    out = tmp_path / "out.bvh"
    assert run("splice", folder / "take12_body.bvh", folder / "take12_hand.bvh", "-o", out).returncode == 0
    spliced, body = read_bvh(out), read_bvh(folder / "take12_body.bvh")
    hand_joints = {"LeftFingerBase", "LeftHandIndex1", "LThumb", "RightFingerBase", "RightHandIndex1", "RThumb"}
    for j, joint in enumerate(body.joints):
        if joint.name not in hand_joints:
            cols = body.joint_columns(j)
            np.testing.assert_allclose(spliced.data[:, spliced.joint_columns(spliced.joint_index(joint.name))],
                                       body.data[:, cols], atol=1e-6)


@pytest.mark.parametrize("make_args, fragment", [
    (lambda f, t: ["splice", f / "missing.bvh", f / "take12_hand.bvh", "-o", t / "o.bvh"], "no such file"),
    (lambda f, t: ["splice", f / "take12_body.bvh", f / "take12_hand.bvh", "-o", t / "o.bvh", "--side", "middle"],
     "invalid choice"),
    (lambda f, t: ["splice", f / "take12_body.bvh", t / "bad.bvh", "-o", t / "o.bvh"], "bad.bvh:"),
    (lambda f, t: ["splice", f / "take12_body.bvh", f / "take12_hand.bvh", "-o", t / "o.bvh", "--constraints",
                   t / "crossing.json"], "pairs["),
])
def test_bad_input_exits_2_with_one_line(clips, tmp_path, make_args, fragment):
    pair, folder = clips
    (tmp_path / "bad.bvh").write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n")
    (tmp_path / "crossing.json").write_text(json.dumps(
        {"pairs": [{"body_frame": 10, "hand_frame": 500}, {"body_frame": 200, "hand_frame": 20}]}))
    done = run(*make_args(folder, tmp_path))
    assert done.returncode == 2
    message = [line for line in done.stderr.splitlines() if line.startswith("handsplice")]
    assert message and fragment in message[-1], done.stderr


def test_hand_only_rig_needs_a_side(mocap_dir, tmp_path):
    body = mocap_dir / "body_bandai_dataset-2_wave-right-hand_normal_001.bvh"
    hand = mocap_dir / "hand_manipnet_mug1_rightHand.bvh"
    done = run("splice", body, hand, "-o", tmp_path / "o.bvh")
    assert done.returncode == 2 and "side" in done.stderr
    done = run("splice", body, hand, "-o", tmp_path / "o.bvh", "--side", "right", "--endpoints", "open")
    assert done.returncode == 0, done.stderr
    out = read_bvh(tmp_path / "o.bvh")
    assert len(out.joints) > len(read_bvh(body).joints)  # fingers grafted under Hand_R


# ---------------------------------------------------------------- odd but legal input, through the CLI


def test_a_body_that_never_moves_splices(mocap_dir, tmp_path):
    """All body frames identical (an IndexError once), saved with a UTF-8 BOM and CRLF lines:
    it splices, every hand frame used in order."""
    body = read_bvh(mocap_dir / "body_cmu_19_09_conversation_explain_gestures_walk.bvh")
    body.data[:] = body.data[1]
    write_bvh(body, tmp_path / "still.bvh")
    (tmp_path / "still.bvh").write_bytes(b"\xef\xbb\xbf" + (tmp_path / "still.bvh").read_bytes().replace(b"\n", b"\r\n"))
    hand = mocap_dir / "hand_leap_jaanga_thumbelina.bvh"
    done = run("splice", tmp_path / "still.bvh", hand, "-o", tmp_path / "o.bvh", "--side", "right",
               "--alignment", tmp_path / "a.json")
    assert done.returncode == 0, done.stderr
    frames = np.array(json.loads((tmp_path / "a.json").read_text())["hand_frame_for_body_frame"], dtype=float)
    assert np.isfinite(frames).all() and np.all(np.diff(frames) >= -1e-9)
    assert frames[0] == pytest.approx(0, abs=0.5) and frames[-1] == pytest.approx(344, abs=0.5)
    assert np.isfinite(read_bvh(tmp_path / "o.bvh").data).all()


def _one_line(done) -> str:
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1, done.stderr
    return lines[0]


def test_non_finite_tolerance_is_a_one_line_error(mocap_dir, tmp_path):
    """JSON and pydantic accept Infinity; the constraints refuse it (an OverflowError once)."""
    (tmp_path / "c.json").write_text('{"regions": [{"body": [10, 20], "hand": [10, 30], "tolerance": Infinity}]}')
    done = run("splice", mocap_dir / "body_cmu_19_09_conversation_explain_gestures_walk.bvh",
               mocap_dir / "hand_leap_jaanga_thumbelina.bvh", "-o", tmp_path / "o.bvh", "--side", "right",
               "--constraints", tmp_path / "c.json")
    line = _one_line(done)
    assert "regions.0.tolerance" in line and "finite" in line


def test_a_hierarchy_deeper_than_the_limit_is_a_one_line_error(tmp_path):
    """A 10,000-joint chain: read without recursion, refused by HANDSPLICE_MAX_DEPTH at once."""
    head = ["HIERARCHY", "ROOT j0", "{", "OFFSET 0 0 0", "CHANNELS 3 Xposition Yposition Zposition"]
    for k in range(1, 10_000):
        head += [f"JOINT j{k}", "{", "OFFSET 0 1 0", "CHANNELS 1 Zrotation"]
    head += ["}"] * 10_000
    rows = " ".join(["0"] * 10_002)
    (tmp_path / "deep.bvh").write_text("\n".join(head) + f"\nMOTION\nFrames: 2\nFrame Time: 0.01\n{rows}\n{rows}\n")
    done = run("splice", tmp_path / "deep.bvh", tmp_path / "deep.bvh", "-o", tmp_path / "o.bvh")
    line = _one_line(done)
    assert "hierarchy depth is 10,000" in line and "HANDSPLICE_MAX_DEPTH" in line
