"""End to end, as curl would do it: real clips POSTed to the real API, a real worker process
running the real pipeline on a real Redis; poll, download, and check what a studio relies on."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import redis
from rq.job import Job as RQJob

from conftest import wait_until
from handsplice.motion.bvh import read_bvh
from lifecycle.jobs import records_for, rq_id

BODY = "body_cmu_19_09_conversation_explain_gestures_walk.bvh"  # 233 frames at 120 fps
HAND = "hand_leap_jaanga_gesture-typing.bvh"  # right hand, Leap Motion, 318 rows
OPTIONS = {"side": "right", "endpoints": "open"}


def submit(c, mocap: Path, body=BODY, hand=HAND, body_bytes=None, **fields):
    parts = {"body": (Path(body).name, body_bytes if body_bytes is not None else (mocap / body).read_bytes()),
             "hand": (hand, (mocap / hand).read_bytes())}
    parts.update({k: (None, json.dumps(v)) for k, v in fields.items()})
    r = c.post("/v1/jobs", files=parts)
    assert r.status_code == 202, r.text
    return r.json()


def wait_done(c, job: dict, timeout: float = 120) -> tuple[dict, list[tuple[str, str | None, float | None]]]:
    seen = []

    def finished():
        j = c.get(job["links"]["self"]).json()
        seen.append((j["status"], j["stage"], j["progress"]))
        return j if j["status"] in ("succeeded", "failed", "canceled") else None

    return wait_until(finished, timeout, f"job {job['id']} to finish", interval=0.05), seen


def long_body(mocap: Path, repeats: int = 4) -> bytes:
    """A 150 s body clip (a real CMU take played 4 times): slow enough to catch running."""
    head, _, rows = (mocap / "body_cmu_01_03_playground_climb_hang_swing.bvh").read_bytes().partition(b"MOTION")
    frames = [r for r in rows.strip().splitlines()[2:] if r.strip()] * repeats
    return head + b"MOTION\nFrames: %d\nFrame Time: .0083333\n" % len(frames) + b"\n".join(frames) + b"\n"


def test_submit_poll_download(service, mocap_dir, tmp_path):
    with service.client() as c:
        job = submit(c, mocap_dir, options=OPTIONS, metadata={"asset": "chr_hero", "shot": "sh010", "take": 4})
        done, seen = wait_done(c, job)
        assert done["status"] == "succeeded", done
        assert done["progress"] == 1.0 and done["attempts"] == 1 and done["error"] is None
        assert done["metadata"] == {"asset": "chr_hero", "shot": "sh010", "take": 4}
        assert {"read", "align", "splice", "store"} <= set(done["timings"])
        assert done["started_at"] and done["finished_at"] and done["expires_at"]
        assert all(p is None or 0 <= p <= 1 for _, _, p in seen)

        r = c.get(done["links"]["result"])
        assert r.status_code == 200
        assert r.headers["content-disposition"] == f'attachment; filename="{done["result_filename"]}"'
        (tmp_path / "out.bvh").write_bytes(r.content)
        out, body = read_bvh(tmp_path / "out.bvh"), read_bvh(mocap_dir / BODY)
        assert out.n_frames == body.n_frames == 233
        fingers = out.descendants(out.joint_index("RightHand"))
        cols = [k for j in fingers for k in out.joint_columns(j)]
        assert cols, "no finger joints under RightHand"
        assert out.data[:, cols].std(axis=0).max() > 1.0, "fingers are not animated"
        hips = body.joint_columns(body.joint_index("Hips"))
        np.testing.assert_allclose(out.data[:, hips], body.data[:, hips], atol=1e-4)

        alignment = c.get(done["links"]["alignment"])
        assert alignment.status_code == 200 and "attachment" in alignment.headers["content-disposition"]
        assert len(alignment.json()["hand_frame_for_body_frame"]) == 233

        report = c.get(done["links"]["report"]).json()
        assert report["costs"]["pass_costs"]["pass1"] >= 0
        names = {p["name"] for p in report["plots"]}
        assert {"warp.png"} <= names and any(n.startswith("cost_matrix") for n in names)
        for plot in report["plots"]:
            png = c.get(plot["url"])
            assert png.status_code == 200 and png.headers["content-type"] == "image/png"
            assert png.content.startswith(b"\x89PNG\r\n\x1a\n")


def test_constraints_are_honoured(service, mocap_dir):
    wave = "body_bandai_dataset-2_wave-right-hand_normal_001.bvh"  # 187 frames at 30 fps
    opts = {"side": "right"}
    with service.client() as c:
        free, _ = wait_done(c, submit(c, mocap_dir, body=wave, options=opts))
        assert free["status"] == "succeeded", free
        unconstrained = c.get(free["links"]["alignment"]).json()["hand_frame_for_body_frame"][100]
        target = int(round(unconstrained)) + 25  # somewhere the aligner would not go by itself
        cons = {"pairs": [{"body_frame": 100, "hand_frame": target}]}
        job, _ = wait_done(c, submit(c, mocap_dir, body=wave, options=opts, constraints=cons))
        assert job["status"] == "succeeded", job
        assert job["constraints"]["pairs"][0]["hand_frame"] == target
        pinned = c.get(job["links"]["alignment"]).json()["hand_frame_for_body_frame"][100]
        assert abs(pinned - target) <= 0.5, (unconstrained, target, pinned)

        # An impossible constraint is bad input: a failed job with its code, never retried.
        cons = {"pairs": [{"body_frame": 0, "hand_frame": 300}, {"body_frame": 186, "hand_frame": 2}]}
        r = c.post("/v1/jobs", files={"body": (wave, (mocap_dir / wave).read_bytes()),
                                      "hand": (HAND, (mocap_dir / HAND).read_bytes()),
                                      "constraints": (None, json.dumps(cons))})
        assert r.status_code == 422 and r.json()["code"] == "constraint_invalid", r.text
        assert r.json()["part"] == "constraints"


def test_bad_input_found_by_the_worker_fails_once_with_its_code(service, mocap_dir):
    """A header that parses and a motion row cut short: only the full read sees it."""
    raw = (mocap_dir / BODY).read_bytes()
    lines = raw.split(b"\n")
    k = next(i for i, l in enumerate(lines) if l.startswith(b"Frame Time")) + 50
    lines[k] = b" ".join(lines[k].split()[:5])
    with service.client() as c:
        job, _ = wait_done(c, submit(c, mocap_dir, body="take9_body.bvh", body_bytes=b"\n".join(lines), options=OPTIONS))
    assert job["status"] == "failed" and job["attempts"] == 1, job
    assert job["error"]["code"] == "bvh_invalid"
    assert "take9_body.bvh" in job["error"]["message"] and "/blobs/" not in job["error"]["message"]


def test_cancel_running_job_stops_it_and_deletes_files(service, mocap_dir):
    with service.client() as c:
        job = submit(c, mocap_dir, body="long_body.bvh", body_bytes=long_body(mocap_dir),
                     hand="hand_manipnet_cube_med2_rightHand.bvh", options=OPTIONS)
        wait_until(lambda: c.get(job["links"]["self"]).json()["status"] == "running", 60, "the job to start", 0.02)
        r = c.delete(job["links"]["self"])
        assert r.status_code == 200 and r.json()["status"] == "canceled", r.text
        settings = service.settings()
        rconn = redis.Redis.from_url(settings.redis_url)
        delivery = rq_id(job["id"], records_for(settings, rconn).get(job["id"]).attempt)
        wait_until(lambda: RQJob.fetch(delivery, connection=rconn).get_status() == "stopped", 20, "RQ to stop the horse")
        time.sleep(0.5)
        assert c.get(job["links"]["self"]).json()["status"] == "canceled"
        assert not (service.data_dir / "blobs" / job["id"]).exists()
        # The worker survives the cancel and takes the next job.
        after, _ = wait_done(c, submit(c, mocap_dir, options=OPTIONS))
        assert after["status"] == "succeeded"


def test_unknown_plot_is_404_and_lost_result_is_410(service, mocap_dir):
    with service.client() as c:
        job, _ = wait_done(c, submit(c, mocap_dir, options=OPTIONS))
        assert job["status"] == "succeeded"
        r = c.get(f"{job['links']['report']}/nope.png")
        assert r.status_code == 404 and r.json()["code"] == "plot_not_found"
        outputs = list((service.data_dir / "blobs" / job["id"] / "output").glob("*/result.bvh"))
        assert len(outputs) == 1  # the one attempt's, published
        outputs[0].unlink()  # storage lost it
        r = c.get(job["links"]["result"])
        assert r.status_code == 410 and r.json()["code"] == "result_missing"


def test_retention_cleanup_deletes_files_and_record(service, mocap_dir):
    from lifecycle.storage import make_store
    from service.cleanup import run_cleanup

    settings = service.settings()
    conn = redis.Redis.from_url(settings.redis_url)
    records, store = records_for(settings, conn), make_store(settings)
    with service.client() as c:
        job, _ = wait_done(c, submit(c, mocap_dir, options=OPTIONS))
        assert job["status"] == "succeeded"
        delivery = rq_id(job["id"], records.get(job["id"]).attempt)
        assert RQJob.exists(delivery, connection=conn)
        orphan = service.data_dir / "blobs" / ("f" * 32)
        store.put(f"{orphan.name}/input/body.bvh", b"an upload whose record was never made")
        assert run_cleanup(conn, records, store)["expired"] == 0  # not yet
        assert c.get(job["links"]["result"]).status_code == 200
        later = time.time() + settings.retention_s + 3601
        done = run_cleanup(conn, records, store, at=later)
        assert done["expired"] >= 1 and done["orphans"] >= 1
        assert c.get(job["links"]["self"]).status_code == 404
        assert c.get(job["links"]["result"]).status_code == 404
    assert not (service.data_dir / "blobs" / job["id"]).exists() and not orphan.exists()
    assert not RQJob.exists(delivery, connection=conn)
