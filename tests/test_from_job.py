"""Resubmission with `from_job` and the inputs download, against the real API and worker: the
parent's stored clips are reused (nothing uploaded twice), what the request leaves out is the
parent's, the new job links to the old and outlives it."""

from __future__ import annotations

import json

from lifecycle.records import JobRecord
from test_service_e2e import HAND, submit, wait_done
from test_service_tenants import auth, studio  # noqa: F401 (a fixture)
from test_service_tenants import submit as tenants_submit

WAVE = "body_bandai_dataset-2_wave-right-hand_normal_001.bvh"  # 187 frames at 30 fps
OPTIONS = {"side": "right"}


def resubmit(c, parent_id: str, **fields):
    parts = {"from_job": (None, parent_id), **{k: (None, json.dumps(v)) for k, v in fields.items()}}
    return c.post("/v1/jobs", files=parts)


def test_from_job_reuses_inputs_inherits_what_is_left_out_and_links(service, mocap_dir):
    with service.client() as c:
        parent, _ = wait_done(c, submit(c, mocap_dir, body=WAVE, options=OPTIONS, metadata={"shot": "sh020"},
                                        constraints={"pairs": [{"body_frame": 10, "hand_frame": 12, "tolerance": 4}]}))
        assert parent["status"] == "succeeded" and parent["parent_job"] is None
        free = c.get(parent["links"]["alignment"]).json()["hand_frame_for_body_frame"]
        target = int(round(free[150])) - 20
        pin = {"pairs": [{"body_frame": 150, "hand_frame": target}]}
        r = resubmit(c, parent["id"], constraints=pin)
        assert r.status_code == 202, r.text
        child = r.json()
        assert child["parent_job"] == parent["id"] and child["id"] != parent["id"]
        assert child["body"] == parent["body"] and child["hand"] == parent["hand"]
        assert child["options"] == parent["options"] and child["metadata"] == {"shot": "sh020"}
        [only] = child["constraints"]["pairs"]
        assert (only["body_frame"], only["hand_frame"]) == (150, target)

        # The child has its own copy: deleting the parent (files and record) loses nothing.
        assert c.delete(parent["links"]["self"]).status_code == 204
        done, _ = wait_done(c, child)
        assert done["status"] == "succeeded", done
        assert abs(c.get(done["links"]["alignment"]).json()["hand_frame_for_body_frame"][150] - target) <= 0.5
        for part, name in (("body", WAVE), ("hand", HAND)):
            r = c.get(f"/v1/jobs/{child['id']}/inputs/{part}")
            assert r.status_code == 200 and r.content == (mocap_dir / name).read_bytes()
            assert r.headers["content-disposition"] == f'attachment; filename="{name}"'

        # Parts sent replace the parent's: new options and metadata, constraints cleared with {}.
        r = resubmit(c, child["id"], constraints={}, options={"side": "right", "endpoints": "open"}, metadata={"take": 2})
        assert r.status_code == 202, r.text
        grandchild = r.json()
        assert grandchild["parent_job"] == child["id"] and grandchild["metadata"] == {"take": 2}
        assert grandchild["options"]["endpoints"] == "open"
        assert not (grandchild["constraints"] or {}).get("pairs")
        assert wait_done(c, grandchild)[0]["status"] == "succeeded"


def test_from_job_refusals_say_why(service, mocap_dir):
    with service.client() as c:
        job, _ = wait_done(c, submit(c, mocap_dir, body=WAVE, options=OPTIONS))
        assert job["status"] == "succeeded"

        r = resubmit(c, "f" * 32)
        assert r.status_code == 404 and r.json()["code"] == "job_not_found" and r.json()["part"] == "from_job"

        r = c.post("/v1/jobs", files={"from_job": (None, job["id"]), "hand": (HAND, (mocap_dir / HAND).read_bytes())})
        assert r.status_code == 422 and r.json()["code"] == "conflicting_parts", r.text

        # Constraints are checked against the reused clips at submission, as for an upload.
        r = resubmit(c, job["id"], constraints={"pairs": [{"body_frame": 5000, "hand_frame": 3}]})
        assert r.status_code == 422 and r.json()["code"] == "constraint_invalid", r.text

        r = c.get(f"/v1/jobs/{job['id']}/inputs/result")
        assert r.status_code == 422, r.text

        # Storage lost the parent's files: a clear 410, for the download and for a resubmission.
        (service.data_dir / "blobs" / job["id"] / "input" / "hand.bvh").unlink()
        r = c.get(f"/v1/jobs/{job['id']}/inputs/hand")
        assert r.status_code == 410 and r.json()["code"] == "inputs_missing", r.text
        r = resubmit(c, job["id"])
        assert r.status_code == 410 and r.json()["code"] == "inputs_missing", r.text
        listed = c.get("/v1/jobs", params={"limit": 200}).json()["jobs"]
        assert all(j["parent_job"] != job["id"] for j in listed), "a refused resubmission left a job behind"


def test_records_from_before_parent_job_still_load():
    old = {"id": "a" * 32, "body": {"filename": "b.bvh", "size": 1}, "hand": {"filename": "h.bvh", "size": 1},
           "result_filename": "b_spliced.bvh"}
    assert JobRecord.model_validate_json(json.dumps(old)).parent_job is None


def test_from_job_is_for_the_same_tenant_only(studio):
    """Another tenant's job does not exist for this one: not to reuse, not to download."""
    keys = studio.keys
    r = tenants_submit(studio, keys["a"])
    assert r.status_code == 202, r.text
    a_job = r.json()
    r = studio.post("/v1/jobs", files={"from_job": (None, a_job["id"])}, headers=auth(keys["b"]))
    assert r.status_code == 404 and r.json()["code"] == "job_not_found", r.text
    r = studio.get(f"/v1/jobs/{a_job['id']}/inputs/body", headers=auth(keys["b"]))
    assert r.status_code == 404 and r.json()["code"] == "job_not_found", r.text
    r = studio.post("/v1/jobs", files={"from_job": (None, a_job["id"])}, headers=auth(keys["a"]))
    assert r.status_code == 202 and r.json()["parent_job"] == a_job["id"], r.text
    child = r.json()
    assert studio.get(f"/v1/jobs/{child['id']}", headers=auth(keys["b"])).status_code == 404
    r = studio.get(f"/v1/jobs/{child['id']}/inputs/hand", headers=auth(keys["a"]))
    assert r.status_code == 200 and r.content == studio.clip[1][1][1]
