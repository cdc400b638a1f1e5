"""POST /v1/jobs with FBX and USD: takes refused at submission with their names (422, no
Blender in the API), output_format choosing the result's format, filename and Content-Type."""

from __future__ import annotations

import importlib.util
import json

import pytest

from handsplice.motion.formats import detect, read_clip, write_motion
from tests.test_service_e2e import wait_done

QUATERNIUS = "body_quaternius_animated_human_2017.fbx"
HAND = "hand_leap_jaanga_thumbelina.bvh"


def parts(body_name: str, body: bytes, hand: bytes, **fields) -> list:
    return [("body", (body_name, body)), ("hand", (HAND, hand))] + \
        [(k, (None, json.dumps(v))) for k, v in fields.items()]


def test_several_takes_without_a_choice_is_422_listing_them(service, mocap_dir):
    body, hand = (mocap_dir / QUATERNIUS).read_bytes(), (mocap_dir / HAND).read_bytes()
    with service.client() as c:
        r = c.post("/v1/jobs", files=parts("q.fbx", body, hand, options={"side": "right"}))
        assert r.status_code == 422, r.text
        assert r.json()["code"] == "take_required"
        assert "Human Armature|Idle" in r.json()["message"] and "Human Armature|Run" in r.json()["message"]
        r = c.post("/v1/jobs", files=parts("q.fbx", body, hand, options={"side": "right", "body_take": "Nap"}))
        assert r.status_code == 422 and r.json()["code"] == "take_not_found", r.text


def test_a_negative_timecode_window_is_422(service, mocap_dir):
    body, hand = (mocap_dir / QUATERNIUS).read_bytes(), (mocap_dir / HAND).read_bytes()
    with service.client() as c:
        r = c.post("/v1/jobs", files=parts("q.fbx", body, hand, options={"side": "right", "body_take": "Idle",
                                                                          "timecode_window_s": -1}))
        assert r.status_code == 422, r.text
        assert r.json()["code"] == "options_invalid" and "timecode_window_s" in r.json()["message"]


def test_usd_body_to_usda_result_with_its_content_type(service, mocap_dir, tmp_path):
    src = read_clip(mocap_dir / "body_bandai_dataset-2_wave-right-hand_normal_001.bvh").motion
    write_motion(src, tmp_path / "body.usdc")
    hand = (mocap_dir / HAND).read_bytes()
    with service.client() as c:
        r = c.post("/v1/jobs", files=parts("wave.usd", (tmp_path / "body.usdc").read_bytes(), hand,
                                           options={"side": "right", "output_format": "usda"}))
        assert r.status_code == 202, r.text
        done, _ = wait_done(c, r.json())
        assert done["status"] == "succeeded", done
        assert done["result_filename"] == "wave_spliced.usda"
        res = c.get(done["links"]["result"])
        assert res.status_code == 200 and res.headers["content-type"].startswith("model/vnd.usda")
        assert 'filename="wave_spliced.usda"' in res.headers["content-disposition"]
        (tmp_path / "out.usda").write_bytes(res.content)
        out = read_clip(tmp_path / "out.usda").motion
        assert out.n_frames == src.n_frames and abs(out.frame_time - src.frame_time) < 1e-12
        alignment = c.get(done["links"]["alignment"])
        assert 'filename="wave_alignment.json"' in alignment.headers["content-disposition"]


@pytest.mark.skipif(importlib.util.find_spec("bpy") is None, reason="bpy (the fbx extra) is not installed")
def test_fbx_take_in_fbx_out_by_default(service, mocap_dir, tmp_path):
    body, hand = (mocap_dir / QUATERNIUS).read_bytes(), (mocap_dir / HAND).read_bytes()
    with service.client() as c:
        r = c.post("/v1/jobs", files=parts("human.fbx", body, hand, options={"side": "right", "body_take": "idle"}))
        assert r.status_code == 202, r.text
        done, _ = wait_done(c, r.json(), timeout=300)
        assert done["status"] == "succeeded", done
        assert done["result_filename"] == "human_spliced.fbx"
        res = c.get(done["links"]["result"])
        (tmp_path / "out.fbx").write_bytes(res.content)
        assert detect(tmp_path / "out.fbx") == "fbx"
        got = read_clip(tmp_path / "out.fbx")
        assert got.motion.n_frames == 241 and abs(got.motion.fps - 24) < 1e-6


@pytest.mark.skipif(importlib.util.find_spec("bpy") is None, reason="bpy (the fbx extra) is not installed")
def test_two_animated_armatures_are_422_at_submission_listing_them(service, mocap_dir, tmp_path):
    """The API's header scan (no Blender in the API) tells the armatures and their takes apart."""
    from handsplice.motion.bvh import read_bvh
    from handsplice.motion.fbx import write_fbx_many
    from tests.fbx_rigs import combine

    body = read_bvh(mocap_dir / "body_cmu_19_09_conversation_explain_gestures_walk.bvh")
    write_fbx_many([(body, tmp_path / "a.fbx", None, None), (read_bvh(mocap_dir / HAND), tmp_path / "b.fbx", None, None)])
    combine([{"inputs": [(tmp_path / "a.fbx", "Performer A", True), (tmp_path / "b.fbx", "Performer B", True)],
              "out": tmp_path / "two.fbx", "frames": body.n_frames}])
    two, hand = (tmp_path / "two.fbx").read_bytes(), (mocap_dir / HAND).read_bytes()
    with service.client() as c:
        r = c.post("/v1/jobs", files=parts("two.fbx", two, hand, options={"side": "right"}))
        assert r.status_code == 422, r.text
        assert r.json()["code"] == "armature_required"
        assert "'Performer A'" in r.json()["message"] and "'Performer B'" in r.json()["message"]
        r = c.post("/v1/jobs", files=parts("two.fbx", two, hand, options={"side": "right", "body_armature": "Nobody"}))
        assert r.status_code == 422 and r.json()["code"] == "armature_not_found", r.text
        r = c.post("/v1/jobs", files=parts("two.fbx", two, hand, options={"side": "right", "body_armature": "a"}))
        assert r.status_code == 202, r.text
